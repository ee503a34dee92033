"""Build the documentation site offline: every notebook (with its committed outputs) rendered by Sphinx + myst-nb.

    python .ci/docs.py                 # -> _build/html/index.html (open it in a browser; no network needed)
    python .ci/docs.py --out DIR       # another output folder

Each notebook is copied to a staging folder (`_build/docs/`), where nbdev's directives are removed, `#| hide` cells are
dropped, and after every exported cell an API entry (nbdev's `show_doc` of each public name the cell defines) is
inserted as markdown. Sphinx then renders the staged notebooks without executing them (their outputs are the committed
ones: `make outputs` regenerates those) and serves MathJax from the site itself (`sphinx-mathjax-offline`), so pages
with equations render with no network."""
import argparse, ast, importlib, json, shutil, sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from nbcells import directives, strip_directives  # noqa: E402  (the .ci folder's own module)

ROOT = Path(__file__).resolve().parents[1]
NBS = ROOT / "nbs"

CONF = '''project = "advguide"
author = "advguide developers"
extensions = ["myst_nb", "sphinx-mathjax-offline"]
myst_enable_extensions = ["dollarmath", "amsmath", "attrs_inline"]
nb_execution_mode = "off"
nb_output_stderr = "remove"
html_theme = "alabaster"
html_title = "advguide"
exclude_patterns = ["_build"]
suppress_warnings = ["myst.header", "misc.highlighting_failure", "mystnb.unknown_mime_type"]
'''


def notebooks() -> list[Path]:
    "The notebooks of the site, in reading order: the README notebook, the library chapters, the figure notebooks."
    lib = [p for p in sorted(NBS.glob("*.ipynb")) if p.name != "index.ipynb"]
    return [NBS / "index.ipynb", *lib, *sorted((NBS / "figures").glob("*.ipynb"))]


def defined_names(src: str) -> list[str]:
    "Public names a cell defines at top level: functions, classes, and `@patch` methods as Class.method."
    try: tree = ast.parse(src)
    except SyntaxError: return []
    names = []
    for node in tree.body:
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)): continue
        patched = any((isinstance(d, ast.Name) and d.id == "patch") or
                      (isinstance(d, ast.Call) and getattr(d.func, "id", None) == "patch") for d in node.decorator_list)
        if patched and node.args.args and node.args.args[0].annotation is not None:
            ann = node.args.args[0].annotation
            cls = ann.id if isinstance(ann, ast.Name) else ast.unparse(ann).split("|")[0].strip()
            names.append(f"{cls}.{node.name}")
        elif not node.name.startswith("_"): names.append(node.name)
    return names


def api_entry(module, name: str) -> str | None:
    "nbdev's `show_doc` markdown of `module.name` (None when the name is not found there)."
    from nbdev.showdoc import show_doc
    obj = module
    for part in name.split("."):
        obj = getattr(obj, part, None)
        if obj is None: return None
    md = show_doc(obj, name=name)._repr_markdown_()
    return "\n".join(l for l in md.splitlines() if not l.startswith("[source]"))   # no links to a forge: offline site


def stage(nb: Path, dest: Path) -> Path:
    "Write the site's copy of notebook `nb` to `dest`: directives stripped, hidden cells dropped, API entries added."
    d = json.loads(nb.read_text())
    module, cells = None, []
    for c in d["cells"]:
        src = "".join(c["source"]) if isinstance(c["source"], list) else c["source"]
        if c["cell_type"] != "code":
            cells.append(c)
            continue
        dr = directives(src)
        if "default_exp" in dr: module = importlib.import_module(f"advguide.{dr['default_exp']}")
        if "hide" in dr or "default_exp" in dr and not strip_directives(src).strip(): continue
        cells.append({**c, "source": strip_directives(src)})
        if module is not None and ({"export", "exports"} & set(dr)):
            entries = [e for e in (api_entry(module, n) for n in defined_names(src)) if e]
            if entries: cells.append({"cell_type": "markdown", "id": f"{c.get('id', len(cells))}-api", "metadata": {},
                                      "source": "\n\n".join(entries)})
    d["cells"] = cells
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(d, indent=1))
    return dest


def index_page(pages: list[str]) -> str:
    "The site's root page: the README notebook's page and a table of contents of the others."
    toc = "\n".join(pages)
    return f"# advguide\n\n```{{toctree}}\n:maxdepth: 1\n\n{toc}\n```\n"


def build(out: Path = ROOT / "_build" / "html", staging: Path = ROOT / "_build" / "docs", quiet: bool = True) -> Path:
    "Stage every notebook and render the site into `out` with Sphinx; returns `out`."
    from sphinx.cmd.build import build_main
    if staging.exists(): shutil.rmtree(staging)
    staging.mkdir(parents=True)
    (staging / "conf.py").write_text(CONF)
    pages = []
    for nb in notebooks():
        rel = nb.relative_to(NBS)
        rel = Path("readme.ipynb") if rel == Path("index.ipynb") else rel          # the site's own index is the toc
        stage(nb, staging / rel)
        pages.append(str(rel.with_suffix("")))
    (staging / "index.md").write_text(index_page(pages))
    args = [str(staging), str(out), "-b", "html", "-j", "1"] + (["-q"] if quiet else [])
    if build_main(args) != 0: raise SystemExit("sphinx failed: see its messages above")
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=ROOT / "_build" / "html", help="output folder (default _build/html/)")
    a = p.parse_args()
    sys.path.insert(0, str(ROOT))
    print(build(a.out) / "index.html")
