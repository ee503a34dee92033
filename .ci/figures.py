"""Regenerate the paper's figures and tables: execute every nbs/figures/*.ipynb with papermill.

    python .ci/figures.py                                  # all figure notebooks, their defaults, into figures/
    python .ci/figures.py --only rq1_diagnostics -p n_boot 2000 -p seed 0 1 2   # a sweep: one run per seed
    python .ci/figures.py --dry-run ...                    # print the runs, execute nothing
    python .ci/figures.py --no-sim                         # the default runs only, not the simulated study's renderings
    python .ci/figures.py --sim-only                       # only the simulated study's renderings (make study ends with this)

Executed copies go to figures/_runs/ (git-ignored). A parameter given several values is swept (the product over all
swept parameters): each run of a sweep writes to its own folder figures/_runs/<notebook>/<swept name>-<value>_.../ (outputs
and the executed notebook) unless `-p out_dir ...` is given. The first failing notebook stops the run with its error
and the path of its executed copy (exit status 1). `make figures` runs this with the defaults.

After the default runs come the simulated study's renderings, one for each input of it that exists under data/sim/
(or --sim-dir): rq1_diagnostics from rq1.csv (results_csv, name sim_rq1_diagnostics), table2_eta2 from eta2.csv
(pipeline_eta2, pipeline_name sim_table2_eta2) and table3_policy from trials.csv (trials_csv, name sim_table3_policy),
into figures/sim_*; executed copies figures/_runs/sim_<notebook>.ipynb. The ablation and controls notebooks' defaults
already read data/sim/ (they write figures/ablation.* and figures/sim_controls.* from it, nothing without it); with
another --sim-dir each gets a run of its own.
Single-valued -p parameters apply to these runs too; a sweep runs no sim renderings."""
import argparse, ast, itertools, os, sys, time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NBS, FIGURES = ROOT / "nbs" / "figures", ROOT / "figures"
SIM_DIR = ROOT / "data" / "sim"
SIM = (("rq1_diagnostics", {"results_csv": "rq1.csv"}, {"name": "sim_rq1_diagnostics"}),
       ("table2_eta2", {"pipeline_eta2": "eta2.csv"}, {"pipeline_name": "sim_table2_eta2"}),
       ("table3_policy", {"trials_csv": "trials.csv"}, {"name": "sim_table3_policy"}),
       ("ablation", {"trials_csv": "trials.csv", "ablation_csv": "ablation.csv"}, {}),
       ("controls", {"contrasts_csv": "contrasts.csv"}, {}))  # notebook, {parameter: input file}, fixed parameters
READ_SIM = ("ablation", "controls")  # the notebooks whose defaults read data/sim/: their default run is a sim rendering

def value(s: str):
    "A command-line parameter value: a Python literal (2000, 0.5, None, True, 'x') or else the string itself."
    try: return ast.literal_eval(s)
    except (ValueError, SyntaxError): return s

def notebooks(only=None) -> list[Path]:
    "The figure notebooks, sorted; `only`: these names (stems), checked to exist."
    have = {p.stem: p for p in sorted(NBS.glob("*.ipynb"))}
    if not only: return list(have.values())
    missing = [n for n in only if Path(n).stem not in have]
    if missing: sys.exit(f"figures: no notebook {missing[0]!r} in {NBS.relative_to(ROOT)}; have {sorted(have)}")
    return [have[Path(n).stem] for n in only]

def tag(params: dict) -> str:
    "A folder name for one run of a sweep from its swept parameters, e.g. 'seed-1'."
    return "_".join(f"{k}-{v}" for k, v in params.items()).replace("/", "-").replace(" ", "") or "defaults"

