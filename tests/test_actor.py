"""Stage III actor: the flow-matching loss against a plain reference, weighting on a toy mixture, one vs two processes,
checkpoints, bad inputs, and the LeRobot adapter (tiny pi0.5 / SmolVLA)."""
import json, subprocess, sys, textwrap
from pathlib import Path
import numpy as np
import pandas as pd
import pytest
torch = pytest.importorskip("torch")
from advguide.actor import (ActorConfig, ActorData, Actor, train_actor, toy_mixture, good_share, sample_time, frame_labels,
                            PolicyBatches, policy_processor, policy_losses, train_policy, load_policy)

REPO = Path(__file__).resolve().parents[1]

def small(**kw):
    return ActorConfig(**{**dict(hidden=32, n_layers=2, batch_size=32, updates=12, warmup=2, checkpoint_every=5, use_images=False), **kw})

def test_per_sample_loss_is_the_plain_reference():
    data = toy_mixture(64, chunk=3, seed=1)
    mask = torch.ones(64, 3, dtype=torch.bool)
    mask[::3, 2] = False
    data.mask = mask
    actor = Actor(small(), data)
    g = torch.Generator().manual_seed(0)
    b = data.batch(torch.arange(64))
    noise, t = torch.randn(b["act"].shape, generator=g), sample_time(64, g)
    got = actor.losses(b, noise, t)
    ref = []
    for i in range(64):                      # one sample at a time, written out
        a = (b["act"][i] - actor.act_mu) / actor.act_sd
        x = t[i] * noise[i] + (1 - t[i]) * a
        v = actor.net(((b["obs"][i] - actor.obs_mu) / actor.obs_sd)[None], x[None], t[i:i + 1])[0]
        err = ((v - (noise[i] - a)) ** 2).mean(-1)
        ref.append(err[b["mask"][i]].mean())
    torch.testing.assert_close(got, torch.stack(ref), rtol=1e-5, atol=1e-6)

@pytest.mark.parametrize("seed", [3])
def test_weighting_moves_the_policy_to_the_good_mode(seed):
    toy = toy_mixture(512, seed=seed)
    cfg = dict(hidden=64, n_layers=2, batch_size=128, updates=300, warmup=20, use_images=False, seed=seed)
    share = {c: good_share(train_actor(toy, ActorConfig(condition=c, **cfg), progress=False)[0], toy, seed=seed) for c in ("sft", "weight", "filter")}
    assert 0.35 < share["sft"] < 0.65, share
    assert share["weight"] > share["sft"] + 0.2 and share["weight"] > 0.75, share
    assert share["filter"] > 0.9, share

def test_zero_weight_batches_are_skipped_and_counted():
    toy = toy_mixture(64, seed=0)
    toy.human = torch.zeros_like(toy.human)
    toy.human[0] = 1          # one human sample: most batches of 4 have none
    actor, h = train_actor(toy, small(condition="dagger", batch_size=4, updates=20), progress=False)
    assert h.skipped.any() and (~h.skipped).any()
    assert h.loss[h.skipped].isna().all() and np.isfinite(h.loss[~h.skipped]).all()
    assert all(torch.isfinite(p).all() for p in actor.parameters())

def test_resume_is_exact_and_foreign_checkpoints_are_refused(tmp_path):
    toy = toy_mixture(64, seed=0)
    cfg = small(condition="weight", ema=0.1)
    a_full, h_full = train_actor(toy, cfg, progress=False)
    train_actor(toy, cfg, ckpt_dir=tmp_path, stop_at=7, progress=False)
    a_res, h_res = train_actor(toy, cfg, ckpt_dir=tmp_path, progress=False)
    pd.testing.assert_frame_equal(h_full, h_res)
    for k, v in a_full.state_dict().items(): assert torch.equal(v, a_res.state_dict()[k]), k
    with pytest.raises(ValueError, match="another configuration"):
        train_actor(toy, small(condition="filter", ema=0.1), ckpt_dir=tmp_path, progress=False)

def test_bad_inputs():
    obs, act = np.zeros((4, 1)), np.zeros((4, 2, 1))
    with pytest.raises(ValueError, match="z contains NaN"): ActorData(obs, act, z=[0, np.nan, 0, 0])
    with pytest.raises(ValueError, match="w has a negative weight at row 2"): ActorData(obs, act, w=[1, 1, -1, 1])
    with pytest.raises(ValueError, match="w contains NaN"): ActorData(obs, act, w=[1, 1, np.nan, 1])
    with pytest.raises(ValueError, match="z has 3 rows, obs has 4"): ActorData(obs, act, z=[0, 0, 0])
    with pytest.raises(ValueError, match="actions must be"): ActorData(obs, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="needs calibrated advantages"): train_actor(ActorData(obs, act), small(condition="weight"), progress=False)
    with pytest.raises(ValueError, match="condition must be one of"): ActorConfig(condition="awr")

DIST = textwrap.dedent('''
    import json, sys, torch
    from advguide.actor import ActorConfig, train_actor, toy_mixture
    cond, out = sys.argv[1], sys.argv[2]
    cfg = ActorConfig(condition=cond, hidden=32, n_layers=2, batch_size=64, updates=6, warmup=2, use_images=False, seed=4)
    actor, h = train_actor(toy_mixture(256, seed=2), cfg, progress=False, device="cpu")
    dist = torch.distributed.is_initialized()
    if not dist or torch.distributed.get_rank() == 0:
        params = [p.detach().flatten().tolist() for p in actor.net.parameters()]
        with open(out, "w") as f: json.dump({"loss": h.loss.tolist(), "ess": h.ess.tolist(), "params": params}, f)
    if dist:                                            # tear down together (a peer leaving early can abort gloo)
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()
        import os
        os._exit(0)                                     # skip finalization: gloo's threads can abort an exiting process
''')

