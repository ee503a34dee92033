"""The pilot drivers (pilots/) at CI size: they run on the study's own stages, cache under its keys, and pair their trials."""
import sys
from dataclasses import asdict, replace
from pathlib import Path
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
pytest.importorskip("gym_aloha")
from advguide import study
from advguide.actor import load_actor
from advguide.embed import BlobEncoder
sys.path.insert(0, str(Path(__file__).parents[1] / "pilots"))
import in_line, length, oracle_cause, post_training, regime  # noqa: E402

def test_regime_pilot_counts_rollouts_and_caches_under_the_study_keys(tmp_path, monkeypatch):
    base = study.tiny_study()
    res = regime.rollouts_of("transfer", 0, {"n_demo": 3}, work=tmp_path, base=base, log=lambda m: None)
    assert res["n"] == base.n_rollout and 0 <= res["success"] <= res["n"] and sum(res["max_completed"].values()) == res["n"]
    cfg = study.task_config(replace(base, task_settings=(("transfer", {"n_demo": 3}),)), "transfer")
    assert study.stage_path(tmp_path / "transfer", cfg, "demo").exists()                  # where make study looks
    def no_rollout(*a, **k): raise AssertionError("an episode was collected again")
    monkeypatch.setattr(study, "collect_episodes", no_rollout)
    assert regime.rollouts_of("transfer", 0, {"n_demo": 3}, work=tmp_path, base=base, log=lambda m: None) == res

def test_regime_pilot_with_the_objects_poses_trains_and_rolls_out_a_privileged_actor(tmp_path):
    base, own = study.tiny_study(), {"n_demo": 3, "objects": True}                      # the ninth pilot's variant
    res = regime.rollouts_of("transfer", 0, own, work=tmp_path, base=base, log=lambda m: None)
    assert res["n"] == base.n_rollout
    cfg = study.task_config(replace(base, task_settings=(("transfer", own),)), "transfer")
    plain = study.task_config(replace(base, task_settings=(("transfer", {"n_demo": 3}),)), "transfer")
    demo = study.stage_path(tmp_path / "transfer", cfg, "demo")
    assert demo != study.stage_path(tmp_path / "transfer", plain, "demo")                 # its own stages, not the plain ones
    for stage in ("demo", "rollout"):                                                      # the poses are recorded
        root = demo if stage == "demo" else study.stage_path(tmp_path / "transfer", cfg, "rollout", "", [demo])
        assert "observation.environment_state" in pq.read_schema(next(root.glob("data/**/*.parquet"))).names, stage
    path = study.stage_path(tmp_path / "transfer", cfg, "sft", ".pt", [demo])
    assert load_actor(path).obs_mu.shape[0] == BlobEncoder(cfg.pixels).dim + 14 + 14 + 7   # image, qpos, ee, cube pose
    block = pd.DataFrame({"init_id": study.seeds(cfg, "trial", 1)})
    rec = study.trial_block(("transfer", "SFT Init", str(path), block, asdict(cfg)))  # trials see the poses too
    assert rec.init_id.tolist() == block.init_id.tolist()

def test_regime_pilot_with_relative_actions_anchors_the_actor_on_the_grippers(tmp_path):
    "Pilot 11's variant: the same demonstrations, and an SFT actor that learns each gripper target as an offset from the gripper."
    from advguide.data import frame_vectors, read_frames
    from advguide import rollout
    base, own = study.tiny_study(), {"n_demo": 3, "objects": True, "relative": True}
    res = regime.rollouts_of("transfer", 0, own, work=tmp_path, base=base, log=lambda m: None)
    assert res["n"] == base.n_rollout                                                     # its SFT actor rolls out
    cfg = study.task_config(replace(base, task_settings=(("transfer", own),)), "transfer")
    poses = study.task_config(replace(base, task_settings=(("transfer", {"n_demo": 3, "objects": True}),)), "transfer")
    w = tmp_path / "transfer"
    demo = study.stage_path(w, cfg, "demo")
    assert demo == study.stage_path(w, poses, "demo")                                     # the demonstrations are shared
    sft = study.stage_path(w, cfg, "sft", ".pt", [demo])
    assert sft != study.stage_path(w, poses, "sft", ".pt", [demo])
    actor = load_actor(sft)
    assert actor.cfg.relative == study.relative_pairs(cfg) and len(actor.cfg.relative) == 6
    data, _ = study.actor_samples(cfg, [demo], rollout.load_sim(demo))
    sel = read_frames(demo, ["frame_index"])["frame_index"] % cfg.sample_stride == 0
    ee = frame_vectors(demo, ["observation.ee_pose"])["observation.ee_pose"][sel][:, [0, 1, 2, 7, 8, 9]]   # each arm's xyz
    assert np.allclose(actor.anchor(data.obs)[:, [0, 1, 2, 8, 9, 10]].numpy(), ee, atol=1e-6)  # anchored on the grippers
    assert (actor.anchor(data.obs)[:, [3, 4, 5, 6, 7, 11, 12, 13, 14, 15]] == 0).all()        # orientation, grip: absolute
    offsets = (data.act - actor.anchor(data.obs)[:, None])[data.mask]
    assert np.allclose(actor.act_mu.numpy(), offsets.mean(0).numpy(), atol=1e-5)       # the normalisers are the offsets'

