"""advguide.trials: interval coverage and reference values, Table III reconstruction, validation errors, paired vs
unpaired contrasts, Holm, the logistic model, and a torch-free import."""
import subprocess, sys
import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.proportion import proportion_confint
from advguide.trials import (CONDITIONS, TASKS, load_trials, wilson, trial_table, contrast, holm, exact_tests,
                             success_glm, alignment, simulate_trials, reconstruct_table3, round_half_up, paper_root)

def success_records(x, task="PhoneE", condition="Weight"):
    "Success-only records of one cell."
    df = pd.DataFrame({"task": task, "condition": condition, "trial": np.arange(len(x)), "success": np.asarray(x, bool)})
    return load_trials(df, success_only=True)

def cell(table, task="PhoneE"):
    return table.set_index("task").loc[task]

# ---------- (1) intervals of a success rate ----------

def test_success_ci_coverage():
    # 200 replicates of n = 40 trials at p = 0.6, 2,000 resamples each (this seed gives percentile 0.96, BCa 0.97,
    # Wilson 0.97). Coverage of a binomial rate at n = 40 oscillates around the nominal 0.95, and with 200 replicates
    # the Monte Carlo SE of a coverage near 0.95 is 0.015, so the tolerance is [0.88, 0.99] for all three.
    rng, p, n, reps = np.random.default_rng(2024), 0.6, 40, 200
    hit = {"pct": 0, "bca": 0, "wilson": 0}
    for i in range(reps):
        r = cell(trial_table(success_records(rng.random(n) < p), n_boot=2000, seed=i))
        hit["pct"] += r.pct_low <= p <= r.pct_high
        hit["bca"] += r.bca_low <= p <= r.bca_high
        hit["wilson"] += r.wilson_low <= p <= r.wilson_high
    cover = {k: v / reps for k, v in hit.items()}
    assert all(0.88 <= c <= 0.99 for c in cover.values()), cover

def test_wilson_reference_values():
    # closed form of the Wilson score interval, and the interval statsmodels gives
    for k, n, ref in ((14, 20, (0.481027, 0.854523)), (0, 20, (0.0, 0.161125)), (20, 20, (0.838875, 1.0)), (7, 20, (0.181192, 0.567146))):
        lo, hi = wilson(k, n)
        assert lo == pytest.approx(ref[0], abs=1e-6) and hi == pytest.approx(ref[1], abs=1e-6)
        assert (lo, hi) == pytest.approx(proportion_confint(k, n, alpha=0.05, method="wilson"), abs=1e-12)
    assert wilson(14, 20, level=0.9)[1] < wilson(14, 20)[1]
    with pytest.raises(ValueError, match="k=-1, n=20"): wilson(-1, 20)

def test_bca_and_percentile_match_scipy():
    # a fixed sample of 40 trials; resampled success rates sit on a grid of 1/40, so the end points agree with
    # scipy's (another random stream, another quantile rule) to one grid step plus Monte Carlo error
    x = np.random.default_rng(7).random(40) < 0.65
    r = cell(trial_table(success_records(x), n_boot=20_000, seed=3))
    for meth, lo, hi in (("BCa", "bca_low", "bca_high"), ("percentile", "pct_low", "pct_high")):
        ref = stats.bootstrap((x.astype(float),), np.mean, n_resamples=20_000, method=meth, random_state=0).confidence_interval
        assert abs(r[lo] - ref.low) <= 1 / 40 + 0.005 and abs(r[hi] - ref.high) <= 1 / 40 + 0.005, (meth, r[lo], r[hi], ref)

def test_unpaired_contrast_matches_scipy_two_sample_bootstrap():
    # the unpaired difference resamples each condition on its own: scipy's independent two-sample bootstrap
    sim = simulate_trials({"DAgger": 0.75, "Weight": 0.85}, tasks=("Box",), n_init=60, seed=5)
    c = contrast(sim, "Weight", "DAgger", "progress", task="Box", paired=False, n_boot=20_000, seed=1)
    a, b = (sim.progress[sim.condition == k].to_numpy() for k in ("Weight", "DAgger"))
    assert c.ci.stat == pytest.approx(a.mean() - b.mean())
    for meth, got in (("percentile", c.ci.percentile), ("BCa", c.ci.bca)):
        ref = stats.bootstrap((a, b), lambda u, v, axis=-1: u.mean(axis) - v.mean(axis), n_resamples=20_000, method=meth,
                              random_state=0).confidence_interval
        assert got == pytest.approx((ref.low, ref.high), abs=0.012), (meth, got, ref)

