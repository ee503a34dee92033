"""The figure notebooks under nbs/figures, each executed by papermill with its defaults into a temporary out_dir, and
their outputs checked: figures (non-empty PNG and PDF), Table II's and Table III's numbers against the paper's, the
Stage I CSV's shape and intervals; the simulated study's renderings from tiny fake CSVs in the data/sim schema (their
tables' contents); and the runner .ci/figures.py (sweep and sim plans, failing loudly)."""
import importlib.util, os, subprocess, sys
from pathlib import Path
import numpy as np
import pandas as pd
import pytest
from advguide.figures import ABLATIONS, CONFIGS, CALIBRATIONS
from advguide.trials import TASKS, CONDITIONS, paper_root, round_half_up, wilson

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ("table2_eta2", "table3_policy", "rq1_diagnostics", "sample_contrast", "overview", "ablation", "controls")
DEFAULT_RUNS = NOTEBOOKS[:5]  # ablation's and controls' defaults read data/sim, which may not exist: tested on fake data below
_spec = importlib.util.spec_from_file_location("ci_figures", ROOT / ".ci" / "figures.py")
runner = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(runner)  # .ci/figures.py: the same papermill settings as `make figures` (IPC kernel, its environment)
SIM_TASKS = ("transfer", "insertion")
SIM_CONDITIONS = (*CONDITIONS, *(c for c in ABLATIONS if c != "Weight"),
                  "Weight · Oracle", "SFT-continued", "Weight · Screened")  # every condition the study writes

