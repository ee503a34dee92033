"""Notebooks committed with their outputs: regenerate them, or check that they are current.

    python .ci/outputs.py              # execute every notebook in place (slow cells skipped, as nbdev_test) -> make outputs
    python .ci/outputs.py nbs/07_calibrate.ipynb ...   # only these
    python .ci/outputs.py --check      # cheap: every notebook's outputs were made from its current code cells

The record is `nbs/outputs.json`: notebook -> sha256 of its code cells' sources at the time its outputs were made.
`make test` runs `--check`, so a notebook whose code changed after its outputs were made fails with the fix (run
`make outputs`), without executing anything. Outputs are scrubbed of machine paths (the checkout's folder, the home
folder, temporary folders) before they are written."""
import argparse, hashlib, json, os, re, subprocess, sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from nbcells import directives  # noqa: E402  (the .ci folder's own module)

ROOT = Path(__file__).resolve().parents[1]
NBS = ROOT / "nbs"
RECORD = NBS / "outputs.json"
DISPLAY = "import pandas as _pd\n_pd.set_option('display.width', 120)\n_pd.set_option('display.max_columns', 30)"
SKIP_FLAGS = {"slow"}                                              # settings.ini tst_flags: cells nbdev_test skips
TMP = re.compile(r"/tmp/[A-Za-z0-9_.-]+")
STAMP = re.compile(r"\d{8}T\d{6}")                                 # a file name's time stamp: differs every run
BAR = re.compile(r"[█▏▎▍▌▋▊▉]|\|\s*\d+/\d+ \[|\d+\.\d+% \[")           # a console progress bar's line


def notebooks() -> list[Path]:
    "The notebooks committed with outputs: the library chapters, the README notebook and the figure notebooks."
    return sorted(NBS.glob("*.ipynb")) + sorted((NBS / "figures").glob("*.ipynb"))


def source_hash(nb: dict) -> str:
    "sha256 of a notebook's code cells' sources, in order (what its outputs were made from)."
    srcs = ["".join(c["source"]) if isinstance(c["source"], list) else c["source"] for c in nb["cells"]
            if c["cell_type"] == "code"]
    return hashlib.sha256(json.dumps(srcs).encode()).hexdigest()


def skipped(src: str) -> bool:
    "Does nbdev_test skip this code cell (a skip flag, or `#| eval: false`)?"
    d = directives(src)
    return bool(SKIP_FLAGS & set(d)) or d.get("eval:", d.get("eval", "")).lower() == "false"


def scrub(text: str) -> str:
    "Output text without machine paths: the checkout's folder becomes '.', the home folder '~', temp folders /tmp/…."
    text = text.replace(str(ROOT), ".").replace(str(Path.home()), "~")
    return STAMP.sub("<time>", TMP.sub("/tmp/…", text))


def drop_bars(text: str) -> str:
    "Stream text without console progress-bar lines (they are live feedback, not a result; the bar redraws with \\r)."
    lines = [l.rsplit("\r", 1)[-1] for l in text.splitlines(keepends=True)]
    return "".join(l for l in lines if not BAR.search(l))


def _scrub_outputs(cell):
    for o in cell.get("outputs", []):
        if "text" in o: o["text"] = drop_bars(scrub("".join(o["text"]) if isinstance(o["text"], list) else o["text"]))
        for k, v in (o.get("data") or {}).items():
            if k.startswith("text/"): o["data"][k] = scrub("".join(v) if isinstance(v, list) else v)
        if "traceback" in o: o["traceback"] = [scrub(t) for t in o["traceback"]]
    cell["outputs"] = [o for o in cell.get("outputs", []) if o.get("output_type") != "stream" or o["text"].strip()]


def execute(path: Path) -> str:
    "Execute notebook `path` in its folder, write it back with its outputs (clean, scrubbed); returns its source hash."
    from execnb.nbio import read_nb, write_nb
    from execnb.shell import CaptureShell
    os.environ.setdefault("IN_TEST", "1")
    nb = read_nb(path)
    cwd = os.getcwd()
    os.chdir(path.parent)
    shell = CaptureShell(path)
    shell.run(DISPLAY)                                            # tables' plain text (the README's) shows every column
    try: shell.run_all(nb, exc_stop=True, preproc=lambda c: c.cell_type != "code" or skipped(c.source))
    finally: os.chdir(cwd)
    for c in nb.cells:
        if c.cell_type == "code": _scrub_outputs(c)
    write_nb(nb, path)
    from nbdev.clean import nbdev_clean
    nbdev_clean.__wrapped__(fname=str(path))                                      # the form `make test` checks
    return source_hash(json.loads(path.read_text()))


def check(paths: list[Path]) -> list[str]:
    "Problems: notebooks whose code changed after their outputs were made, or that were never executed."
    rec = json.loads(RECORD.read_text()) if RECORD.is_file() else {}
    bad = []
    for p in paths:
        key = str(p.relative_to(ROOT))
        h = source_hash(json.loads(p.read_text()))
        if rec.get(key) != h: bad.append(f"{key}: outputs not made from its current code cells" if key in rec
                                          else f"{key}: no outputs on record")
    return bad


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="*", type=Path, help="notebooks (default: all)")
    ap.add_argument("--check", action="store_true", help="only check the record (no execution)")
    ap.add_argument("--workers", type=int, default=int(os.environ.get("ADVGUIDE_TEST_WORKERS", 2)))
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)     # a worker: execute one notebook, print its hash
    a = ap.parse_args(argv)
    if a.one:
        print(execute(a.paths[0].resolve()))
        return
    paths = [p.resolve() for p in a.paths] or notebooks()
    if stray := sorted(set(paths) - set(notebooks())):          # e.g. nbs/study/sim_study.ipynb runs the whole study
        sys.exit(f"not a notebook committed with outputs: {', '.join(map(str, stray))}; this tool runs only "
                 f"nbs/*.ipynb and nbs/figures/*.ipynb (the study notebook runs with `make study`)")
    if a.check:
        bad = check(paths)
        for b in bad: print("FAIL:", b)
        if bad: sys.exit("run `make outputs` (or `python .ci/outputs.py NOTEBOOK`) and commit the notebooks")
        print(f"outputs current for {len(paths)} notebooks")
        return
    rec = json.loads(RECORD.read_text()) if RECORD.is_file() else {}
    def one(p: Path) -> str:                                   # each notebook in a fresh interpreter, as nbdev_test does
        r = subprocess.run([sys.executable, __file__, "--one", str(p)], capture_output=True, text=True)
        if r.returncode: sys.exit(f"{p.relative_to(ROOT)} failed:\n{r.stderr[-4000:]}")
        print(f"executed {p.relative_to(ROOT)}", flush=True)
        return r.stdout.strip().splitlines()[-1]
    with ThreadPoolExecutor(a.workers) as ex:
        for p, h in zip(paths, ex.map(one, paths)):
            rec[str(p.relative_to(ROOT))] = h
    tmp = RECORD.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(dict(sorted(rec.items())), indent=1) + "\n")
    tmp.replace(RECORD)


if __name__ == "__main__":
    main()