def test_regime_pilot_with_temporal_ensembling_reruns_only_how_the_sft_actor_is_run(tmp_path, monkeypatch):
    "Pilot 13's variant: the demonstrations and SFT actor of the plain design, rollouts and trials queried every step."
    from advguide import rollout
    base, plain, own = study.tiny_study(), {"n_demo": 3}, {"n_demo": 3, "execute": 1, "ensemble": 0.01}
    calls = []
    real = rollout.TemporalEnsemble.add
    monkeypatch.setattr(rollout.TemporalEnsemble, "add", lambda self, t, c: calls.append(t) or real(self, t, c))
    regime.rollouts_of("transfer", 0, plain, work=tmp_path, base=base, log=lambda m: None)
    assert not calls                                                                      # off by default
    res = regime.rollouts_of("transfer", 0, own, work=tmp_path, base=base, log=lambda m: None)
    assert res["n"] == base.n_rollout
    cfg, p = (study.task_config(replace(base, task_settings=(("transfer", o),)), "transfer") for o in (own, plain))
    w = tmp_path / "transfer"
    demo = study.stage_path(w, cfg, "demo")
    roll = study.stage_path(w, cfg, "rollout", "", [demo])
    assert len(calls) == sum(len(pd.read_parquet(f, columns=["index"])) for f in roll.glob("data/*/*.parquet"))   # every step
    assert demo == study.stage_path(w, p, "demo")
    assert study.stage_path(w, cfg, "sft", ".pt", [demo]) == study.stage_path(w, p, "sft", ".pt", [demo])   # one SFT actor
    assert roll != study.stage_path(w, p, "rollout", "", [demo])
    calls.clear()
    block = pd.DataFrame({"init_id": study.seeds(cfg, "trial", 1)})
    rec = study.trial_block(("transfer", "SFT Init", str(study.stage_path(w, cfg, "sft", ".pt", [demo])), block, asdict(cfg)))
    assert len(calls) == int(rec.steps.sum())                                           # the trials ensemble too

def test_oracle_cause_pilot_trains_its_variants_and_pairs_every_trial(tmp_path):
    out, work, logs = tmp_path / "out", tmp_path / "work", []
    out.mkdir()
    files = oracle_cause.run_seed(8, out, work, base=study.tiny_study(), n_trials=3, log=logs.append)
    assert list(files) == ["SFT Init", *oracle_cause.ACTORS]
    ids = study.seeds(replace(study.tiny_study(), seed=8), "trial", 3).tolist()
    for f in files.values(): assert pd.read_csv(f).init_id.tolist() == ids                  # the same initial conditions
    nets = {n: next((work / "pilots").glob(f"oracle_cause-s8-{n}-actors-*.pt")).read_bytes() for n in oracle_cause.ACTORS}
    assert len(set(nets.values())) == len(nets)                                              # four different actors
    other = study.tiny_study(post_updates=12)                                                # other settings, the same out
    with pytest.raises(ValueError, match="was made under key"):                             # the records are not reused
        oracle_cause.run_seed(8, out, work, base=other, n_trials=3, log=logs.append)
    res = oracle_cause.report(out, seeds=(8,), n_boot=200)
    assert len(res) == 2 * len(oracle_cause.PAIRS) and (res.n_pairs == 3).all()
    assert ((res.low <= res.pooled + 1e-12) & (res.pooled <= res.high + 1e-12)).all()
    assert (res["seed 8"] - res.pooled).abs().max() < 1e-12                               # one seed: its mean is the pool's