# ---------- (2) Table III ----------

def test_table3_reconstruction_reproduces_published_success():
    pub = pd.read_csv(paper_root() / "table3_policy.csv")
    pub = pub[pub.metric == "success"].set_index("condition")
    rec = reconstruct_table3()
    assert rec.columns.tolist() == ["task", "condition", "trial", "success"]           # no invented progress
    assert (rec.groupby(["condition", "task"]).size() == 20).all() and len(rec) == 16 * 20
    for c in CONDITIONS:
        for t in TASKS:
            assert rec.success[(rec.condition == c) & (rec.task == t)].mean() == pub.loc[c, t], (c, t)
        rates = [rec.success[(rec.condition == c) & (rec.task == t)].mean() for t in TASKS]
        assert round_half_up(np.mean(rates)) == pub.loc[c, "Mean"], c
    disk = load_trials(paper_root() / "table3_trials_reconstructed.csv", success_only=True)
    assert disk.equals(rec)
    for f in ("table2_eta2.csv", "table3_policy.csv", "rq1_reported.csv", "README.md"):
        assert (paper_root() / f).is_file()

def test_table3_rejects_a_rate_that_is_not_a_count():
    t3 = pd.read_csv(paper_root() / "table3_policy.csv")
    with pytest.raises(ValueError, match=r"'Filter', 'Printer'.*not a whole number"):
        reconstruct_table3(t3.assign(Printer=t3.Printer.where(~((t3.metric == "success") & (t3.condition == "Filter")), 0.37)))

# ---------- (3) validation ----------

@pytest.fixture
def records():
    d = pd.DataFrame({"task": np.repeat(["PhoneE", "Box"], 4), "condition": np.tile(["DAgger", "DAgger", "Weight", "Weight"], 2),
                      "trial": np.tile([1, 2], 4), "completed": [4, 1, 4, 3, 5, 0, 2, 5], "n_subtasks": [4] * 4 + [5] * 4})
    return d.assign(success=d.completed == d.n_subtasks, termination=np.where(d.completed == d.n_subtasks, "success", "failure"))

def test_valid_records_load(records, tmp_path):
    t = load_trials(records)
    assert t.progress.tolist() == [1, .25, 1, .75, 1, 0, .4, 1]
    records.to_csv(tmp_path / "r.csv", index=False)
    records.to_parquet(tmp_path / "r.parquet")
    assert load_trials(tmp_path / "r.csv").equals(t) and load_trials(tmp_path / "r.parquet").equals(t)

@pytest.mark.parametrize("edit, message", [
    (lambda d: d.drop(columns="completed"), "missing column 'completed'"),
    (lambda d: d.drop(columns="termination"), "missing column 'termination'"),
    (lambda d: d.assign(completed=d.completed.where(d.index != 3, 5)), r"out of range \[0, 1\] at row 3 .*5 / 4"),
    (lambda d: d.assign(completed=d.completed.where(d.index != 5, -1)), r"out of range \[0, 1\] at row 5"),
    (lambda d: d.assign(n_subtasks=d.n_subtasks.where(d.index != 0, 0), completed=d.completed.where(d.index != 0, 0)),
     r"out of range \[0, 1\] at row 0"),
    (lambda d: d.assign(completed=d.completed.astype(float).where(d.index != 1, 1.5)), "completed: 1.5 at row 1 .* not a whole number"),
    (lambda d: d.assign(success=d.index == 1, termination=np.where(d.index == 1, "success", "failure")),
     "success must hold exactly when progress == 1: row 0"),
    (lambda d: d.assign(success=d.success.where(d.index != 7, False), termination=d.termination.where(d.index != 7, "timeout")),
     "row 7 .* success=False with progress 5 / 5"),
    (lambda d: d.assign(condition=d.condition.replace("Weight", "RECAP")), "condition: unknown value 'RECAP' at row 2"),
    (lambda d: d.assign(trial=d.trial.where(d.index != 3, 1)),
     r"duplicated \(task, condition, trial\) id \('PhoneE', 'Weight', 1\) at rows \[2, 3\]"),
    (lambda d: d.assign(termination=d.termination.replace("failure", "gave up")), "termination: unknown value 'gave up'"),
    (lambda d: d.assign(termination="failure"), "termination: 'failure' at row 0 .* contradicts success=True"),
    (lambda d: d.assign(task=d.task.where(d.index != 2, None)), "task: missing value at row 2"),
    (lambda d: d.assign(success=d.success.astype(object).where(d.index != 0, "y")), "success: 'y' at row 0"),
    (lambda d: d.assign(n_subtasks=[4, 4, 4, 5, 5, 5, 5, 5]), "n_subtasks: task 'PhoneE' has several values \\[4, 5\\]"),
    (lambda d: d.assign(progress=0.5), "progress: 0.5 at row 0 .* is not completed / n_subtasks"),
])
def test_validation_errors(records, edit, message):
    with pytest.raises(ValueError, match=message): load_trials(edit(records))

