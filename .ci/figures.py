"""Regenerate the paper's figures and tables: execute every nbs/figures/*.ipynb with papermill.

    python .ci/figures.py                                  # all figure notebooks, their defaults, into figures/
    python .ci/figures.py --only rq1_diagnostics -p n_boot 2000 -p seed 0 1 2   # a sweep: one run per seed
    python .ci/figures.py --dry-run ...                    # print the runs, execute nothing

Executed copies go to figures/_runs/ (git-ignored). A parameter given several values is swept (the product over all
swept parameters): each run of a sweep writes to its own folder figures/_runs/<notebook>/<swept name>-<value>_.../ (outputs
and the executed notebook) unless `-p out_dir ...` is given. The first failing notebook stops the run with its error
and the path of its executed copy (exit status 1). `make figures` runs this with the defaults."""
import argparse, ast, itertools, os, sys, time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NBS, FIGURES = ROOT / "nbs" / "figures", ROOT / "figures"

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
                d = runs_dir / nb.stem / tag({k: p[k] for k in swept}); p = {**p, "out_dir": str(d)}; out = d / nb.name
            else: out = runs_dir / nb.name
            runs.append((nb, p, out))
    return runs

def stamps(folder: Path) -> dict:
    "Modification time (ns) of each file directly in `folder`."
    return {p: p.stat().st_mtime_ns for p in folder.glob("*") if p.is_file()} if folder.is_dir() else {}

def execute(nb: Path, params: dict, out: Path, kernel: str) -> float:
    "Run one notebook with papermill; on failure print the error and the executed copy, and exit 1."
    import papermill as pm
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    try: pm.execute_notebook(str(nb), str(out), parameters=params, kernel_name=kernel, cwd=str(ROOT), progress_bar=False)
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
    a = ap.parse_args(argv)
    grid = []
    for p in a.param:
        if len(p) < 2: ap.error(f"-p {p[0]}: give a value")
        grid.append((p[0], [value(v) for v in p[1:]]))
    if len({k for k, _ in grid}) < len(grid): ap.error("a parameter is given twice; list all its values after one -p")
    runs = plan(notebooks(a.only), grid, a.runs_dir.resolve())
    if a.dry_run:
        for nb, p, out in runs: print(f"{nb.relative_to(ROOT)} {p} -> {out}")
        return
    venv_bin = str(Path(sys.executable).parent)
    os.environ["PATH"] = venv_bin + os.pathsep + os.environ.get("PATH", "")      # the kernel and its tools from the venv
    for k, v in (("HF_HUB_OFFLINE", "1"), ("MPLBACKEND", "Agg"), ("PYDEVD_DISABLE_FILE_VALIDATION", "1")): os.environ.setdefault(k, v)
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
