"""R_int / R_prog on synthetic data with known truth, the matching rules, and bad input."""
import numpy as np
import pandas as pd
import pytest
from advguide.synth import SynthConfig, make_synth_frames, load_synth
from advguide.segment import segments_from_stages, segments_from_csv, segments_frame
from advguide.diagnostics import r_int, r_prog, takeover_events

@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = make_synth_frames(tmp_path_factory.mktemp("d") / "s", SynthConfig(n_demo=5, n_rollout=30, n_takeover=30, seed=11))
    tab = load_synth(root)
    segs = segments_from_stages(tab)
    emb = np.random.default_rng(0).normal(size=(len(segs), 8)) + segs.subtask.to_numpy()[:, None]
    return tab, segs, emb

def oracles(tab, segs):
    o_int = np.where(tab.human, 1.0, -1.0)
    o_prog = np.zeros(len(tab))
    for s in segs.itertuples(): o_prog[s.row_start:s.row_end + 1] = 1.0 if s.status == "advancing" else -1.0
    return o_int, o_prog

def test_perfect_negated_and_noise(synth):
    tab, segs, emb = synth
    o_int, o_prog = oracles(tab, segs)
    ri, rp = r_int(o_int, tab), r_prog(o_prog, segs, emb)
    assert ri.value == 1.0 and rp.value == 1.0 and ri.info["events"] >= 15 and len(rp.units) >= 8
    assert r_int(-o_int, tab, ci=False).value == 0.0 and r_prog(-o_prog, segs, emb, ci=False).value == 0.0
    noise = np.random.default_rng(3).normal(size=len(tab))
    rn, pn = r_int(noise, tab), r_prog(noise, segs, emb)
    assert rn.ci.low < 0.5 < rn.ci.high and pn.ci.low < 0.5 < pn.ci.high

def test_ground_truth_stall_signal_beats_chance(synth):
    tab, segs, emb = synth
    u = -tab.stalled.to_numpy()                                 # "not stalling is good"
    assert r_int(u, tab).ci.low > 0.5

def test_same_trajectory_candidates_are_excluded():
    tab = pd.DataFrame({"episode": np.repeat([0, 1, 2], 4), "t": np.tile(np.arange(4), 3), "success": np.repeat([False, True, True], 4)})
    segs = segments_frame(pd.DataFrame({"episode": [0, 0, 1, 2], "subtask": [0, 1, 1, 1], "start": [0, 2, 0, 0], "end": [1, 3, 3, 3],
                                        "status": ["advancing", "stalled", "advancing", "advancing"]}), tab)
    emb = np.array([[0.0], [0.0], [5.0], [1.0]])                # the stalled segment's nearest is its own episode's segment
    res = r_prog(np.zeros(12), segs, emb, pct=100, ci=False)
    assert res.units.advancing_episode.tolist() == [2] and res.units.dist.tolist() == [1.0]

def test_percentile_rule_drops_far_pairs(synth):
    tab, segs, emb = synth
    o_int, o_prog = oracles(tab, segs)
    full, tight = r_prog(o_prog, segs, emb, pct=100, ci=False), r_prog(o_prog, segs, emb, pct=50, ci=False)
    assert tight.info["dropped_beyond_pct"] > 0 and len(tight.units) == len(full.units) - tight.info["dropped_beyond_pct"]
    assert tight.units.dist.max() <= tight.info["threshold"] < full.units.dist.max()
    pairs = ["stalled_seg", "advancing_seg"]
    assert set(map(tuple, tight.units[pairs].values)) <= set(map(tuple, full.units[pairs].values))

def test_window_shrinking_rule_and_skips():
    tab = pd.DataFrame({"episode": [0] * 6, "source": ["takeover"] * 6, "human": [True, False, True, True, True, False]})
    ev = takeover_events(tab)
    assert ev[["row", "takeover_len", "policy_len", "w"]].values.tolist() == [[0, 1, 0, 0], [2, 3, 1, 1]]
    res = r_int(np.array([0, 1, 3, -9, -9, 0.]), tab, ci=False)
    assert res.skipped == 1 and res.units.takeover_mean.tolist() == [3.0] and res.units.policy_mean.tolist() == [1.0] and res.value == 1.0