def test_conditions_are_overridable(records):
    with pytest.raises(ValueError, match="unknown value 'DAgger'"): load_trials(records, conditions=("A", "Weight"))
    assert len(load_trials(records, conditions=("DAgger", "Weight", "Other"))) == 8

# ---------- (4) paired vs unpaired ----------

def test_paired_contrast_is_narrower_when_init_ids_share_difficulty():
    # each initial condition's difficulty (sd 3 on the logit scale) is shared by both conditions: pairing cancels it
    # (over seeds 0-7 the paired/unpaired width ratio is 0.52-0.67 at sd 3; we ask for < 0.8)
    sim = simulate_trials({"DAgger": 0.8, "Weight": 0.9}, n_init=20, difficulty=3.0, seed=11)
    p, u = (contrast(sim, "Weight", "DAgger", "progress", paired=k, n_boot=4000, seed=2) for k in (True, False))
    assert p.paired and not u.paired and p.n_pairs == 80 and u.n_pairs == 0
    assert p.ci.stat == pytest.approx(u.ci.stat)                         # one trial per (task, init_id): same estimate
    assert (p.ci.high - p.ci.low) < 0.8 * (u.ci.high - u.ci.low)
    assert contrast(sim, "Weight", "DAgger", "progress", n_boot=500).paired  # "auto" pairs a complete schedule
    # no shared difficulty: pairing buys little, both intervals are about equally wide
    ind = simulate_trials({"DAgger": 0.8, "Weight": 0.9}, n_init=20, difficulty=0.0, seed=11)
    p0, u0 = (contrast(ind, "Weight", "DAgger", "progress", paired=k, n_boot=4000, seed=2) for k in (True, False))
    assert 0.7 < (p0.ci.high - p0.ci.low) / (u0.ci.high - u0.ci.low) < 1.3

def test_pairing_rules():
    sim = simulate_trials({"DAgger": 0.8, "Weight": 0.9}, tasks=("Box", "PhoneE"), n_init=10, seed=1)
    gap = sim.drop(index=sim.index[(sim.condition == "DAgger") & (sim.task == "Box") & (sim.init_id == 3)])
    assert not contrast(gap, "Weight", "DAgger", n_boot=500).paired
    with pytest.raises(ValueError, match=r"\('Box', 3\) is run under only one"): contrast(gap, "Weight", "DAgger", paired=True, n_boot=500)
    with pytest.raises(ValueError, match="no init_id column"): contrast(sim.drop(columns="init_id"), "Weight", "DAgger", paired=True)
    assert contrast(sim, "Weight", "DAgger", n_boot=500, seed=4).ci == contrast(sim, "Weight", "DAgger", n_boot=500, seed=4).ci

# ---------- (5) Holm ----------