def plan(nbs: list, grid: list, runs_dir: Path) -> list[tuple]:
    "(notebook, parameters, executed-copy path) for each notebook and each point of the parameter grid."
    keys, choices = [k for k, _ in grid], [v for _, v in grid]
    combos = [dict(zip(keys, c)) for c in itertools.product(*choices)] or [{}]
    sweep, swept = len(combos) > 1, [k for k, v in grid if len(v) > 1]
    runs = []
    for nb in nbs:
        for p in combos:
            if sweep and "out_dir" not in p:
                d = runs_dir / nb.stem / tag({k: p[k] for k in swept})
                p = {**p, "out_dir": str(d)}
                out = d / nb.name
            else: out = runs_dir / nb.name
            runs.append((nb, p, out))
    return runs

def shown(p: Path) -> str:
    "A path relative to the repository when it is inside it (as the notebooks print it), else absolute."
    p = p.resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)

def sim_plan(nbs: list, grid: list, runs_dir: Path, sim_dir: Path) -> tuple[list, list]:
    "(notebook, parameters, executed-copy path) of each simulated-study rendering whose inputs exist, and notes on those skipped."
    if any(len(v) > 1 for _, v in grid): return [], ["sim renderings: skipped in a sweep"]
    fixed, runs, notes = {k: v[0] for k, v in grid}, [], []
    for nb in nbs:
        for stem, inputs, params in SIM:
            if nb.stem != stem or (stem in READ_SIM and sim_dir.resolve() == SIM_DIR.resolve()): continue   # its defaults read data/sim
            files = {k: sim_dir / f for k, f in inputs.items()}
            gone = [shown(f) for f in files.values() if not f.is_file()]
            if gone:
                notes.append(f"sim rendering of {nb.stem}: skipped, no {', '.join(gone)}")
                continue
            runs.append((nb, {**fixed, **{k: shown(f) for k, f in files.items()}, **params}, runs_dir / f"sim_{nb.name}"))
    return runs, notes

def stamps(folder: Path) -> dict:
    "Modification time (ns) of each file directly in `folder`."
    return {p: p.stat().st_mtime_ns for p in folder.glob("*") if p.is_file()} if folder.is_dir() else {}

KERNEL_ENV = {"HF_HUB_OFFLINE": "1", "MPLBACKEND": "Agg", "PYDEVD_DISABLE_FILE_VALIDATION": "1",
              "TQDM_DISABLE": "1"}  # the kernel's environment (set unless already set): offline, no GUI, no progress bars in a batch log

def kernel_config():
    """nbclient settings for papermill: the kernel on local IPC sockets (a TCP kernel warns that it is unencrypted;
    IPC is local-only), named in a folder of this run's own. jupyter_client names a kernel's sockets kernel-ipc-1,
    -2, ... in the working directory, the first numbers no file holds yet, so two runs started together
    (`make study SEED=2` beside SEED=3) took the same sockets: one kernel never answered, the other read the first's
    messages ("Invalid Signature")."""
    import atexit, shutil, tempfile
    from traitlets.config import Config
    sockets = Path(tempfile.mkdtemp(prefix="advguide-kernel-"))         # short: a socket's path is at most 107 bytes
    atexit.register(shutil.rmtree, sockets, ignore_errors=True)
    return Config({"KernelManager": {"transport": "ipc", "ip": str(sockets / "kernel")}})

def check_kernel(kernel: str = "python3") -> Path:
    "`kernel`'s interpreter, refused (SystemExit) unless it is this venv's: a venv copied or moved keeps a kernelspec naming another."
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel
    try: spec = KernelSpecManager().get_kernel_spec(kernel)
    except NoSuchKernel: raise SystemExit(f"no Jupyter kernel {kernel!r}: install it with `bash .ci/venv.sh`") from None
    exe = Path(spec.argv[0])
    if exe.is_absolute() and exe.parent.absolute() != Path(sys.executable).parent.absolute():   # a bare `python`: PATH's, the venv's
        raise SystemExit(f"the Jupyter kernel {kernel!r} ({spec.resource_dir}) runs {exe}, not this venv's {sys.executable}: "
                         f"reinstall it with `{sys.executable} -m ipykernel install --sys-prefix --name {kernel}`")
    return exe

