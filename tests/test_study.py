"""The simulated study end to end at CI size: every output well-formed, stages resumable, findings computed from the numbers."""
import json, os, shutil, signal, subprocess, sys, time
from dataclasses import replace
import numpy as np
import pandas as pd
import pytest
from pathlib import Path
pytest.importorskip("gym_aloha")
from advguide.study import (run_study, run_seed, pool_seeds, tiny_study, stage_path, findings, trial_findings, regime_check,
                            screened_twin, SEED_FILES, STUDY_CONDITIONS, ABLATIONS, MAIN, SCREENED, REFERENCE, TRIAL_FINDINGS)
from advguide.advantage import CONFIGS
from advguide.calibrate import RULES
from advguide.segment import VLM_COLUMNS
from advguide.trials import load_trials
from conftest import ChatEndpoint

@pytest.fixture(scope="module")
def study(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    logs = []
    res = run_study(tiny_study(), d / "out", d / "work", log=logs.append)
    return d, res, logs

def roots_of(w, cfg) -> list:
    "The cached demo, rollout and takeover datasets of a task's work folder."
    demo = stage_path(w, cfg, "demo")
    return [demo] + [stage_path(w, cfg, k, "", [demo]) for k in ("rollout", "takeover")]

def test_outputs_are_well_formed(study):
    d, res, _ = study
    rq1 = pd.read_csv(d / "out" / "rq1.csv")
    assert set(map(tuple, rq1[["critic", "advantage"]].drop_duplicates().to_numpy())) == set(CONFIGS)
    assert set(rq1.diagnostic) == {"R_int", "R_int (label)", "R_prog", "GT"} and rq1.value.between(0, 1).all()   # both R_int rules
    assert pd.read_csv(d / "out" / "vlm.csv").columns.tolist() == VLM_COLUMNS and pd.read_csv(d / "out" / "vlm.csv").empty  # VLM off
    tm = pd.read_csv(d / "out" / "timings.csv")
    assert set(tm.stage) == {"data", "critics", "diagnostics", "actors", "trials", "wall"} and (tm.run_s > 0).all()
    assert (tm.made_s[tm.stage != "wall"] > 0).all()
    ok = rq1.low.notna()
    assert (rq1.low[ok] <= rq1.value[ok] + 1e-12).all() and (rq1.value[ok] <= rq1.high[ok] + 1e-12).all()
    eta = pd.read_csv(d / "out" / "eta2.csv")
    assert sorted(eta.calibration) == ["Global", "Raw", "Temporal", "Value"] and eta.eta2.between(0, 1).all()
    assert ((eta.low <= eta.eta2 + 1e-12) & (eta.eta2 <= eta.high + 1e-12)).all() and eta.null95.between(0, 1).all()
    adv = pd.read_parquet(d / "out" / "advantages.parquet")
    assert {f"{c}.{k}" for c in ("IQL", "SARSA", "ALOE", "MC") for k in ("v", "v_target")} <= set(adv.columns)   # V and V⁻
    trials = load_trials(d / "out" / "trials.csv", conditions=STUDY_CONDITIONS)
    assert set(trials.condition) == set(STUDY_CONDITIONS) and (trials.n_subtasks == 4).all()   # controls and screened included
    assert trials.groupby("condition").init_id.apply(tuple).nunique() == 1             # paired trials
    ab = pd.read_csv(d / "out" / "ablation.csv")
    assert set(ab.condition) == {"Weight", *ABLATIONS} and set(ab.kind) == {"reference", "construction", "calibration"}
    adv = pd.read_parquet(d / "out" / "advantages.parquet")
    assert {f"{c}/{a}" for c, a in CONFIGS} <= set(adv.columns) and set(adv.gt_label.unique()) <= {-1, 0, 1}
    assert np.isfinite(adv[[f"{c}/{a}" for c, a in CONFIGS]].to_numpy()).all()
    assert json.loads((d / "out" / "config.json").read_text())["n_trials"] == 2
    assert sorted(p.name for p in (d / "out").iterdir()) == ["ablation.csv", "advantages.parquet", "config.json", "eta2.csv", "horizon.csv",
                                                             "regime.csv", "rq1.csv", "screening.csv", "timings.csv", "trials.csv", "vlm.csv"]
    hz = pd.read_csv(d / "out" / "horizon.csv")
    assert sorted(hz.n.unique()) == [1, 3] and set(hz.advantage) == {"n-step TD"}                    # tiny_study's horizons
    sc = pd.read_csv(d / "out" / "screening.csv")
    assert sc.groupby("step").selected.sum().to_dict() == {"calibration": 1, "construction": 1} and sc.differs.nunique() == 1
    rg = pd.read_csv(d / "out" / "regime.csv")
    assert rg.criterion.str.startswith("SFT Init success (SFT Init trials)").sum() == 1 and rg.ok.dtype == bool
    assert len(res["rq1"]) == len(CONFIGS) * 4                                         # R_int, R_int (label), R_prog, GT
    assert sorted(res["eta2"].calibration) == sorted(r.capitalize() for r in RULES)
    assert res["trials"].groupby("condition").size().to_dict() == {c: 2 for c in STUDY_CONDITIONS}

def test_a_rerun_caches_every_stage_and_reports_the_made_times(study):
    d, res, _ = study
    msgs = []
    again = run_study(tiny_study(), d / "out", d / "work", log=msgs.append)     # every stage cached
    assert [m for m in msgs if m.strip().startswith("made")] == []
    pd.testing.assert_frame_equal(again["trials"], res["trials"])
    pd.testing.assert_frame_equal(again["rq1"], res["rq1"])
    made = lambda r: r["timings"].set_index("stage").loc[["data", "critics", "actors", "trials"]]
    np.testing.assert_allclose(made(again).made_s.to_numpy(), made(res).made_s.to_numpy())    # as made, not as cached
    assert (made(again).run_s < made(res).made_s).all()
    assert len(findings(again, n_boot=200, tasks=["transfer"])) == 4 + 2 * len(TRIAL_FINDINGS) + 3

def test_resume_after_a_crash_in_stage_three(study):
    d, res, _ = study
    w = d / "work" / "transfer"
    (stage_path(w, tiny_study(), "trials", "", roots_of(w, tiny_study())) / "filter.csv").unlink()   # as if Stage III had crashed
    logs = []
    again = run_study(tiny_study(), d / "out", d / "work", log=logs.append)
    made = [m for m in logs if m.strip().startswith("made")]
    assert len(made) == 1 and "filter.csv" in made[0], made                           # Stage I and the rest: cached
    pd.testing.assert_frame_equal(again["trials"], res["trials"])

def test_findings_follow_the_numbers(study):
    _, res, _ = study
    f = findings(res, n_boot=200, tasks=["transfer"]).set_index("finding")
    assert len(f) == 4 + 2 * len(TRIAL_FINDINGS) + 3 and f.holds.dtype == bool and f.ordering.dtype == bool
    e = res["eta2"].groupby("calibration").eta2.mean()
    assert f.ordering["Value calibration has the lowest η²"] == (e.idxmin() == "Value")
    tr = load_trials(res["trials"], conditions=STUDY_CONDITIONS)
    m = tr.groupby(["task", "condition"]).progress.mean().unstack()
    assert f.ordering["Weight > Filter in progress"] == bool((m.Weight > m.Filter).all())
    assert not f.holds[f.kind == "paired trials"].any()                               # 2 pairs per condition cannot pass the rule


def test_findings_are_judged_only_on_tasks_in_the_regime(study):
    """A task whose data missed the regime before Stage III cannot test the claims: `findings` leaves it out and says
    which tasks it judged; with none left it refuses instead of judging the floor (issue 18)."""
    _, res, _ = study
    with pytest.raises(ValueError, match="no task met the regime"):
        findings(res, n_boot=200)
    pre = ~res["regime"].criterion.str.contains("(SFT Init trials)", regex=False)
    met = {**res, "regime": res["regime"].assign(ok=res["regime"].ok | pre)}          # as if transfer had met it
    f = findings(met, n_boot=200)
    assert (f.tasks == "transfer").all() and len(f) == 4 + 2 * len(TRIAL_FINDINGS) + 3
    post = {**res, "regime": res["regime"].assign(ok=pre)}                               # only SFT Init's own trials miss
    assert (findings(post, n_boot=200).tasks == "transfer").all()                      # no Stage III outcome gates a task

def synthetic(effects: dict, n: int = 80, seeds=(0, 1, 2), rs: int = 0) -> pd.DataFrame:
    "Paired records on two tasks and several seeds: success probability per condition (or per task), a shared difficulty."
    rng, rows = np.random.default_rng(rs), []
    for sd in seeds:
        for task in ("transfer", "insertion"):
            for i in range(n):
                u = rng.random()
                for cond, p in effects.items():
                    ok = bool(u < (p[task] if isinstance(p, dict) else p))
                    rows.append(dict(task=task, condition=cond, trial=sd * 1000 + i, init_id=sd * 1000 + i, seed=sd, completed=4 * ok,
                                     n_subtasks=4, success=ok, termination="success" if ok else "timeout"))
    return load_trials(pd.DataFrame(rows), conditions=STUDY_CONDITIONS)

def test_a_finding_holds_only_on_every_task_with_holm():
    truth = {"Weight": 0.75, "Filter": 0.35, "DAgger": 0.35, "SFT Init": {"transfer": 0.05, "insertion": 0.35}, "SFT-continued": 0.35}
    f = trial_findings(synthetic(truth), n_boot=500, seed=1).set_index("finding")
    assert f.holds["Weight > Filter in success"] and f.holds["Weight > SFT-continued in progress"]       # real on both tasks
    assert not f.holds["Filter > DAgger in success"] and not f.holds["Filter > DAgger in progress"]      # a null
    one = f.loc["DAgger > SFT Init in success"]
    assert not one.holds and one.p == 1.0                                   # a difference on one task only: the other task's p
    assert (f.p_holm >= f.p - 1e-15).all()
    small = trial_findings(synthetic({**truth, "Weight": 0.45}, n=30, seeds=(0,)), n_boot=500).set_index("finding")
    assert not small.holds["Weight > Filter in success"]                   # a small real difference on few pairs: not enough
    assert small.ordering["Weight > Filter in success"]                    # though the point estimates order it

def test_seeds_are_pooled_with_a_seed_level_ci(study, tmp_path):
    d, res, _ = study
    out = tmp_path / "out"
    r0 = run_seed(tiny_study(), 0, out, d / "work", log=lambda m: None)            # seed 0: every stage cached
    pd.testing.assert_frame_equal(r0["trials"], res["trials"])
    shutil.copytree(out / "seed-0", out / "seed-1")
    tr = pd.read_csv(out / "seed-1" / "trials.csv")
    tr = tr.assign(init_id=tr.init_id + 1000, completed=np.where(tr.condition == "Weight", tr.n_subtasks, 0))   # seed 1: Weight always done
    tr.assign(success=tr.completed == tr.n_subtasks, progress=tr.completed / tr.n_subtasks,
              termination=np.where(tr.completed == tr.n_subtasks, "success", "timeout")).to_csv(out / "seed-1" / "trials.csv", index=False)
    p = pool_seeds(out, n_boot=200)
    assert sorted(p["trials"].seed.unique()) == [0, 1] and not p["trials"].duplicated(["task", "condition", "trial"]).any()
    st = pd.read_csv(out / "seeds.csv")
    w = st[(st.condition == "Weight") & (st.metric == "progress") & (st.task == "transfer")].set_index("seed")
    assert list(w.index) == ["0", "1", "pooled"] and w.loc["1", "mean"] == 1.0
    assert np.isclose(w.loc["pooled", "mean"], (w.loc["0", "mean"] + 1.0) / 2) and w.loc["pooled"].seed_level.startswith("coarse: 2 seeds")
    assert w.loc["pooled", "low"] <= w.loc["0", "mean"] + 1e-9                     # the CI spans the seeds
    for f in ("rq1", "eta2", "screening", "horizon", "regime"): assert set(pd.read_csv(out / f"{f}.csv").seed) == {0, 1}
    ct = pd.read_csv(out / "contrasts.csv", dtype={"seed": str})                      # paired differences, each seed and pooled
    wf = ct[(ct.a == "Weight") & (ct.b == "Filter") & (ct.metric == "progress") & (ct.task == "transfer")].set_index("seed")
    assert list(wf.index) == ["0", "1", "pooled"] and wf.loc["1", "diff"] == 1.0 and wf.loc["pooled", "n_pairs"] == 4
    assert np.isclose(wf.loc["pooled", "diff"], wf.loc[["0", "1"], "diff"].mean()) and {("Weight · Oracle", "SFT-continued")} <= set(zip(ct.a, ct.b))
    with pytest.raises(ValueError, match="make study SEED=k"): pool_seeds(out, seeds=[0, 2])

def test_regime_check_stops_before_stage_three(study):
    d, res, _ = study
    rc = regime_check(res)
    assert set(rc.criterion.str.split(" ").str[0]) == {"SFT", "autonomous", "sub-tasks"} and len(rc) == 3
    logs = []
    with pytest.raises(ValueError, match="regime: missed"):
        run_study(tiny_study(regime="check"), d / "outr", d / "work", log=logs.append)  # tiny data: far from the regime
    assert not [m for m in logs if "/actors-" in m or "/trials-" in m]                       # nothing of Stage III was made

def test_controls_and_the_screened_condition(study):
    _, res, _ = study
    tr = res["trials"]
    assert {"Weight · Oracle", "SFT-continued", SCREENED} <= set(tr.condition)
    sc = res["screening"]
    sel = sc[sc.selected]
    pick = (sel.critic.iloc[0], sel.advantage.iloc[0], sel.calibration.iloc[-1].lower())
    assert sc.differs.iloc[0] == (pick != REFERENCE)
    twin = screened_twin(pick)
    if twin is not None:                                                  # the same actor: its trials are its twin's
        a, b = (tr[tr.condition == c].set_index("init_id").sort_index() for c in (twin, SCREENED))
        pd.testing.assert_series_equal(a.progress.loc[b.index], b.progress)

def test_a_screened_selection_equal_to_an_ablation_shares_its_actor_and_trials(study, monkeypatch):
    d, _, _ = study
    import advguide.study as st
    real = st.select_construction
    monkeypatch.setattr(st, "select_construction", lambda rq1, eta_of: (("SARSA", "Q-V", "value"), real(rq1, eta_of)[1]))
    logs = []
    tr = run_study(tiny_study(), d / "outsc", d / "work", log=logs.append)["trials"]
    a, b = (tr[tr.condition == c].set_index("init_id").sort_index() for c in ("Weight · SARSA Q-V", SCREENED))
    assert len(b) == tiny_study().n_trials_other
    pd.testing.assert_frame_equal(a[["progress", "success", "completed"]], b[["progress", "success", "completed"]])
    assert not [m for m in logs if "weight_screened" in m and ".pt" in m]       # no actor of its own: not made, not cached
    for f in (d / "work" / "transfer").glob("trials-*/weight_screened-sarsa*.csv*"): f.unlink()  # resumed: the twin's cached
    def no_rollout(*a): raise AssertionError("a trial ran: the screened condition's twin was cached")
    monkeypatch.setattr(st, "trial_block", no_rollout)
    again = run_study(tiny_study(), d / "outsc2", d / "work", log=logs.append)["trials"]
    c = again[again.condition == SCREENED].set_index("init_id").sort_index()
    pd.testing.assert_frame_equal(c[["progress", "success", "completed"]], b[["progress", "success", "completed"]])


def test_changed_setting_redoes_only_downstream_stages(study):
    d, res, _ = study
    logs = []
    again = run_study(tiny_study(n_trials=3), d / "out3", d / "work", log=logs.append)
    made = [m for m in logs if m.strip().startswith("made")]
    assert len(made) == len(STUDY_CONDITIONS) and all("/trials-" in m for m in made), made   # data, critics, actors reused
    n = again["trials"].groupby("condition").size()
    assert n[list(MAIN)].eq(3).all() and n.drop(list(MAIN)).eq(2).all()                  # n_trials_other stays 2
    pd.testing.assert_frame_equal(again["rq1"], res["rq1"])

def test_tasks_run_in_parallel_processes(study):
    d, res, _ = study
    logs = []
    both = run_study(tiny_study(tasks=("transfer", "insertion"), workers=2), d / "out2", d / "work", log=logs.append)
    assert {"[transfer] stage 5/5: trials", "[insertion] stage 5/5: trials"} <= set(logs)   # log lines come back from the workers
    assert set(both["trials"].task) == {"transfer", "insertion"} and set(both["rq1"].task) == {"transfer", "insertion"}
    assert not [m for m in logs if m.strip().startswith("made") and "/transfer/" in m]  # the cached task is reused
    tm = both["timings"]
    assert set(tm.task) == {"transfer", "insertion", "all"}
    with pytest.raises(ValueError, match="unknown task"): run_study(tiny_study(tasks=("transfer", "folding"), workers=2), d / "x", d / "work")

def test_a_one_task_rerun_keeps_the_other_tasks_results(study):
    """After a setting of transfer's own changes, a transfer-only run into a seed folder of both tasks reruns transfer and
    keeps insertion's rows and settings (`make study SEED=k TASKS=transfer`); it refuses, before any stage, when a
    setting insertion depends on changed too."""
    d, _, _ = study
    both = tiny_study(tasks=("transfer", "insertion"), workers=2)
    if not (d / "out2" / "config.json").is_file(): run_study(both, d / "out2", d / "work", log=lambda m: None)
    seed = d / "keep"
    shutil.copytree(d / "out2", seed)
    rerun = replace(both, tasks=("transfer",), workers=1, task_settings=(("transfer", {"n_trials": 3}),))
    again = run_study(rerun, seed, d / "work", log=lambda m: None)
    conf = json.loads((seed / "config.json").read_text())
    assert conf["tasks"] == ["transfer", "insertion"] and conf["task_settings"] == [["transfer", {"n_trials": 3}]]
    tr = pd.read_csv(seed / "trials.csv")
    assert list(tr.task.unique()) == ["transfer", "insertion"] and len(again["trials"]) == len(tr)
    n = tr.groupby(["task", "condition"]).size()
    assert n["transfer"][list(MAIN)].eq(3).all() and n["insertion"][list(MAIN)].eq(2).all()
    for f in (f for f in SEED_FILES if f != "timings"):
        old, new = pd.read_csv(d / "out2" / f"{f}.csv"), pd.read_csv(seed / f"{f}.csv")
        pd.testing.assert_frame_equal(new[new.task == "insertion"].reset_index(drop=True),
                                      old[old.task == "insertion"].reset_index(drop=True), obj=f)   # insertion's rows kept as made
    adv = pd.read_parquet(seed / "advantages.parquet")
    assert list(adv.task.unique()) == ["transfer", "insertion"]
    tm = pd.read_csv(seed / "timings.csv")
    assert tm.task.tolist()[-1] == "all" and (tm.task == "insertion").sum() == 5
    logs = []
    with pytest.raises(ValueError, match="insertion's results there were made under other settings.*n_trials"):
        run_study(replace(rerun, n_trials=4), seed, d / "work", log=logs.append)
    assert not logs                                                                       # refused before any stage ran
    assert json.loads((seed / "config.json").read_text()) == conf                        # and wrote nothing

def even_segments(body) -> tuple:
    "A VLM's reply that splits the episode in the prompt evenly into the task's sub-tasks."
    import re
    text = body["messages"][0]["content"][0]["text"]
    n, k = int(re.search(r"lasts (\d+) seconds", text).group(1)), len(re.findall(r"^\d+: ", text, re.M))
    k = min(n, k)
    cuts = np.linspace(0, n, k + 1).round().astype(int)
    segs = [{"subtask": i, "start": int(cuts[i]), "end": int(cuts[i + 1] - 1), "completed": i < k - 1} for i in range(k)]
    return 200, json.dumps({"segments": segs})

def test_vlm_segments_give_a_second_r_prog_where_an_endpoint_is_configured(study, monkeypatch):
    pytest.importorskip("openai")
    d, res, _ = study
    key, vlm = "sk-study-SECRET-0987654321", ChatEndpoint(even_segments)
    try:
        monkeypatch.setenv("ADVGUIDE_VLM_MODEL", "fake-vlm")
        monkeypatch.setenv("ADVGUIDE_VLM_BASE_URL", vlm.url)
        monkeypatch.setenv("OPENAI_API_KEY", key)
        out = run_study(tiny_study(vlm="auto"), d / "outv", d / "work", log=lambda m: None)
        n_eps = res["advantages"].episode.nunique()
        assert len(vlm.requests) == n_eps and vlm.requests[0]["auth"] == f"Bearer {key}"
        rows = out["rq1"][out["rq1"].diagnostic == "R_prog (VLM)"]
        assert len(rows) == len(CONFIGS)
        assert (rows.value.between(0, 1) | (rows.value.isna() & rows.ci.str.startswith("undefined"))).all()
        s = pd.read_csv(d / "outv" / "vlm.csv")
        assert s.columns.tolist() == VLM_COLUMNS and s.segmented.item() == n_eps and s.failures.item() == 0
        assert 0 <= s.chunk_accuracy.item() <= 1 and s.model.item() == "fake-vlm"
        texts = [p.read_text() for p in (d / "work" / "transfer" / "vlm").glob("*.json")]
        texts += [p.read_text(errors="ignore") for p in (d / "outv").iterdir()]
        assert len(texts) > n_eps and not any(key in t for t in texts)                 # the key is in no cache or output
        again = run_study(tiny_study(vlm="on"), d / "outv", d / "work", log=lambda m: None)
        assert len(vlm.requests) == n_eps                                                # replies cached: no new call
        pd.testing.assert_frame_equal(again["rq1"], out["rq1"])
        monkeypatch.delenv("ADVGUIDE_VLM_MODEL")
        with pytest.raises(ValueError, match="ADVGUIDE_VLM_MODEL"): run_study(tiny_study(vlm="on"), d / "outx", d / "work", log=lambda m: None)
        with pytest.raises(ValueError, match="vlm: expected"): run_study(tiny_study(vlm="yes"), d / "outx", d / "work", log=lambda m: None)
    finally: vlm.close()

def test_an_edited_dataset_gets_new_critic_actor_and_trial_entries(study, tmp_path):
    d, _, _ = study
    cfg, w = tiny_study(), d / "work" / "transfer"
    roots = roots_of(w, cfg)
    keys = lambda rs: {s: stage_path(w, cfg, s, "", rs).name for s in ("critics", "actors", "trials")}
    old = keys(roots)
    assert all((w / n).is_dir() for n in old.values())                              # the entries the study made
    copies = [shutil.copytree(r, tmp_path / r.name) for r in roots]
    assert keys(copies) == old                                                        # a copy is the same data
    f = next((copies[2] / "data").rglob("*.parquet"))
    df = pd.read_parquet(f)
    pd.DataFrame(df.assign(success=~df.success)).to_parquet(f)                       # takeover success labels flipped
    new = keys(copies)
    assert all(new[s] != old[s] and not (w / new[s]).exists() for s in new)         # new entries: nothing reused
    assert stage_path(w, cfg, "sft", ".pt", copies) == stage_path(w, cfg, "sft", ".pt", roots)   # the SFT actor reads demos only

def test_study_killed_during_a_stage_resumes_with_the_same_outputs(study):
    d, res, _ = study
    cfg, w = tiny_study(), d / "work" / "transfer"
    crit = stage_path(w, cfg, "critics", "", roots_of(w, cfg))
    for m in ("aloe", "mc"):
        for f in crit.glob(f"{m}.parquet*"): f.unlink()                              # these two critics are to be made again
    code = (f"from advguide.study import run_study, tiny_study; run_study(tiny_study(), {str(d / 'outk')!r}, {str(d / 'work')!r}, "
            "log=lambda m: print(m, flush=True))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    t0 = time.time()
    while not list(crit.glob(".aloe.parquet.*")) + list(crit.glob(".mc.parquet.*")) and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)                                                  # mid-stage: a critic half made
    proc.wait()
    assert proc.returncode == -signal.SIGKILL and not (crit / "mc.parquet").exists()
    logs = []
    again = run_study(cfg, d / "outk", d / "work", log=logs.append)
    made = [m for m in logs if m.strip().startswith("made")]
    assert made and all(str(crit) in m for m in made), made                          # only the killed stage's missing parts
    for k in ("rq1", "eta2", "trials", "ablation"): pd.testing.assert_frame_equal(again[k], res[k])
    pd.testing.assert_frame_equal(again["advantages"], res["advantages"])


def test_papermill_reads_every_parameter_of_the_study_notebook():
    """`make study SEED=k` passes `seed` by papermill, which warned 'Passed unknown parameter: seed' because it could not
    parse the parameter's comment (an '=' in it): every parameter must parse, or the study silently runs every seed."""
    import nbformat
    from papermill.translators import PythonTranslator
    nb = nbformat.read("nbs/study/sim_study.ipynb", as_version=4)
    cell = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
    lines = [ln for ln in cell.source.splitlines() if ln.strip() and not ln.startswith("#")]
    names = [p.name for p in PythonTranslator.inspect(cell)]
    assert len(names) == len(lines) and "seed" in names, (names, lines)

def test_task_settings_reach_the_data_the_policy_and_the_trials(tmp_path):
    from advguide.study import task_config, stage_data, stage_key
    from advguide.data import camera_features
    from advguide.embed import BlobEncoder
    from advguide.actor import ActorPolicy
    from advguide import rollout
    cams = ("top", "left_wrist")
    base = tiny_study(n_demo=2, n_rollout=1, n_takeover=1)
    own = (("transfer", {"cameras": cams, "image_size": (24, 32)}),)
    cfg = task_config(tiny_study(n_demo=2, n_rollout=1, n_takeover=1, task_settings=own), "transfer")
    assert task_config(cfg, "insertion").cameras == cams and task_config(base, "insertion").cameras == ("top",)
    assert stage_key(cfg, "demo") != stage_key(task_config(base, "transfer"), "demo")       # a camera set of its own
    roots, sft = stage_data("transfer", cfg, tmp_path / "transfer", log=lambda m: None)
    for r in roots:
        assert sorted(camera_features(r)) == sorted(f"observation.images.{c}" for c in cams), r
        info = json.loads((r / "meta" / "info.json").read_text())["features"]
        assert all(info[f"observation.images.{c}"]["shape"][:2] == [24, 32] for c in cams), r       # the task's image size
    enc = BlobEncoder(cfg.pixels)
    n_obs = sft.net.net[0].in_features - sft.chunk * sft.act_dim - sft.cfg.time_dim
    assert n_obs == 2 * enc.dim + 14 + 14                                                  # two embeddings, joints, ee poses
    tr = rollout.run_trials(ActorPolicy(sft, enc, camera=cfg.cameras), "transfer", [0], image_every=10, max_steps=30, batch=2,
                            image_size=cfg.image_size)
    assert len(tr) == 1 and tr.steps.iloc[0] == 30

def test_make_study_runner_passes_only_the_notebooks_parameters():
    """`make study SEED=k` runs .ci/study.py (papermill on an IPC kernel, the log streamed): every parameter it passes
    is one the study notebook declares, and seed k's executed copy is data/sim/sim_study-seed-k.ipynb."""
    import nbformat
    from papermill.translators import PythonTranslator
    cell = next(c for c in nbformat.read("nbs/study/sim_study.ipynb", as_version=4).cells if "parameters" in c.metadata.get("tags", []))
    declared = {p.name for p in PythonTranslator.inspect(cell)}
    run = lambda *a: subprocess.run([sys.executable, ".ci/study.py", "--dry-run", *a], capture_output=True, text=True)
    one = run("--seed", "1")
    assert one.returncode == 0, one.stderr
    params = eval(one.stdout.split(" ", 1)[1].rsplit(" -> ", 1)[0])
    assert set(params) <= declared and params["seed"] == 1 and params["work_dir"] == "data/sim/_work", params
    assert one.stdout.strip().endswith("data/sim/sim_study-seed-1.ipynb")
    assert "seed" not in eval(run().stdout.split(" ", 1)[1].rsplit(" -> ", 1)[0])            # every seed left
    assert run("--seed", "-1").returncode != 0
    one = run("--seed", "1", "--tasks", "transfer")                                        # make study SEED=1 TASKS=transfer
    params = eval(one.stdout.split(" ", 1)[1].rsplit(" -> ", 1)[0])
    assert set(params) <= declared and params["overrides"] == {"tasks": ["transfer"]} and params["seed"] == 1, params
    one = run("--seed", "1", "--tasks", "insertion", "--out-dir", "data/sim/_work/next-1", "--work-dir", "data/sim/_work")
    params = eval(one.stdout.split(" ", 1)[1].rsplit(" -> ", 1)[0])                       # a staged rerun, the study's cache
    assert (params["out_dir"], params["work_dir"]) == ("data/sim/_work/next-1", "data/sim/_work"), params
    assert one.stdout.strip().endswith("data/sim/_work/next-1/sim_study-seed-1.ipynb")

def test_make_study_makes_the_executed_copys_paths_relative(tmp_path):
    """The executed study notebook is committed: .ci/study.py removes the checkout's absolute path from what the run
    printed (a warning names its file) and from papermill's metadata, leaving the sources and other outputs as they were."""
    import importlib.util
    import nbformat
    spec = importlib.util.spec_from_file_location("study_runner", ".ci/study.py")
    runner = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(runner)
    root = tmp_path / "checkout"
    warn = nbformat.v4.new_output("stream", name="stderr", text=f"{root}/advguide/stats.py:12: UserWarning: few units\n")
    html = nbformat.v4.new_output("display_data", data={"text/plain": [f"see {root}/data/sim/x.csv"]})
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(f"# {root}/kept", outputs=[warn, html]),
                                         nbformat.v4.new_code_cell("1", outputs=[nbformat.v4.new_output("stream", text="1\n")])])
    nb.metadata["papermill"] = {"input_path": f"{root}/nbs/study/sim_study.ipynb", "output_path": f"{root}/data/sim/run.ipynb"}
    path = tmp_path / "run.ipynb"
    nbformat.write(nb, path)
    assert runner.relativise(path, root) == 2
    test_meta = nbformat.read(path, as_version=4).metadata.papermill
    assert (test_meta.input_path, test_meta.output_path) == ("nbs/study/sim_study.ipynb", "data/sim/run.ipynb")
    got = nbformat.read(path, as_version=4)
    assert got.cells[0].outputs[0].text == "advguide/stats.py:12: UserWarning: few units\n"
    assert got.cells[0].outputs[1].data["text/plain"] == "see data/sim/x.csv"
    assert got.cells[0].source == f"# {root}/kept" and got.cells[1].outputs[0].text == "1\n"
    assert runner.relativise(path, root) == 0                                              # nothing left to change