def test_subtask_without_advancing_is_reported_not_fatal():
    tab = pd.DataFrame({"episode": np.repeat([0, 1], 3), "t": np.tile(np.arange(3), 2), "success": np.repeat([False, False], 3)})
    segs = segments_frame(pd.DataFrame({"episode": [0, 0, 1, 1], "subtask": [0, 1, 0, 2], "start": [0, 1, 0, 1], "end": [0, 2, 0, 2],
                                        "status": ["advancing", "stalled", "advancing", "stalled"]}), tab)
    with pytest.raises(ValueError, match="no stalled segment has an advancing match"): r_prog(np.zeros(6), segs, np.zeros((4, 2)))
    segs2 = pd.concat([segs, segments_frame(pd.DataFrame({"episode": [1], "subtask": [1], "start": [1], "end": [1], "status": ["advancing"]}), tab)])
    segs2 = segs2[~((segs2.episode == 1) & (segs2.subtask == 2))].reset_index(drop=True)
    segs2.loc[len(segs2)] = {"episode": 0, "subtask": 2, "start": 2, "end": 2, "status": "stalled", "row_start": 2, "row_end": 2}
    segs2.loc[1, ["end", "row_end"]] = [1, 1]
    res = r_prog(np.arange(6.0), segs2, np.zeros((len(segs2), 2)), ci=False)
    per = res.info["per_subtask"].set_index("subtask")
    assert per.loc[2, "unmatched"] == 1 and per.loc[1, "pairs"] == 1 and res.skipped >= 1

def test_bad_inputs(synth):
    tab, segs, emb = synth
    with pytest.raises(ValueError, match="the chunk table has"): r_int(np.zeros(len(tab) - 1), tab)
    with pytest.raises(ValueError, match="no takeover event"): r_int(np.zeros(len(tab)), tab.assign(human=False))
    bad = np.where(np.arange(emb.size).reshape(emb.shape) == 5, np.nan, emb)
    with pytest.raises(ValueError, match="embeddings have NaN"): r_prog(np.zeros(len(tab)), segs, bad)
    with pytest.raises(ValueError, match="embeddings has 3 rows"): r_prog(np.zeros(len(tab)), segs, emb[:3])
    with pytest.raises(ValueError, match="adv has NaN"): r_int(np.full(len(tab), np.nan), tab)

def test_segments_from_csv(tmp_path):
    tab = pd.DataFrame({"episode": np.repeat([0, 1], 4), "t": np.tile(np.arange(4), 2), "success": np.repeat([True, False], 4)})
    p = tmp_path / "ann.csv"
    pd.DataFrame({"episode": [0, 0, 1, 1], "subtask": [0, 1, 0, 1], "start": [0, 2, 0, 1], "end": [1, 3, 0, 3],
                  "completed": [1, 1, 1, 0]}).to_csv(p, index=False)
    s = segments_from_csv(p, tab)
    assert s.status.tolist() == ["advancing", "advancing", "advancing", "stalled"] and s.row_start.tolist() == [0, 2, 4, 5]
    pd.DataFrame({"episode": [5], "subtask": [0], "start": [0], "end": [0], "status": ["advancing"]}).to_csv(p, index=False)
    with pytest.raises(ValueError, match="episode 5 is not in the chunk table"): segments_from_csv(p, tab)

# ---------- issue 18: R_prog's clustered CI, R_int's policy window, η² CIs, the horizon sweep ----------

def pairs_10_30():
    "Sub-task 0: 10 stalled segments all below their match (scores 1); sub-task 1: 30, 18 below (mean 0.6)."
    adv = np.r_[np.zeros(10), 1.0, np.zeros(18), np.ones(12), 0.5]
    sub = np.r_[np.zeros(11), np.ones(31)].astype(int)
    status = ["stalled"] * 10 + ["advancing"] + ["stalled"] * 30 + ["advancing"]
    ep = np.r_[np.arange(10), 100, np.arange(10, 40), 101]
    segs = pd.DataFrame({"episode": ep, "subtask": sub, "status": status, "row_start": np.arange(42), "row_end": np.arange(42)})
    return adv, segs, np.zeros((42, 2))

def test_r_prog_clustered_ci_is_around_the_mean_of_subtask_means():
    # issue 18: the value was the mean of sub-task means (0.80) but the clustered CI's statistic the pooled mean (0.70)
    adv, segs, emb = pairs_10_30()
    for cluster in (False, True):
        d = r_prog(adv, segs, emb, pct=100, cluster=cluster, n_boot=2000)
        assert d.value == pytest.approx(0.8) and d.ci.stat == pytest.approx(0.8)
        assert d.ci.low <= d.value <= d.ci.high and d.ci.percentile[0] <= d.value <= d.ci.percentile[1]