def test_post_training_pilot_finds_each_actor_by_its_key_or_says_why_not(tmp_path):
    with pytest.raises(ValueError, match="0 actors oracle-V1 .* run the variants first"):
        post_training.actor_path(tmp_path, "oracle-V1")
    (tmp_path / "pilots").mkdir()
    for k in ("actors-aaa", "actors-bbb"): (tmp_path / "pilots" / f"post_training-oracle-V1-{k}.pt").write_bytes(b"")
    with pytest.raises(ValueError, match="2 actors oracle-V1 .* delete the ones other settings made"):
        post_training.actor_path(tmp_path, "oracle-V1")
    (tmp_path / "pilots" / "post_training-oracle-V1-actors-aaa.pt").unlink()
    assert post_training.actor_path(tmp_path, "oracle-V1").name == "post_training-oracle-V1-actors-bbb.pt"

def test_post_training_pilot_ran_the_study_transfer_settings_with_each_variant():
    v = {k: post_training.cfg_of(k) for k in post_training.VARIANTS}
    assert {(c.n_demo, c.sft_updates, c.seed) for c in v.values()} == {(300, 12000, 7)}       # transfer's settings then, seed 7
    assert [(c.n_rollout, c.n_takeover, c.post_updates) for c in v.values()] == [(30, 30, 1500), (30, 30, 4000), (100, 100, 4000)]


def test_in_line_reading_measures_the_gap_along_and_off_the_sockets_axis():
    "Pilots 13-14's reading: a peg 120 mm along the socket's x axis and 3 mm off it, and what a target move closes."
    ident = [1.0, 0, 0, 0]                                                               # MuJoCo's (w, x, y, z)
    obj = np.array([[0.12, 0.003, 0.2, *ident, 0.0, 0.0, 0.2, *ident]])                 # peg, then socket
    a_s, along, off = in_line.gap(obj)
    assert np.allclose(a_s, [[1, 0, 0]]) and np.isclose(along[0], 0.12) and np.isclose(off[0], 0.003)
    ee = np.zeros((1, 14))
    ee[0, 0:3], ee[0, 7:10] = obj[0, 7:10], obj[0, 0:3]                                  # left holds the socket, right the peg
    target = np.zeros((1, 2, 16))
    target[0, :, 0:3], target[0, :, 8:11] = ee[0, 0:3], ee[0, 7:10]
    target[0, 0, 8] -= 0.010                                                             # the peg 10 mm towards the socket
    target[0, 1, 0] -= 0.004                                                             # the socket 4 mm away from the peg
    assert np.allclose(in_line.closing(obj, ee, target), [[10.0, -4.0]])
    stage = np.array([0, 2, 3, 3, 2, 3])
    objs = np.repeat(obj, 6, 0)
    objs[5, 1] = 0.005                                                                  # 5 mm off at the last frame
    r = in_line.after_alignment(stage, objs)
    assert r["first"] == 2 and np.isclose(r["share"], 0.75) and np.isclose(r["off_mm"], 3.0) and np.isclose(r["closest_mm"], 120.0)
    assert in_line.after_alignment(np.array([0, 1, 2]), objs[:3]) is None              # never in line

def test_length_choice_reproduces_pilot_18s_rule_and_applies_the_bar_as_written():
    b0, b1, s = length.line()
    assert np.allclose([b0, b1, s], [-39.348, 2.616, 0.955], atol=1e-3)              # the line the rule states
    bar = length.meets_bar(np.array([[3, 6, 6], [2, 20, 20], [20, 20, 5], [5, 5, 5], [15, 15, 14]]))
    assert bar.tolist() == [True, False, False, True, True]                          # floor 3; pooled 15 to 44
    ch = length.chances([24_000, 28_000, 32_000], draws=20_000)
    assert max(ch, key=lambda u: ch[u]["bar"]) == 28_000                             # the length the rule chose
    assert ch[24_000]["floor_fails"] > ch[32_000]["floor_fails"] and ch[24_000]["over"] < ch[32_000]["over"]