def test_committed_pooled_outputs_are_the_committed_seeds_pooled(tmp_path):
    """data/sim/*.csv (what `make figures` renders) are exactly `pool_seeds` of the committed data/sim/seed-k/ folders:
    no pooled file left from an older seed set or run."""
    src = Path("data/sim")
    seeds = sorted(src.glob("seed-*"))
    if not seeds: pytest.skip("no committed study seeds")
    for s in seeds: shutil.copytree(s, tmp_path / s.name)
    pool_seeds(tmp_path)
    for f in sorted(tmp_path.glob("*.csv")):
        pd.testing.assert_frame_equal(pd.read_csv(f), pd.read_csv(src / f.name), obj=f.name)
    assert {p.name for p in src.glob("sim_study-seed-*.ipynb")} == {f"sim_study-{s.name}.ipynb" for s in seeds}

def test_the_objects_setting_gives_every_actor_the_poses(tmp_path):
    "`objects=True` (pilot 9's upper bound): the datasets record the poses, every actor and ALOE's policy see them, trials run."
    from advguide.actor import load_actor
    from advguide.embed import BlobEncoder
    import pyarrow.parquet as pq
    cfg = tiny_study(objects=True, n_demo=2, n_rollout=1, n_takeover=1)
    res = run_study(cfg, tmp_path / "out", tmp_path / "work", log=lambda m: None)
    assert set(res["trials"].condition) == set(STUDY_CONDITIONS)
    w = tmp_path / "work" / "transfer"
    for r in roots_of(w, cfg):
        assert "observation.environment_state" in pq.read_schema(next(r.glob("data/**/*.parquet"))).names, r
    actors = sorted(w.glob("**/*.pt"))
    assert len(actors) > 5 and {load_actor(p).obs_mu.shape[0] for p in actors} == {BlobEncoder(cfg.pixels).dim + 35}
    aloe = next(w.glob("critics-*/aloe.parquet"))
    assert pd.read_parquet(aloe).attrs["sampler"] == "sft-actor:objects"                 # ALOE's policy saw the poses
    import torch
    from advguide.embed import chunk_obs
    from advguide.rollout import load_sim
    from advguide.study import actor_state, aloe_sampler
    roots = roots_of(w, cfg)
    table, sft = load_sim(roots), load_actor(stage_path(w, cfg, "sft", ".pt", roots[:1]))
    own = chunk_obs(roots, table, BlobEncoder(cfg.pixels), extra=actor_state(True)[0][1:])   # the actor's view, encoded anew
    obs = torch.cat([torch.as_tensor(own.images).flatten(1), torch.as_tensor(own.state)], 1)
    want = sft.sample(obs, 4, torch.Generator().manual_seed(cfg.seed))
    got = aloe_sampler(cfg, sft, roots, table, chunk_obs(roots, table, BlobEncoder(cfg.pixels)))   # from the critics' features
    torch.testing.assert_close(got.chunks, want, rtol=0, atol=0)
    plain = tiny_study(n_demo=2, n_rollout=1, n_takeover=1)
    assert json.loads((tmp_path / "out" / "config.json").read_text())["objects"] is True
    assert stage_path(w, cfg, "demo") != stage_path(w, plain, "demo")                  # never mixed with the plain stages