def execute(notebook: str, out_dir: Path, **params) -> Path:
    "Run nbs/figures/<notebook>.ipynb under papermill (the venv's python3 kernel) with out_dir and `params`."
    out = out_dir / "_runs" / f"{params.get('name', notebook)}.ipynb"
    out.parent.mkdir(parents=True, exist_ok=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PATH", str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
        for k, v in runner.KERNEL_ENV.items(): mp.setenv(k, v)
        runner.execute_notebook(ROOT / "nbs" / "figures" / f"{notebook}.ipynb", {"out_dir": str(out_dir), **params}, out)
    return out

@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    "Every figure notebook run once with its defaults into one temporary folder."
    d = tmp_path_factory.mktemp("figures")
    for name in DEFAULT_RUNS: execute(name, d)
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
    assert (r.n_boot == 2000).all()
    tex = (outputs / "rq1_diagnostics.tex").read_text()
    assert "0.639--0.773" in tex and "only in its figure image" in tex and r"\label{fig:rq1_diagnostics}" in tex

def test_rq1_default_data_is_big_enough_for_informative_intervals(outputs):
    r = pd.read_csv(outputs / "rq1_diagnostics.csv")
    n = r.groupby("diagnostic").units.min()
    assert n["R_int"] >= 100 and n["R_prog"] >= 100                     # >= 100 takeover events and >= 100 matched pairs
    assert ((r.high - r.low) < 0.5).all() and not ((r.high - r.low) == 0).any()   # the 6-event example gave 0.17-1.0 and [1.0, 1.0]
    tex = (outputs / "rq1_diagnostics.tex").read_text()
    assert f"({n['R_int']} takeover events)" in tex and r"\texttt{advguide.synth}" in tex
    assert str(ROOT) not in tex and "/tmp" not in tex                   # no machine path (the data is written to a scratch folder)

def test_tables_are_also_figures(outputs):
    for name in ("table2_eta2", "table3_policy"):
        png, pdf = (outputs / f"{name}.png").read_bytes(), (outputs / f"{name}.pdf").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000 and pdf[:5] == b"%PDF-"
        assert r"\begin{tabular}" in (outputs / f"{name}.tex").read_text()   # the .tex stays the table, not a figure include

def test_overview_renders(outputs):
    check_figure(outputs, "overview")
    tex = (outputs / "overview.tex").read_text()
    assert r"\label{fig:teaser}" in tex and all(s in tex for s in ("Stage I ", "Stage II ", "Stage III "))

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
    assert np.isfinite(s[["red_adv", "green_adv"]].to_numpy()).all()   # each strip's advantage, shown on the image
    assert "mean advantage" in (outputs / "sample_contrast.tex").read_text()

def fake_sim(d: Path, n_trials: int = 6) -> dict:
    "Tiny CSVs in the data/sim schema under `d` (rq1, eta2, trials, ablation, contrasts); returns their paths."
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    rq1 = pd.DataFrame([dict(task=t, critic=c, advantage=a, diagnostic=g, value=v, low=v - 0.05, high=v + 0.05, ci="bca", n_boot=500,
                             units=40 + 10 * i, skipped=0)
                        for i, t in enumerate(SIM_TASKS) for g in ("R_int", "R_prog", "GT")
                        for (c, a), v in zip(CONFIGS, rng.uniform(0.55, 0.9, 7).round(3))])
    eta2 = pd.DataFrame([dict(calibration=c, task=t, eta2=round(0.1 / (k + 1) + 0.01 * i, 4))
                         for i, t in enumerate(SIM_TASKS) for k, c in enumerate(CALIBRATIONS)])
    k = rng.integers(0, 5, len(SIM_TASKS) * len(SIM_CONDITIONS) * n_trials)
    trials = pd.DataFrame([dict(task=t, condition=c, trial=i + 1, init_id=i) for t in SIM_TASKS for c in SIM_CONDITIONS for i in range(n_trials)])
    trials = trials.assign(completed=k, n_subtasks=4, success=k == 4, termination=np.where(k == 4, "success", "timeout"),
                           failure=np.where(k == 4, "", "drop"), steps=100, intervention_frac=0.0)
    kind = dict(zip(ABLATIONS, ["construction"] * 3 + ["reference"] + ["calibration"] * 2))
    abl = pd.DataFrame([dict(task=t, condition=c, kind=kind[c], critic=c.split(" · ")[1].split()[0] if kind[c] == "construction" else "IQL",
                             advantage="Q-V" if kind[c] == "construction" else "n-step TD",
                             calibration=c.split(" · ")[1] if kind[c] == "calibration" else "Value",
                             R_int=0.6 + 0.02 * i, R_prog=0.8 + 0.01 * i + 0.05 * j, eta2=0.02 * (i + 1) + 0.01 * j)
                        for j, t in enumerate(SIM_TASKS) for i, c in enumerate(ABLATIONS)])
    pairs = (("Weight · Oracle", "SFT Init"), ("SFT-continued", "SFT Init"), ("Weight", "Filter"))
    con = pd.DataFrame([dict(task=t, a=a, b=b, metric=m, seed=sd, n_pairs=n_trials * (2 if sd == "pooled" else 1),
                             diff=0.1 * i - 0.05 * j, low=0.1 * i - 0.2 if sd == "pooled" else np.nan,
                             high=0.1 * i + 0.1 if sd == "pooled" else np.nan, seed_level="coarse: 2 seeds" if sd == "pooled" else "")
                        for j, t in enumerate(SIM_TASKS) for i, (a, b) in enumerate(pairs) for m in ("progress", "success")
                        for sd in ("0", "1", "pooled")])
    out = {n: d / f"{n}.csv" for n in ("rq1", "eta2", "trials", "ablation", "contrasts")}
    for n, f in (("rq1", rq1), ("eta2", eta2), ("trials", trials), ("ablation", abl), ("contrasts", con)): f.to_csv(out[n], index=False)
    return out

@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    "The simulated study's renderings of fake data/sim CSVs, as .ci/figures.py runs them, into one temporary folder."
    d = tmp_path_factory.mktemp("sim")
    src = fake_sim(d / "data")
    execute("rq1_diagnostics", d, results_csv=str(src["rq1"]), name="sim_rq1_diagnostics")
    execute("table2_eta2", d, pipeline_eta2=str(src["eta2"]), pipeline_name="sim_table2_eta2")
    execute("table3_policy", d, trials_csv=str(src["trials"]), name="sim_table3_policy", n_boot=200)
    execute("ablation", d, trials_csv=str(src["trials"]), ablation_csv=str(src["ablation"]), n_boot=200)
    execute("controls", d, contrasts_csv=str(src["contrasts"]))
    return d, {k: pd.read_csv(v) for k, v in src.items()}

def test_sim_rq1_from_results(sim):
    d, src = sim
    check_figure(d, "sim_rq1_diagnostics")
    r = pd.read_csv(d / "sim_rq1_diagnostics.csv")
    pd.testing.assert_frame_equal(r, src["rq1"])                      # the saved results, drawn as they are (no training)
    assert not list(d.glob("rq1_diagnostics.*"))                        # the default outputs are not touched
    tex = (d / "sim_rq1_diagnostics.tex").read_text()
    assert r"\label{fig:sim_rq1_diagnostics}" in tex and "tasks: transfer, insertion" in tex and "ground truth" in tex and "40--50" in tex

def test_sim_rq1_with_vlm_segments(tmp_path):
    rq1 = pd.read_csv(fake_sim(tmp_path / "data")["rq1"])
    vlm = rq1[rq1.diagnostic == "R_prog"].assign(diagnostic="R_prog (VLM)")
    vlm.loc[vlm.index[0], ["value", "low", "high", "ci"]] = [np.nan, np.nan, np.nan, "undefined: r_prog: no stalled segment to compare"]
    pd.concat([rq1, vlm]).to_csv(tmp_path / "rq1_vlm.csv", index=False)
    execute("rq1_diagnostics", tmp_path, results_csv=str(tmp_path / "rq1_vlm.csv"), name="sim_rq1_vlm")
    assert (tmp_path / "sim_rq1_vlm.png").is_file() and "VLM segments" in (tmp_path / "sim_rq1_vlm.tex").read_text()
    assert (pd.read_csv(tmp_path / "sim_rq1_vlm.csv").diagnostic == "R_prog (VLM)").sum() == len(vlm)

def test_sim_table2(sim):
    d, src = sim
    t = pd.read_csv(d / "sim_table2_eta2.csv", index_col="Calibration")
    pub = pd.read_csv(paper_root() / "table2_eta2.csv", index_col="calibration")
    assert list(t.index) == list(CALIBRATIONS) and list(t.columns) == [*SIM_TASKS, "Mean", "Paper"]
    want = src["eta2"].pivot(index="calibration", columns="task", values="eta2").loc[list(CALIBRATIONS), list(SIM_TASKS)]
    assert np.allclose(t[list(SIM_TASKS)].to_numpy(), want.to_numpy()) and np.allclose(t.Mean, want.mean(axis=1))
    assert t.Paper.tolist() == pub.loc[list(CALIBRATIONS), "Mean"].tolist()
    tex = (d / "sim_table2_eta2.tex").read_text()
    assert r"\label{tab:sim_table2_eta2}" in tex and r"\textbf{Value} & \textbf{0.025} & \textbf{0.035} & \textbf{0.030} & \textbf{0.026} \\" in tex
    assert (d / "table2_eta2.csv").exists() and not (d / "table2_eta2_pipeline.csv").exists()

def test_sim_table3_progress_from_trials(sim):
    d, src = sim
    t = pd.read_csv(d / "sim_table3_policy.csv", index_col="Condition")
    pub = pd.read_csv(paper_root() / "table3_policy.csv").set_index(["metric", "condition"])
    assert list(t.index) == list(CONDITIONS)                            # the main four only, no ablation condition
    tr = src["trials"].assign(progress=lambda x: x.completed / x.n_subtasks)
    m = tr.groupby(["condition", "task"])[["progress", "success"]].mean()
    for c in CONDITIONS:
        for metric, g in (("progress", "Task progress"), ("success", "Task success")):
            for task in SIM_TASKS:
                assert t.loc[c, f"{g}/{task}"] == pytest.approx(m.loc[(c, task), metric], abs=1e-12)
                assert t.loc[c, f"{g}/{task}/low"] - 1e-12 <= t.loc[c, f"{g}/{task}"] <= t.loc[c, f"{g}/{task}/high"] + 1e-12
            assert t.loc[c, f"{g}/Mean"] == pytest.approx(m.loc[c, metric].mean(), abs=1e-12)
            assert np.isfinite(t.loc[c, f"{g}/Mean/low"]) and t.loc[c, f"{g}/Paper"] == pub.loc[(metric, c), "Mean"]
            assert np.isnan(t.loc[c, f"{g}/Paper/low"])
        k = int(tr[(tr.condition == c) & (tr.task == "transfer")].success.sum())
        assert (t.loc[c, "Task success/transfer/low"], t.loc[c, "Task success/transfer/high"]) == pytest.approx(wilson(k, 6))
    tex = (d / "sim_table3_policy.tex").read_text()
    assert r"\label{tab:sim_table3_policy}" in tex and r"\multicolumn{4}{c}{Task progress}" in tex and "6 trials per condition and task" in tex
    assert not (d / "table3_policy.csv").exists()

def test_sim_ablation(sim):
    d, src = sim
    check_figure(d, "ablation")
    a = pd.read_csv(d / "ablation.csv")
    assert list(a.task.unique()) == [*SIM_TASKS, "Mean"] and all(a[a.task == t].condition.tolist() == list(ABLATIONS) for t in (*SIM_TASKS, "Mean"))
    tr = src["trials"].assign(progress=lambda x: x.completed / x.n_subtasks)
    m = tr.groupby(["task", "condition"])[["progress", "success"]].mean()
    got = a[a.task != "Mean"].set_index(["task", "condition"])
    assert np.allclose(got[["progress", "success"]].to_numpy(), m.loc[got.index].to_numpy()) and (got.n == 6).all()
    assert ((a.progress_low <= a.progress + 1e-12) & (a.progress <= a.progress_high + 1e-12) & (a.success_low <= a.success + 1e-12)).all()
    diag = src["ablation"].set_index(["task", "condition"])
    assert np.allclose(got[["R_int", "R_prog", "eta2"]].to_numpy(), diag.loc[got.index, ["R_int", "R_prog", "eta2"]].to_numpy())
    mean = a[a.task == "Mean"].set_index("condition")
    assert np.allclose(mean.loc[list(ABLATIONS), "R_prog"], diag.R_prog.groupby("condition").mean().loc[list(ABLATIONS)])
    assert mean.kind.tolist() == ["construction"] * 3 + ["reference"] + ["calibration"] * 2
    tex = (d / "ablation.tex").read_text()
    assert r"\label{fig:ablation}" in tex and r"$\eta^2$" in tex and "axis below" in tex and "higher is better" in tex

def test_sim_controls(sim):
    d, src = sim
    check_figure(d, "sim_controls")
    got = pd.read_csv(d / "sim_controls.csv")
    want = src["contrasts"][src["contrasts"].seed.astype(str) == "pooled"].reset_index(drop=True)
    pd.testing.assert_frame_equal(got[["task", "a", "b", "metric", "diff", "low", "high"]], want[["task", "a", "b", "metric", "diff", "low", "high"]])
    tex = (d / "sim_controls.tex").read_text()
    assert r"\label{fig:sim_controls}" in tex and "2 pipeline seeds" in tex and "seed level is coarse" in tex and "Reported, not judged" in tex

def test_controls_without_the_study(tmp_path):
    out = execute("controls", tmp_path, contrasts_csv=str(tmp_path / "none" / "contrasts.csv"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["_runs"]     # nothing written
    assert "sim_controls not rendered: missing" in out.read_text()

def test_ablation_without_the_study(tmp_path):
    out = execute("ablation", tmp_path, trials_csv=str(tmp_path / "none" / "trials.csv"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["_runs"]     # nothing written
    assert "fig:ablation not rendered: missing" in out.read_text()

def test_runner_plans_the_sim_renderings(tmp_path):
    fake_sim(tmp_path)
    def run(*a): return subprocess.run([sys.executable, ".ci/figures.py", "--dry-run", "--sim-dir", str(tmp_path), *a],
                                       cwd=ROOT, capture_output=True, text=True, check=True)
    out = run("-p", "n_boot", "500").stdout.splitlines()
    assert len(out) == len(NOTEBOOKS) + 5 and all("'n_boot': 500" in l for l in out)
    sim = {l.split()[0]: l for l in out if "_runs/sim_" in l}
    assert sorted(sim) == sorted(f"nbs/figures/{n}.ipynb" for n in ("rq1_diagnostics", "table2_eta2", "table3_policy", "ablation", "controls"))
    assert f"'contrasts_csv': '{tmp_path / 'contrasts.csv'}'" in sim["nbs/figures/controls.ipynb"]
    rq1 = sim["nbs/figures/rq1_diagnostics.ipynb"]
    assert f"'results_csv': '{tmp_path / 'rq1.csv'}'" in rq1 and "'name': 'sim_rq1_diagnostics'" in rq1
    assert "'pipeline_name': 'sim_table2_eta2'" in sim["nbs/figures/table2_eta2.ipynb"]
    assert "'name': 'sim_table3_policy'" in sim["nbs/figures/table3_policy.ipynb"]
    (tmp_path / "eta2.csv").unlink()
    r = run("--only", "table2_eta2", "table3_policy")
    assert len(r.stdout.splitlines()) == 3 and "skipped, no" in r.stderr and "eta2.csv" in r.stderr
    assert len(run("--no-sim").stdout.splitlines()) == len(NOTEBOOKS)
    only = run("--sim-only").stdout.splitlines()                                       # make study's last step
    assert len(only) == 4 and all("_runs/sim_" in l for l in only)                    # eta2.csv is gone: no sim table II
    assert len(run("-p", "seed", "0", "1", "--only", "table3_policy").stdout.splitlines()) == 2   # a sweep: no sim renderings

def test_runner_plans_a_sweep():
    cmd = [sys.executable, ".ci/figures.py", "--dry-run", "--only", "rq1_diagnostics", "-p", "n_boot", "2000", "-p", "seed", "0", "1", "2"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True).stdout.splitlines()
    assert len(out) == 3 and all("'n_boot': 2000" in l for l in out)
    assert [l.split("'seed': ")[1][0] for l in out] == ["0", "1", "2"]
    assert len({l.split(" -> ")[1] for l in out}) == 3 and all("figures/_runs/rq1_diagnostics/seed-" in l for l in out)

def test_runner_fails_loudly(tmp_path):
    r = subprocess.run([sys.executable, ".ci/figures.py", "--only", "table2_eta2", "-p", "eta2_csv", str(tmp_path / "missing.csv"),
                        "-p", "out_dir", str(tmp_path), "--runs-dir", str(tmp_path / "_runs")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 1 and "FAILED: nbs/figures/table2_eta2.ipynb" in r.stderr and "FileNotFoundError" in r.stderr
    assert "without encryption" not in r.stdout + r.stderr              # the kernel runs on IPC sockets, not plain TCP
    assert (tmp_path / "_runs" / "table2_eta2.ipynb").exists()          # the executed copy, with the traceback
    r = subprocess.run([sys.executable, ".ci/figures.py", "--only", "nope"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 1 and "no notebook 'nope'" in r.stderr

def test_runs_started_together_get_kernels_of_their_own(tmp_path):
    "Two papermill runs started at once (two study seeds side by side) get sockets of their own, outside the repo."
    a, b = (Path(runner.kernel_config().KernelManager.ip) for _ in range(2))
    assert a.parent != b.parent and a.parent.is_dir() and ROOT not in a.parents
    import nbformat
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("k = 0", metadata={"tags": ["parameters"]}),
                                         nbformat.v4.new_code_cell("import os\nprint('ran', k, os.getpid())")])
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, tmp_path / "tiny.ipynb")
    before = set(ROOT.glob("kernel-ipc-*"))
    code = ("import importlib.util, sys; s = importlib.util.spec_from_file_location('r', sys.argv[1]); "
            "r = importlib.util.module_from_spec(s); s.loader.exec_module(r); from pathlib import Path; "
            "r.execute_notebook(Path(sys.argv[2]), {'k': int(sys.argv[3])}, Path(sys.argv[4]))")
    env = {**os.environ, "PATH": str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")}
    argv = [sys.executable, "-c", code, str(ROOT / ".ci" / "figures.py"), str(tmp_path / "tiny.ipynb")]
    runs = [subprocess.Popen([*argv, str(k), str(tmp_path / f"out-{k}.ipynb")], cwd=ROOT, env=env, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT) for k in (1, 2)]
    logs = [r.communicate(timeout=300)[0] for r in runs]
    assert [r.returncode for r in runs] == [0, 0], logs
    assert not any("Invalid Signature" in l for l in logs), logs
    for k in (1, 2):
        out = nbformat.read(tmp_path / f"out-{k}.ipynb", as_version=4)
        assert out.cells[-1].outputs[0]["text"].startswith(f"ran {k} ")
    assert set(ROOT.glob("kernel-ipc-*")) == before                     # no sockets left in the checkout

def test_figures_module_imports_without_torch():
    out = subprocess.run([sys.executable, "-c", "import sys, advguide.figures; print('torch' in sys.modules)"],
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"

def test_ablation_eta2_has_its_own_axis():
    import matplotlib
    matplotlib.use("Agg")
    from advguide.figures import plot_ablation
    kind = dict(zip(ABLATIONS, ["construction"] * 3 + ["reference"] + ["calibration"] * 2))
    diag = pd.DataFrame([dict(task="A", condition=c, kind=kind[c], R_int=0.7, R_prog=0.8, eta2=0.01 + 0.005 * i) for i, c in enumerate(ABLATIONS)])
    cells = pd.DataFrame([dict(condition=c, metric=m, task="A", mean=0.5, low=0.4, high=0.6) for c in ABLATIONS for m in ("progress", "success")])
    fig = plot_ablation(cells, diag)
    rates, eta = fig.axes
    assert rates.get_ylim()[1] > 1 and eta.get_ylim()[1] < 0.05     # η² (0.01-0.035) zoomed on its own axis, not on the 0-1 rates
    x = eta.collections[0].get_offsets()[:, 0]
    assert list(x) == [3, 4, 5]                                       # reference and calibrations, centred on their bar pairs
    assert "IQL n-step TD, Value" in [t.get_text() for t in eta.get_xticklabels()][3]


def test_sim_renderings_of_pooled_seeds(tmp_path):
    """`make study` pools its pipeline seeds into data/sim (a `seed` column): Table III draws seed-level intervals (seeds
    resampled, then trials within each: wider than one seed's when the seeds disagree) and says so; the Stage I figure
    and Table II give each seed its own column (issue 18)."""
    src = fake_sim(tmp_path / "one")
    two = {}
    for n, f in src.items():
        df = pd.read_csv(f)
        other = df.assign(seed=1)
        if n == "trials": other = other.assign(trial=other.trial + 1000, completed=(other.completed + 2).clip(upper=4))
        if n == "trials":
            ok = other.completed == 4
            other = other.assign(success=ok, termination=np.where(ok, "success", "timeout"), failure=np.where(ok, "", "drop"))
        two[n] = tmp_path / f"{n}.csv"
        pd.concat([df.assign(seed=0), other], ignore_index=True).to_csv(two[n], index=False)
    execute("table3_policy", tmp_path, trials_csv=str(two["trials"]), name="sim_table3_policy", n_boot=200)
    execute("rq1_diagnostics", tmp_path, results_csv=str(two["rq1"]), name="sim_rq1_diagnostics")
    execute("table2_eta2", tmp_path, pipeline_eta2=str(two["eta2"]), pipeline_name="sim_table2_eta2")
    t = pd.read_csv(tmp_path / "sim_table3_policy.csv", index_col="Condition")
    width = t["Task progress/transfer/high"] - t["Task progress/transfer/low"]
    one = pd.read_csv(src["trials"]).assign(progress=lambda x: x.completed / x.n_subtasks)
    assert (width > 0).all() and "two-level bootstrap intervals over the 2 pipeline seeds" in (tmp_path / "sim_table3_policy.tex").read_text()
    m = pd.concat([one, one.assign(progress=(one.completed + 2).clip(upper=4) / 4)]).groupby(["condition", "task"]).progress.mean()
    assert t.loc["Weight", "Task progress/transfer"] == pytest.approx(m.loc[("Weight", "transfer")], abs=1e-12)
    cols = pd.read_csv(tmp_path / "sim_table2_eta2.csv", index_col="Calibration").columns.tolist()
    assert cols == [f"{t} · seed {k}" for t in SIM_TASKS for k in (0, 1)] + ["Mean", "Paper"]
    assert "2 pipeline seeds in its own column" in (tmp_path / "sim_rq1_diagnostics.tex").read_text()

def test_runner_refuses_a_kernel_that_runs_another_venvs_python(tmp_path, monkeypatch):
    "A kernelspec left by a venv copied from elsewhere would run that venv's interpreter: the runners refuse it."
    import json
    spec = tmp_path / "kernels" / "advguide-stale"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({"argv": ["/elsewhere/.venv/bin/python", "-m", "ipykernel_launcher", "-f",
                                                           "{connection_file}"], "display_name": "stale", "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    with pytest.raises(SystemExit, match="runs /elsewhere/.venv/bin/python, not this venv's"):
        runner.check_kernel("advguide-stale")
    with pytest.raises(SystemExit, match="no Jupyter kernel 'advguide-none'"):
        runner.check_kernel("advguide-none")
    assert runner.check_kernel("python3").parent == Path(sys.executable).parent             # the venv's own (.ci/venv.sh)