def execute_notebook(nb: Path, params: dict, out: Path, kernel: str = "python3"):
    "Execute `nb` with papermill into `out` (cwd: the repository) on an IPC kernel, without progress bars; returns the notebook."
    import papermill as pm
    check_kernel(kernel)
    return pm.execute_notebook(str(nb), str(out), parameters=params, kernel_name=kernel, cwd=str(ROOT), progress_bar=False,
                               config=kernel_config())

def execute(nb: Path, params: dict, out: Path, kernel: str) -> float:
    "Run one notebook with papermill; on failure print the error and the executed copy, and exit 1."
    import papermill as pm
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    try: execute_notebook(nb, params, out, kernel)
    except pm.PapermillExecutionError as e:
        sys.stderr.write(f"\nFAILED: {nb.relative_to(ROOT)} {params or ''}\n{e.ename}: {e.evalue}\nexecuted copy with the traceback: {out}\n")
        sys.exit(1)
    return time.time() - t0

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--only", nargs="+", metavar="NOTEBOOK", help="run only these notebooks (names under nbs/figures, without .ipynb)")
    ap.add_argument("-p", "--param", nargs="+", action="append", default=[], metavar=("NAME", "VALUE"),
                    help="set a parameter; several values sweep it (repeat -p for more parameters)")
    ap.add_argument("--runs-dir", type=Path, default=FIGURES / "_runs", help="where executed copies go (default figures/_runs)")
    ap.add_argument("--kernel", default="python3", help="Jupyter kernel (default python3, the venv's)")
    ap.add_argument("--dry-run", action="store_true", help="print the runs and exit")
    ap.add_argument("--no-sim", action="store_true", help="skip the simulated study's renderings (figures/sim_*)")
    ap.add_argument("--sim-only", action="store_true", help="only the simulated study's renderings (figures/sim_*, figures/ablation.*)")
    ap.add_argument("--sim-dir", type=Path, default=SIM_DIR, help="the simulated study's outputs (default data/sim)")
    a = ap.parse_args(argv)
    grid = []
    for p in a.param:
        if len(p) < 2: ap.error(f"-p {p[0]}: give a value")
        grid.append((p[0], [value(v) for v in p[1:]]))
    if len({k for k, _ in grid}) < len(grid): ap.error("a parameter is given twice; list all its values after one -p")
    nbs = notebooks(a.only)
    if a.no_sim and a.sim_only: ap.error("--no-sim and --sim-only exclude each other")
    runs = plan(nbs, grid, a.runs_dir.resolve())
    if a.sim_only:                                  # the default runs of READ_SIM are themselves sim renderings (they read data/sim)
        runs = [r for r in runs if r[0].stem in READ_SIM and a.sim_dir.resolve() == SIM_DIR.resolve()]
    if not a.no_sim:
        sim, notes = sim_plan(nbs, grid, a.runs_dir.resolve(), a.sim_dir)
        runs += sim
        for n in notes: print(n, file=sys.stderr)
    if a.dry_run:
        for nb, p, out in runs: print(f"{nb.relative_to(ROOT)} {p} -> {out}")
        return
    venv_bin = str(Path(sys.executable).parent)
    os.environ["PATH"] = venv_bin + os.pathsep + os.environ.get("PATH", "")      # the kernel and its tools from the venv
    for k, v in KERNEL_ENV.items(): os.environ.setdefault(k, v)
    total = time.time()
    for i, (nb, p, out) in enumerate(runs, 1):
        print(f"[{i}/{len(runs)}] {nb.relative_to(ROOT)} {p or '(defaults)'}", flush=True)
        dest = Path(p["out_dir"]) if "out_dir" in p else FIGURES
        before = stamps(dest)
        secs = execute(nb, p, out, a.kernel)
        new = [f for f, t in sorted(stamps(dest).items()) if before.get(f) != t]
        for f in new: print(f"    {f}")
        if not new: print(f"    (wrote nothing to {dest})")
        print(f"    executed copy: {out}  ({secs:.0f} s)", flush=True)
    print(f"done: {len(runs)} notebook run(s) in {time.time() - total:.0f} s")

if __name__ == "__main__": main()
