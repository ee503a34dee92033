"""Run the simulated study notebook as `make study` does: papermill on a local IPC kernel, the stages' log streamed.

    python .ci/study.py            # every pipeline seed of StudyConfig.seeds left to run, then pool (data/sim/sim_study.ipynb)
    python .ci/study.py --seed 1   # pipeline seed 1 alone, then pool the seeds done so far (data/sim/sim_study-seed-1.ipynb)
    python .ci/study.py --seed 1 --tasks transfer   # rerun transfer alone, keeping seed 1's other tasks' results
    python .ci/study.py --seed 1 --tasks insertion --out-dir data/sim/_work/next-1 --work-dir data/sim/_work
                                   # stage a task's rerun under a changed design outside data/sim (which keeps one
                                   # design, as `pool_seeds` requires), sharing the study's cache
    python .ci/study.py --dry-run  # print the papermill run, execute nothing

The executed copy goes to data/sim/ (or --out-dir); the cached stages to <out-dir>/_work (or --work-dir), so an
interrupted run resumes.
Paths under the checkout that the run printed (warnings name their file) are made relative in the executed copy, which is
committed."""
import argparse, os, sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import KERNEL_ENV, ROOT, check_kernel, kernel_config  # noqa: E402  (the figures runner's kernel settings)

NB = ROOT / "nbs" / "study" / "sim_study.ipynb"

def plan(seed, out_dir: Path, tasks=None, work_dir: Path | None = None) -> tuple[dict, Path]:
    "The study notebook's parameters and its executed copy's path; the cache is `work_dir`, by default `out_dir/_work`."
    work = out_dir / "_work" if work_dir is None else work_dir
    params = {"out_dir": str(out_dir), "work_dir": str(work)} | ({} if seed is None else {"seed": seed})
    if tasks: params["overrides"] = {"tasks": list(tasks)}              # run_study keeps the other tasks' results (seed_tasks)
    return params, out_dir / ("sim_study.ipynb" if seed is None else f"sim_study-seed-{seed}.ipynb")

def relative(x, prefix: str):
    "`x` (an output's JSON: str, list or dict) with every `prefix` removed from its strings."
    if isinstance(x, str): return x.replace(prefix, "")
    if isinstance(x, list): return [relative(v, prefix) for v in x]
    if isinstance(x, dict): return {k: relative(v, prefix) for k, v in x.items()}
    return x

def relativise(path: Path, root: Path = ROOT) -> int:
    "Make the checkout's absolute paths in the executed notebook `path` (outputs, papermill metadata) relative, atomically."
    import nbformat
    nb = nbformat.read(path, as_version=4)
    prefix, changed = str(root) + os.sep, 0
    meta = relative(nb.metadata, prefix)                                # papermill's input_path and output_path
    if meta != nb.metadata:
        nb.metadata, changed = nbformat.from_dict(meta), 1
    for c in nb["cells"]:
        fixed = relative(c.get("outputs", []), prefix)
        if fixed != c.get("outputs", []):
            c["outputs"], changed = nbformat.from_dict(fixed), changed + 1
    if changed:
        from advguide.core import atomic_path
        with atomic_path(path) as tmp: nbformat.write(nb, tmp)
    return changed

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--seed", type=int, help="the one pipeline seed to run (make study SEED=k); default every seed left")
    ap.add_argument("--tasks", nargs="+", help="run only these tasks (make study TASKS=transfer); the seed's other tasks' "
                    "results are kept when the settings they were made under are unchanged, else the run refuses")
    ap.add_argument("--out-dir", type=Path, default=Path("data/sim"), help="outputs (default data/sim, relative to the repository)")
    ap.add_argument("--work-dir", type=Path, help="the cached stages (default <out-dir>/_work); a staged rerun "
                    "(--out-dir elsewhere) names the study's own, data/sim/_work, to reuse and fill it")
    ap.add_argument("--dry-run", action="store_true", help="print the run and exit")
    a = ap.parse_args(argv)
    if a.seed is not None and a.seed < 0: ap.error(f"--seed {a.seed}: a pipeline seed is a whole number >= 0")
    params, out = plan(a.seed, a.out_dir, a.tasks, a.work_dir)
    print(f"{NB.relative_to(ROOT)} {params} -> {out}", flush=True)
    if a.dry_run: return
    import papermill as pm
    check_kernel("python3")                                             # this venv's interpreter runs the study
    os.environ["PATH"] = str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")
    for k, v in KERNEL_ENV.items(): os.environ.setdefault(k, v)
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        pm.execute_notebook(str(NB), str(ROOT / out), parameters=params, kernel_name="python3", cwd=str(ROOT), progress_bar=False,
                            log_output=True, config=kernel_config())
    finally:                                                            # a failed run's copy is written too
        if (ROOT / out).is_file(): relativise(ROOT / out)

if __name__ == "__main__": main()