def test_a_dataset_made_again_from_its_seeds_keeps_its_key(tmp_path):
    "Demonstrations written twice from the same seeds get one fingerprint, so the stages made from them are found again."
    from advguide.core import data_fingerprint
    from advguide.study import collect_episodes, write_episodes
    cfg = tiny_study(n_demo=2)
    roots = [write_episodes(tmp_path / f"demo-{i}", cfg, collect_episodes("transfer", cfg, "demo", 2)) for i in range(2)]
    assert data_fingerprint(roots[0]) == data_fingerprint(roots[1])              # LeRobot's per-write id is not content
    assert stage_path(tmp_path, cfg, "sft", ".pt", roots[:1]) == stage_path(tmp_path, cfg, "sft", ".pt", roots[1:])

def test_a_seed_past_the_first_band_writes_episodes_from_initial_conditions_of_its_own(tmp_path):
    "Seed 10's demonstrations (refused before: they would have been seed 0's rollouts) start where no other seed does."
    from advguide.study import collect_episodes, seeds, write_episodes
    cfg = tiny_study(seed=10)
    root = write_episodes(tmp_path / "demo", cfg, collect_episodes("transfer", cfg, "demo", 2))
    meta = json.loads((root / "meta" / "advguide_sim.json").read_text())
    assert [e["seed"] for e in meta] == [10_010_000, 10_010_001]
    assert not set(seeds(tiny_study(seed=0), "rollout", 2)) & {e["seed"] for e in meta}
