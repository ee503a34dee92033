"""`make docs`: the offline site has a page per notebook, with its equations, images and API entries, and serves its
maths library itself."""
import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("docs_build", ROOT / ".ci" / "docs.py")
docs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(docs)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("docs")
    out = tmp / "html"
    subprocess.run([sys.executable, str(ROOT / ".ci" / "docs.py"), "--out", str(out)], check=True, cwd=tmp,
                   capture_output=True, text=True)
    return out


def page(site: Path, nb: Path) -> Path:
    rel = nb.relative_to(docs.NBS)
    return site / ("readme.html" if rel == Path("index.ipynb") else rel.with_suffix(".html"))


def _has_images(nb: Path) -> bool:
    d = json.loads(nb.read_text())
    return any("image/png" in (o.get("data") or {}) for c in d["cells"] for o in c.get("outputs", []))


def test_every_notebook_has_a_page_with_its_equations_and_images(site):
    for nb in docs.notebooks():
        html = page(site, nb).read_text()
        md = "".join("".join(c["source"]) for c in json.loads(nb.read_text())["cells"] if c["cell_type"] == "markdown")
        md = re.sub(r"```.*?```|`[^`]*`", "", md, flags=re.S)                   # code is not maths ($ENV_VAR)
        if re.search(r"\$[^$\s][^$]*\$", md): assert 'class="math' in html, f"{nb.name}: equations not rendered"
        if _has_images(nb): assert "<img" in html, f"{nb.name}: its plots are missing"


def test_api_entries_for_exported_names(site):
    html = (site / "07_calibrate.html").read_text()
    for name in ("value_bins", "temporal_bins", "Calibrator.fit"):
        assert re.search(rf"<h3[^>]*>{re.escape(name)}", html), name


def test_maths_served_by_the_site_itself(site):
    html = (site / "04_advantage.html").read_text()
    scripts = re.findall(r'<script[^>]+src="([^"]+)"', html)
    assert any("mathjax" in s and not s.startswith("http") for s in scripts), scripts
    assert not any(s.startswith(("http://", "https://", "//")) for s in scripts), scripts
    assert (site / "_static" / "mathjax" / "tex-chtml.js").is_file()


def test_directives_are_stripped_and_hidden_cells_dropped():
    assert docs.strip_directives("#| export\n#| hide\nx = 1") == "x = 1"
    assert docs.directives("#| default_exp calibrate\nimport x") == {"default_exp": "calibrate"}
    assert docs.defined_names("@patch\ndef fit(self: Calibrator, u): pass\ndef _p(): pass\nclass A: pass") == ["Calibrator.fit", "A"]
