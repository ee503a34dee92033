"""The simulated study end to end at CI size: every output well-formed, stages resumable, findings computed from the numbers."""
import json
import numpy as np
import pandas as pd
import pytest
pytest.importorskip("gym_aloha")
from advguide.study import run_study, tiny_study, study_key, findings, STUDY_CONDITIONS, MAIN, ABLATIONS
from advguide.figures import CONFIGS
from advguide.trials import load_trials

@pytest.fixture(scope="module")
def study(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    logs = []
    res = run_study(tiny_study(), d / "out", d / "work", log=logs.append)
    return d, res, logs

def test_outputs_are_well_formed(study):
    d, res, _ = study
    rq1 = pd.read_csv(d / "out" / "rq1.csv")
    assert set(map(tuple, rq1[["critic", "advantage"]].drop_duplicates().to_numpy())) == set(CONFIGS)
    assert set(rq1.diagnostic) == {"R_int", "R_prog", "GT"} and rq1.value.between(0, 1).all()
    ok = rq1.low.notna()
    assert (rq1.low[ok] <= rq1.value[ok] + 1e-12).all() and (rq1.value[ok] <= rq1.high[ok] + 1e-12).all()
    eta = pd.read_csv(d / "out" / "eta2.csv")
    assert sorted(eta.calibration) == ["Global", "Raw", "Temporal", "Value"] and eta.eta2.between(0, 1).all()
    trials = load_trials(d / "out" / "trials.csv", conditions=STUDY_CONDITIONS)
    assert set(trials.condition) == set(STUDY_CONDITIONS) and (trials.n_subtasks == 4).all()
    assert trials.groupby("condition").init_id.apply(tuple).nunique() == 1             # paired trials
    ab = pd.read_csv(d / "out" / "ablation.csv")
    assert set(ab.condition) == {"Weight", *ABLATIONS} and set(ab.kind) == {"reference", "construction", "calibration"}
    adv = pd.read_parquet(d / "out" / "advantages.parquet")
    assert {f"{c}/{a}" for c, a in CONFIGS} <= set(adv.columns) and set(adv.gt_label.unique()) <= {-1, 0, 1}
    assert np.isfinite(adv[[f"{c}/{a}" for c, a in CONFIGS]].to_numpy()).all()
    assert json.loads((d / "out" / "config.json").read_text())["n_trials"] == 2

def test_resume_after_a_crash_in_stage_three(study):
    d, res, _ = study
    work = d / "work" / study_key(tiny_study())
    (work / "transfer" / "trials" / "filter.csv").unlink()                            # as if Stage III had crashed
    logs = []
    again = run_study(tiny_study(), d / "out", d / "work", log=logs.append)
    made = [m for m in logs if m.strip().startswith("made")]
    assert len(made) == 1 and "filter.csv" in made[0], made                           # Stage I and the rest: cached
    pd.testing.assert_frame_equal(again["trials"], res["trials"])

def test_findings_follow_the_numbers(study):
    _, res, _ = study
    f = findings(res)
    assert len(f) == 9 and f.holds.dtype == bool
    e = res["eta2"].groupby("calibration").eta2.mean()
    assert f.holds[f.finding.str.startswith("Value calibration")].item() == (e.idxmin() == "Value")
    m = load_trials(res["trials"], conditions=STUDY_CONDITIONS).groupby("condition").progress.mean()
    order = m.reindex(["Weight", "Filter", "DAgger", "SFT Init"]).to_numpy()
    assert f.holds[f.finding.str.endswith("mean progress")].item() == bool((np.diff(order) < 0).all())
