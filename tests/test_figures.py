"""The figure notebooks under nbs/figures, each executed by papermill with its defaults into a temporary out_dir, and
their outputs checked: figures (non-empty PNG and PDF), Table II's and Table III's numbers against the paper's, the
Stage I CSV's shape and intervals; and the runner .ci/figures.py (sweep plan, failing loudly)."""
import os, subprocess, sys
from pathlib import Path
import numpy as np
import pandas as pd
import pytest
from advguide.figures import CONFIGS, CALIBRATIONS
from advguide.trials import TASKS, CONDITIONS, paper_root, round_half_up

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ("table2_eta2", "table3_policy", "rq1_diagnostics", "sample_contrast")

def execute(name: str, out_dir: Path, **params) -> Path:
    "Run nbs/figures/<name>.ipynb under papermill (the venv's python3 kernel) with out_dir and `params`."
    import papermill as pm
    out = out_dir / "_runs" / f"{name}.ipynb"; out.parent.mkdir(parents=True, exist_ok=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PATH", str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
        mp.setenv("MPLBACKEND", "Agg"); mp.setenv("HF_HUB_OFFLINE", "1")
        pm.execute_notebook(str(ROOT / "nbs" / "figures" / f"{name}.ipynb"), str(out), parameters={"out_dir": str(out_dir), **params},
                            kernel_name="python3", cwd=str(ROOT), progress_bar=False)
    return out

@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    "Every figure notebook run once with its defaults into one temporary folder."
    d = tmp_path_factory.mktemp("figures")
    for name in NOTEBOOKS: execute(name, d)
    return d

def check_figure(d: Path, name: str):
    "Non-empty PNG and PDF, and a LaTeX figure environment that includes the PDF."
    png, pdf = (d / f"{name}.png").read_bytes(), (d / f"{name}.pdf").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    assert pdf[:5] == b"%PDF-" and len(pdf) > 5000
    assert f"\\includegraphics[width=\\linewidth]{{{name}.pdf}}" in (d / f"{name}.tex").read_text()

def test_every_figure_notebook_is_covered():
    assert sorted(p.stem for p in (ROOT / "nbs" / "figures").glob("*.ipynb")) == sorted(NOTEBOOKS)

def test_table2_is_the_published_table(outputs):
    t = pd.read_csv(outputs / "table2_eta2.csv", index_col="Calibration")
    pub = pd.read_csv(paper_root() / "table2_eta2.csv", index_col="calibration")
    assert list(t.index) == list(CALIBRATIONS) and list(t.columns) == [*TASKS, "Mean"]
    assert np.array_equal(t.to_numpy(), pub.loc[list(CALIBRATIONS), [*TASKS, "Mean"]].to_numpy())
    assert t.loc["Value", "Mean"] == 0.026 and t.loc["Raw", "Mean"] == 0.092
    tex = (outputs / "table2_eta2.tex").read_text()
    assert all(s in tex for s in (r"\toprule", r"\midrule", r"\bottomrule", r"\label{tab:calibration_scale}", "published"))
    # bold column minima: Value everywhere but PhoneH, where Temporal is lowest
    assert r"\textbf{Value} & \textbf{0.053} & 0.027 & \textbf{0.013} & \textbf{0.010} & \textbf{0.026} \\" in tex
    assert r"\textbf{Temporal} & 0.071 & \textbf{0.023} & 0.053 & 0.028 & 0.044 \\" in tex
    assert not (outputs / "table2_eta2_pipeline.csv").exists()          # no pipeline Stage-II output given

def test_table2_from_a_pipeline_output(tmp_path):
    own = pd.DataFrame({"calibration": ["raw", "global", "temporal", "value"], "task": "Synthetic", "eta2": [0.3, 0.2, 0.1, 0.05]})
    own.to_csv(tmp_path / "stage2_eta2.csv", index=False)
    execute("table2_eta2", tmp_path, pipeline_eta2=str(tmp_path / "stage2_eta2.csv"))
    t = pd.read_csv(tmp_path / "table2_eta2_pipeline.csv", index_col="Calibration")
    assert list(t.index) == list(CALIBRATIONS) and t.Synthetic.tolist() == [0.3, 0.2, 0.1, 0.05] and t.Mean.tolist() == t.Synthetic.tolist()
    assert r"\textbf{0.050}" in (tmp_path / "table2_eta2_pipeline.tex").read_text()
    assert (tmp_path / "table2_eta2.csv").exists()                      # the published table is written as well

def test_table3_success_cells_are_the_published_rates(outputs):
    t = pd.read_csv(outputs / "table3_policy.csv", index_col="Condition")
    pub = pd.read_csv(paper_root() / "table3_policy.csv").set_index(["metric", "condition"])
    assert list(t.index) == list(CONDITIONS)
    for c in CONDITIONS:
        for task in TASKS:
            assert t.loc[c, f"Task success/{task}"] == pytest.approx(pub.loc[("success", c), task], abs=1e-12)
            assert t.loc[c, f"Task progress/{task}"] == pub.loc[("progress", c), task]
            lo, hi = t.loc[c, f"Task success/{task}/low"], t.loc[c, f"Task success/{task}/high"]
            assert 0 <= lo <= t.loc[c, f"Task success/{task}"] <= hi <= 1
        assert round_half_up(t.loc[c, "Task success/Mean"], 2) == pub.loc[("success", c), "Mean"]
        assert t.loc[c, "Task progress/Mean"] == pub.loc[("progress", c), "Mean"]
    assert t.filter(like="Task progress/").filter(regex="/(low|high)$").isna().all().all()   # progress: means only, no interval
    assert t.loc["SFT Init", "Task success/PhoneH/high"] == pytest.approx(0.16112515805281938)        # Wilson, 0 of 20
    tex = (outputs / "table3_policy.tex").read_text()
    assert r"\begin{table*}" in tex and r"\multicolumn{5}{c}{Task success}" in tex and "reconstructed" in tex
    assert r"\textbf{Weight} & \textbf{0.88}" in tex and r"\textbf{0.80} {\scriptsize [0.58, 0.92]}" in tex

def test_rq1_has_seven_configurations_and_two_diagnostics(outputs):
    check_figure(outputs, "rq1_diagnostics")
    r = pd.read_csv(outputs / "rq1_diagnostics.csv")
    assert len(r) == 14 and set(r.diagnostic) == {"R_int", "R_prog"} and r.task.nunique() == 1
    assert set(zip(r.critic, r.advantage)) == set(CONFIGS) and not r.duplicated(["critic", "advantage", "diagnostic"]).any()
    assert ((r.low <= r.value) & (r.value <= r.high)).all() and r[["low", "value", "high"]].stack().between(0, 1).all()
    assert (r.units >= 2).all() and (r.n_boot == 2000).all()
    tex = (outputs / "rq1_diagnostics.tex").read_text()
    assert "0.639--0.773" in tex and "only in its figure image" in tex and r"\label{fig:rq1_diagnostics}" in tex

def test_sample_contrast_pairs(outputs):
    check_figure(outputs, "sample_contrast")
    s = pd.read_csv(outputs / "sample_contrast.csv")
    assert s.kind.value_counts().to_dict() == {"intervention": 3, "progress": 3}
    for col in ("red_frames", "green_frames"):
        frames = s[col].str.split().map(lambda v: [int(x) for x in v])
        assert (frames.map(len) == 3).all() and frames.map(lambda v: v == sorted(v)).all()   # three frames, in temporal order
    # an intervention's policy window ends right before its takeover window starts
    iv = s[s.kind == "intervention"]
    assert (iv.red_frames.str.split().str[-1].astype(int) < iv.green_frames.str.split().str[0].astype(int)).all()

def test_runner_plans_a_sweep():
    out = subprocess.run([sys.executable, ".ci/figures.py", "--dry-run", "--only", "rq1_diagnostics", "-p", "n_boot", "2000", "-p", "seed", "0", "1", "2"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout.splitlines()
    assert len(out) == 3 and all("'n_boot': 2000" in l for l in out)
    assert [l.split("'seed': ")[1][0] for l in out] == ["0", "1", "2"]
    assert len({l.split(" -> ")[1] for l in out}) == 3 and all("figures/_runs/rq1_diagnostics/seed-" in l for l in out)

def test_runner_fails_loudly(tmp_path):
    r = subprocess.run([sys.executable, ".ci/figures.py", "--only", "table2_eta2", "-p", "eta2_csv", str(tmp_path / "missing.csv"),
                        "-p", "out_dir", str(tmp_path), "--runs-dir", str(tmp_path / "_runs")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 1 and "FAILED: nbs/figures/table2_eta2.ipynb" in r.stderr and "FileNotFoundError" in r.stderr
    assert (tmp_path / "_runs" / "table2_eta2.ipynb").exists()          # the executed copy, with the traceback
    r = subprocess.run([sys.executable, ".ci/figures.py", "--only", "nope"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 1 and "no notebook 'nope'" in r.stderr

def test_figures_module_imports_without_torch():
    out = subprocess.run([sys.executable, "-c", "import sys, advguide.figures; print('torch' in sys.modules)"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