def mid_chunk_takeover():
    "One takeover episode: 6 policy chunks, a chunk where the expert takes over after 40 % of it, 3 human chunks."
    frac = np.r_[np.zeros(6), 0.4, np.ones(3)]
    return pd.DataFrame({"episode": 0, "t": np.arange(10), "source": "takeover", "human": frac >= 0.5, "human_frac": frac})

def test_r_int_cuts_the_policy_window_at_the_first_human_frame():
    tab = mid_chunk_takeover()
    adv = np.r_[np.zeros(6), 5.0, np.ones(3)]            # the expert's frames lift the boundary chunk's advantage
    clean, label = r_int(adv, tab, ci=False), r_int(adv, tab, ci=False, policy="label")
    assert clean.info["policy"] == "clean" and label.info["policy"] == "label"
    assert clean.units.policy_start.tolist() == [3] and clean.units.policy_mean.tolist() == [0.0] and clean.value == 1.0
    assert label.units.policy_start.tolist() == [4] and label.units.policy_mean.iloc[0] == pytest.approx(5 / 3)
    assert label.value == 0.0
    assert clean.units.gap.tolist() == [1] and label.units.gap.tolist() == [0]
    # a table without per-chunk human fractions has only the labels: "auto" says which rule it used
    assert r_int(adv, tab.drop(columns="human_frac"), ci=False).info["policy"] == "label"
    with pytest.raises(ValueError, match="human_frac"): r_int(adv, tab.drop(columns="human_frac"), ci=False, policy="clean")

def test_eta_squared_ci_and_permutation_null_against_scipy():
    from scipy import stats
    from advguide.diagnostics import eta_squared, eta_squared_ci
    rng = np.random.default_rng(0)
    ep = np.repeat(np.arange(40), 25)
    sub = np.tile(np.repeat([0, 1, 2], [8, 9, 8]), 40)
    z0 = rng.normal(size=len(ep))
    null = eta_squared_ci(z0, sub, ep, n_boot=1000, n_perm=1000, seed=0)
    assert null["eta2"] == pytest.approx(eta_squared(z0, sub)) and null["low"] <= null["eta2"] <= null["high"]
    f = lambda x, y: eta_squared(x, y.astype(int))
    ref = stats.permutation_test((z0, sub), f, permutation_type="pairings", n_resamples=2000, random_state=0)
    assert null["null95"] == pytest.approx(np.quantile(ref.null_distribution, 0.95), rel=0.2)
    assert null["null95"] == pytest.approx(np.quantile([eta_squared(rng.permutation(z0), sub) for _ in range(300)], 0.95), rel=0.25)
    z1 = z0 + 0.4 * sub                                    # a real sub-task effect clears the noise floor
    eff = eta_squared_ci(z1, sub, ep, n_boot=1000, n_perm=500, seed=0)
    assert eff["low"] > eff["null95"] and eff["p_perm"] < 0.01 and null["p_perm"] > 0.05

def test_horizon_sweep_screens_each_n(synth):
    from advguide.advantage import nstep_td, CONFIGS
    from advguide.diagnostics import horizon_sweep
    tab, segs, emb = synth
    rng = np.random.default_rng(1)
    outs = {c: pd.DataFrame({"q": rng.normal(size=len(tab)), "v": rng.normal(size=len(tab)), "v_target": rng.normal(size=len(tab))})
            for c in {c for c, _ in CONFIGS}}
    images = rng.normal(size=(len(tab), 4))
    sw = horizon_sweep(outs, tab, images, {"R_prog": segs}, horizons=(1, 3), n_boot=50, task="t")
    assert sorted(sw.n.unique()) == [1, 3] and set(sw.advantage) == {"n-step TD"} and (sw.task == "t").all()
    o = outs["IQL"]
    want = r_int(nstep_td(tab.reward, tab.done, o.v, o.v_target, tab.episode, n=3, gamma=0.96), tab, ci=False).value
    got = sw[(sw.n == 3) & (sw.critic == "IQL") & (sw.diagnostic == "R_int")].value.iloc[0]
    assert got == pytest.approx(want)