def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

@pytest.mark.parametrize("cond", ["filter", "weight"])
def test_two_processes_match_one(tmp_path, cond):
    script = tmp_path / "run.py"
    script.write_text(DIST)
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1",
           "PYTHONPATH": str(REPO)}                                   # this tree's advguide, not an installed one
    r = subprocess.run([sys.executable, str(script), cond, str(one)], capture_output=True, text=True, env=env, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    launch = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", str(_free_port())]
    r = subprocess.run([*launch, str(script), cond, str(two)],
                       capture_output=True, text=True, env=env, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    a, b = json.loads(one.read_text()), json.loads(two.read_text())
    np.testing.assert_allclose(a["loss"], b["loss"], rtol=1e-5)
    np.testing.assert_allclose(a["ess"], b["ess"], rtol=1e-6)
    for p, q in zip(a["params"], b["params"]): np.testing.assert_allclose(p, q, rtol=1e-4, atol=1e-6)

# ---- LeRobot adapter -------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from advguide.synth import SynthConfig, make_synth
    from advguide.data import load_chunks
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    root = make_synth(tmp_path_factory.mktemp("synth") / "ds", SynthConfig(n_demo=1, n_rollout=1, n_takeover=1, seed=2))
    table = load_chunks(root)
    ds = LeRobotDataset("advguide/synth", root=root, delta_timestamps={"action": [i / 30 for i in range(4)]})
    return table, ds

@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from advguide.tiny import tiny_pi05, tiny_smolvla
    d = tmp_path_factory.mktemp("tiny")
    return {"pi05": tiny_pi05(seed=0), "smolvla": tiny_smolvla(seed=0, path=d / "smolvlm")}

def test_frame_labels_and_alignment(synth):
    table, ds = synth
    lab = frame_labels(table, np.arange(len(table), dtype=float))
    assert len(lab) == ds.num_frames and sorted(lab["index"]) == list(range(ds.num_frames))
    for i in (0, len(lab) // 2, len(lab) - 1):                           # each frame carries its chunk's labels
        item = ds[int(lab["index"][i])]
        r = table.iloc[int(lab.row[i])]
        assert r["index"] <= item["index"].item() < r["index"] + r.n_frames and lab.z[i] == lab.row[i]
    with pytest.raises(ValueError, match="not aligned"): PolicyBatches(ds, lab.assign(index=lab["index"] + 1))
    with pytest.raises(ValueError, match="labels z contains NaN"): PolicyBatches(ds, lab.assign(z=np.nan))
    with pytest.raises(ValueError, match="z has 2 rows"): frame_labels(table, [0.0, 1.0])

@pytest.mark.parametrize("kind", ["pi05", "smolvla"])
def test_adapter_weights_one_is_lerobot_mean_and_training_steps(synth, tiny, kind, tmp_path):
    from advguide.tiny import tiny_tokenizer, tiny_pi05_patch
    table, ds = synth
    tiny[kind].save_pretrained(tmp_path / kind)
    with tiny_pi05_patch(): pol = load_policy(tmp_path / kind)
    pre = policy_processor(pol, ds.meta.stats, tokenizer=tiny_tokenizer())
    pb = PolicyBatches(ds, frame_labels(table, np.linspace(-2, 2, len(table))))
    start = np.flatnonzero(frame_labels(table)["index"].to_numpy() < 20)[:3]    # early frames: no padded action steps
    batch = pre(pb(start)[0])
    assert not batch["action_is_pad"].any()
    per = policy_losses(pol, batch, seed=1)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(1)
        mean = pol.forward(dict(batch))[0]
    torch.testing.assert_close((per * 1.0).sum() / len(per), mean)
    cfg = ActorConfig(condition="filter", batch_size=4, updates=4, warmup=1, lr=1e-3, checkpoint_every=2)
    before = {k: v.clone() for k, v in pol.state_dict().items()}
    with pytest.raises(ValueError, match="chunk_size 4 differs from the labels' chunk length C=30"):   # tiny chunk 4, C = 30
        train_policy(pol, pb, pre, cfg, ckpt_dir=tmp_path / "ck", progress=False)
    log = train_policy(pol, pb, pre, cfg, ckpt_dir=tmp_path / "ck", stop_at=2, progress=False, mapping="containing_chunk")
    log = train_policy(pol, pb, pre, cfg, ckpt_dir=tmp_path / "ck", progress=False, mapping="containing_chunk")
    assert len(log) == 4 and np.isfinite(log.loss).all() and (log.ess <= 4).all()
    assert any(not torch.equal(v, pol.state_dict()[k]) for k, v in before.items())
    with tiny_pi05_patch(): back = load_policy(tmp_path / "ck" / "pretrained_model")   # lerobot's checkpoint folder
    assert all(torch.equal(v, back.state_dict()[k]) for k, v in pol.state_dict().items())
    info = json.loads((tmp_path / "ck" / "pretrained_model" / "advguide.json").read_text())
    assert (info["mapping"], info["condition"], info["updates"]) == ("containing_chunk", "filter", 4)
    with pytest.raises(ValueError, match="another configuration"):
        train_policy(pol, pb, pre, ActorConfig(condition="weight", batch_size=4, updates=4), ckpt_dir=tmp_path / "ck", progress=False,
                     mapping="containing_chunk")

def test_load_policy_rejects_other_folders(tmp_path):
    with pytest.raises(ValueError, match="no config.json"): load_policy(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"type": "act"}))
    with pytest.raises(ValueError, match="'act' is not supported"): load_policy(tmp_path)