def test_holm_is_monotone_and_never_below_raw():
    rng = np.random.default_rng(0)
    for m in (1, 2, 6, 24):
        p = rng.random(m) ** 3
        adj = holm(p)
        order = np.argsort(p, kind="stable")
        assert (adj >= p - 1e-15).all() and (adj <= 1).all() and (np.diff(adj[order]) >= -1e-15).all()
        assert adj[order[0]] == pytest.approx(min(1, m * p[order[0]]))
    sim = simulate_trials({"SFT Init": 0.75, "DAgger": 0.8, "Weight": 0.9}, n_init=20, seed=3)
    for tab in (exact_tests(sim), success_glm(sim)):
        order = np.argsort(tab.p.to_numpy(), kind="stable")
        assert (tab.p_holm >= tab.p).all() and (np.diff(tab.p_holm.to_numpy()[order]) >= -1e-15).all()

# ---------- (6) logistic model and exact tests ----------

def test_glm_odds_ratio_above_one_for_the_better_condition():
    sim = simulate_trials({"DAgger": 0.75, "Weight": 0.92}, n_init=40, difficulty=0.5, seed=8)     # success about 0.3 vs 0.7
    g = success_glm(sim, pairs=[("Weight", "DAgger")])
    assert g.odds_ratio.iloc[0] > 1 and g.or_low.iloc[0] > 1 and g.p.iloc[0] < 0.01
    assert g.se_kind.iloc[0] == "cluster-robust by ('task', 'init_id') (160 clusters), t(159) reference"
    m = success_glm(sim.drop(columns="init_id"), pairs=[("Weight", "DAgger")])
    assert m.se_kind.iloc[0] == "model-based" and m.log_or.iloc[0] == pytest.approx(g.log_or.iloc[0])
    # no condition effect: the interval covers 1
    null = simulate_trials({"DAgger": 0.85, "Weight": 0.85}, n_init=40, seed=9)
    n = success_glm(null, pairs=[("Weight", "DAgger")], cluster=None)
    assert n.or_low.iloc[0] < 1 < n.or_high.iloc[0]

def test_exact_tests_match_scipy_per_task():
    rec = reconstruct_table3()
    et = exact_tests(rec, pairs=[("Weight", "SFT Init")]).set_index("task")
    assert et.loc["PhoneH", ["k_a", "n_a", "k_b", "n_b"]].tolist() == [14, 20, 0, 20]
    assert et.loc["PhoneH", "p"] == pytest.approx(stats.fisher_exact([[14, 0], [6, 20]]).pvalue)
    bo = exact_tests(rec, pairs=[("Weight", "SFT Init")], test="boschloo").set_index("task")
    assert bo.loc["PhoneE", "p"] == pytest.approx(stats.boschloo_exact([[16, 6], [4, 14]]).pvalue)

def test_alignment_orients_lower_is_better():
    diag = pd.DataFrame({"condition": list("ABCD") * 2, "task": ["Box"] * 4 + ["PhoneE"] * 4, "eta2": [.01, .05, .09, .13, .02, .04, .08, .12]})
    out = diag.assign(success=1 - diag.eta2 * 5)                                        # lower eta2, higher success
    al = alignment(diag, out, "eta2", n_boot=1000)
    assert al.sign == -1 and al.tau == pytest.approx(stats.kendalltau(-diag.eta2, out.success).statistic) and al.tau > 0.9
    assert alignment(diag.rename(columns={"eta2": "R_prog"}), out, "R_prog", n_boot=1000).tau < -0.9

# ---------- (7) import ----------

def test_import_does_not_pull_torch():
    code = "import sys, advguide.trials; print(*[m in sys.modules for m in ('torch', 'lerobot', 'transformers')])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False", "False"]

# ---------- (8) issue 18: the logistic model's clusters and separation ----------

def null_replicates(reps: int, seed: int = 0) -> list:
    "`reps` null data sets of `simulate_trials`' default design (4 tasks, 20 paired initial conditions, 4 blocks), made in one call."
    tasks = tuple(f"{r}:{t}" for r in range(reps) for t in TASKS)          # tasks are independent: one call, split by replicate
    sim = simulate_trials({"DAgger": 0.85, "Weight": 0.85}, tasks=tasks, seed=seed)
    rep = sim.task.str.split(":").str[0].astype(int)
    return [d.assign(task=d.task.str.split(":").str[1]) for _, d in sim.groupby(rep)]

