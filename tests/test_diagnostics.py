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