def test_glm_rejects_a_true_null_at_its_nominal_level():
    # issue 18: clustering by the 4 schedule blocks rejected this null 13 % of the time at 5 % (the issue measured
    # 11.5 %). Clustered by the pairing unit (task, init_id: 80 clusters) with a t(79) reference, 300 replicates must
    # reject within the central 99 % binomial range of a 5 % test: 6..25 of 300 (this seed: 11; by block: 39).
    rej = [success_glm(d, pairs=[("Weight", "DAgger")]).p.iloc[0] < 0.05 for d in null_replicates(300)]
    lo, hi = stats.binom.interval(0.99, 300, 0.05)
    assert lo <= sum(rej) <= hi, sum(rej)
    g = success_glm(null_replicates(1)[0], pairs=[("Weight", "DAgger")])
    assert g.se_kind.iloc[0] == "cluster-robust by ('task', 'init_id') (80 clusters), t(79) reference"

def test_glm_refuses_fewer_than_10_clusters():
    sim = simulate_trials({"DAgger": 0.8, "Weight": 0.9}, seed=1)
    with pytest.raises(ValueError, match=r"cluster: 'block' gives 4 clusters.*at least 10.*cluster=\('task', 'init_id'\)"):
        success_glm(sim, cluster="block")

def test_glm_cluster_se_and_p_match_statsmodels_t_reference():
    import statsmodels.api as sm
    sim = simulate_trials({"DAgger": 0.75, "Weight": 0.92}, n_init=15, seed=5)
    g = success_glm(sim, pairs=[("Weight", "DAgger")])
    X = np.column_stack([np.ones(len(sim))] + [sim.task == t for t in TASKS[1:]] + [sim.condition == "Weight"]).astype(float)
    grp = sim.groupby(["task", "init_id"]).ngroup().to_numpy()
    r = sm.GLM(sim.success.to_numpy(float), X, family=sm.families.Binomial()).fit(cov_type="cluster", cov_kwds={"groups": grp})
    assert g.log_or.iloc[0] == pytest.approx(r.params[-1]) and g.se.iloc[0] == pytest.approx(r.bse[-1])
    assert g.p.iloc[0] == pytest.approx(2 * stats.t.sf(abs(r.params[-1] / r.bse[-1]), 59))
    lo = np.exp(r.params[-1] - stats.t.ppf(0.975, 59) * r.bse[-1])
    assert g.or_low.iloc[0] == pytest.approx(lo)

def separated_cells():
    "2 tasks x 2 conditions, 20 trials each: SFT Init 0/20 on PhoneE, Weight 20/20 on Box, the other two cells 10/20."
    k = {("PhoneE", "SFT Init"): 0, ("PhoneE", "Weight"): 10, ("Box", "SFT Init"): 10, ("Box", "Weight"): 20}
    rows = [dict(task=t, condition=c, trial=i + 1, success=i < n) for (t, c), n in k.items() for i in range(20)]
    return load_trials(pd.DataFrame(rows), success_only=True)

def test_glm_refuses_a_separated_task_condition_cell():
    # issue 18: every task and every condition has both outcomes, so the one-at-a-time check let this through and
    # statsmodels returned a log-odds near 24 with an SE in the thousands (a RuntimeWarning at most)
    with pytest.raises(ValueError, match=r"\('PhoneE', 'SFT Init'\) 0/20.*\('Box', 'Weight'\) 20/20.*exact_tests"):
        success_glm(separated_cells(), cluster=None)
    # one extreme cell on a full grid does not separate an additive model: Table III (SFT Init 0/20 on PhoneH and
    # Printer) still fits, with finite odds ratios
    g = success_glm(reconstruct_table3())
    assert np.isfinite(g.se).all() and (g.se < 5).all()

def test_holm_matches_statsmodels():
    from statsmodels.stats.multitest import multipletests
    rng = np.random.default_rng(3)
    for m in (1, 2, 5, 24):
        p = np.r_[rng.random(m - 1) ** 2, 0.5][:m]
        assert holm(p) == pytest.approx(multipletests(p, method="holm")[1])
    assert holm([0.01, 0.01, 0.04]) == pytest.approx([0.03, 0.03, 0.04])
