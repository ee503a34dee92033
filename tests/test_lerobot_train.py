"""advguide-train: the weights file, the SampleWeighter inside lerobot-train, the global-batch weighted step (one vs two
processes), tiny pi0.5 / SmolVLA trained by lerobot's own loop and reloaded by lerobot's loader."""
import json, shutil
import numpy as np
import pandas as pd
import pytest
torch = pytest.importorskip("torch")
from advguide.core import data_fingerprint
from advguide.data import DatasetError, load_chunks, example_root
from advguide.lerobot import weight_frames, write_weights, read_weights, FRAME_COLUMNS

META = {"construction": {"critic": "iql", "advantage": "nstep", "n": 10, "gamma": 0.96},
        "calibration": {"rule": "value", "bins": 8, "key": "v"}, "critic": {"hidden": 256}}

@pytest.fixture(scope="module")
def example_weights(tmp_path_factory):
    root = example_root()
    table = load_chunks(root)
    u = np.sin(np.arange(len(table)) / 3.0)
    frames = weight_frames(table, u, 2 * u, root)
    path = write_weights(tmp_path_factory.mktemp("w") / "weights.parquet", frames, root, META)
    return root, table, frames, path

def test_weights_file_round_trip_and_frame_values(example_weights):
    root, table, frames, path = example_weights
    back, meta = read_weights(path, root)
    pd.testing.assert_frame_equal(back, frames)
    assert list(back.columns) == list(FRAME_COLUMNS) and back["index"].is_monotonic_increasing
    assert meta["dataset_fingerprint"] == data_fingerprint(root) and meta["chunk_len"] == table.attrs["chunk_len"]
    assert meta["mapping"] == "chunk" and meta["critic"] == {"hidden": 256}
    start = table["index"].to_numpy()                                     # every frame of a chunk carries its u and z
    row = np.searchsorted(start, back["index"].to_numpy(), side="right") - 1
    np.testing.assert_array_equal(row, back.row)
    np.testing.assert_array_equal(back.u, np.sin(row / 3.0))
    ex = json.loads((path.parent / "weights.exposure.json").read_text())
    assert set(ex["conditions"]) == {"dagger", "weight", "filter"} and ex["beta"] == 1.0 and ex["clip"] == 2.0
    assert 0 < ex["conditions"]["weight"]["ess_frac"] <= 1

def test_stale_and_foreign_weights_files_are_refused(example_weights, tmp_path):
    root, table, frames, path = example_weights
    stale = tmp_path / "stale"
    shutil.copytree(root, stale)
    read_weights(path, stale)                                             # an identical copy is the same data
    ep = next((stale / "data").rglob("*.parquet"))
    ep.write_bytes(ep.read_bytes() + b"\0")
    with pytest.raises(DatasetError, match="another version of the data"): read_weights(path, stale)
    frames.to_parquet(tmp_path / "plain.parquet")
    with pytest.raises(DatasetError, match="not an advguide weights file"): read_weights(tmp_path / "plain.parquet")
    with pytest.raises(DatasetError, match="no such weights file"): read_weights(tmp_path / "none.parquet")

# ---- the SampleWeighter and lerobot's factory ------------------------------------------------------------------

def test_weighter_refuses_missing_index_chunk_mismatch_and_stale_files(example_weights, tmp_path):
    from types import SimpleNamespace
    from lerobot.utils.sample_weighting import SampleWeightingConfig
    from advguide.lerobot import AdvantageWeighter, advguide_patches
    root, table, frames, path = example_weights
    with pytest.raises(DatasetError, match="frame index 99999 of the training batch is not in the weights file"):
        AdvantageWeighter.from_file(path, root, chunk_size=30).compute_batch_weights({"index": torch.tensor([3, 99999])})
    pol = SimpleNamespace(config=SimpleNamespace(chunk_size=50))                       # lerobot's pi0.5 / SmolVLA default
    cfg = lambda **extra: SampleWeightingConfig(type="advguide", progress_path=str(path), extra_params=extra)
    stale = tmp_path / "stale"
    shutil.copytree(root, stale)
    (stale / "meta" / "info.json").write_text((stale / "meta" / "info.json").read_text().replace('"fps": 30', '"fps": 30 '))
    with advguide_patches():
        from lerobot.utils.sample_weighting import make_sample_weighter as factory      # as lerobot_train.train imports it
        with pytest.raises(ValueError, match=r"chunk_size 50 differs .* C=30.*--policy.chunk_size=30.*mapping: containing_chunk"):
            factory(cfg(condition="weight"), pol, "cpu", dataset_root=str(root))
        w = factory(cfg(condition="weight", mapping="containing_chunk"), pol, "cpu", dataset_root=str(root))
        assert w.mapping == "containing_chunk" and w.get_stats()["mapping"] == "containing_chunk"
        with pytest.raises(DatasetError, match="another version of the data"):
            factory(cfg(mapping="containing_chunk"), pol, "cpu", dataset_root=str(stale))
        with pytest.raises(ValueError, match="unknown keys"): factory(cfg(betta=1.0), pol, "cpu", dataset_root=str(root))
        other = write_weights(tmp_path / "other.parquet", frames.iloc[:100], root, META)          # a partial file: refused at startup
        with pytest.raises(DatasetError, match=r"covers 100 of the \d+ frames .*first missing frame index 100.*re-run advguide construct"):
            factory(SampleWeightingConfig(type="advguide", progress_path=str(other), extra_params={"mapping": "containing_chunk"}),
                    pol, "cpu", dataset_root=str(root))
    ow = AdvantageWeighter(frames.iloc[:100], META | {"chunk_len": 30}, chunk_size=30)       # no dataset to check: at batch time
    with pytest.raises(DatasetError, match="frame index 500"): ow.compute_batch_weights({"index": torch.tensor([500])})

def test_exposure_json_must_belong_to_its_weights_file(example_weights, tmp_path):
    "The parquet and its exposure JSON are two writes: the JSON names the frames it summarises, and a foreign one is refused."
    from advguide.lerobot import read_exposure
    root, table, frames, path = example_weights
    a = write_weights(tmp_path / "a.parquet", frames, root, META)
    b = write_weights(tmp_path / "b.parquet", frames.assign(z=-frames.z), root, META)
    fa, ma = read_weights(a, root)
    assert read_exposure(a, fa, ma)["conditions"]["weight"]["ess_frac"] > 0
    shutil.copy(tmp_path / "b.exposure.json", tmp_path / "a.exposure.json")                   # b's statistics beside a
    with pytest.raises(DatasetError, match=r"a\.exposure\.json.*not the statistics of .*a\.parquet.*re-run advguide construct"):
        read_exposure(a, fa, ma)
    (tmp_path / "b.exposure.json").unlink()
    with pytest.raises(DatasetError, match=r"b\.exposure\.json: no such file"): read_exposure(b, *read_weights(b, root))

def test_dataset_folder_is_where_lerobot_keeps_a_hub_dataset(example_weights, tmp_path, monkeypatch):
    "Without --dataset.root the weights are checked against the folder lerobot reads: $HF_LEROBOT_HOME/<repo_id> or its Hub cache."
    import lerobot.datasets.dataset_metadata as dm
    from advguide.lerobot import dataset_folder
    root = example_weights[0]
    home = tmp_path / "lerobot_home"
    monkeypatch.setattr(dm, "HF_LEROBOT_HOME", home)                                          # HF_LEROBOT_HOME=tmp, as lerobot reads it
    monkeypatch.setattr(dm, "HF_LEROBOT_HUB_CACHE", home / "hub")
    snap = home / "hub" / "datasets--me--synth" / "snapshots" / "abc123"                      # what snapshot_download left there
    shutil.copytree(root, snap)
    monkeypatch.setattr(dm, "get_safe_version", lambda repo_id, version, **k: version)        # offline: no Hub lookups
    monkeypatch.setattr(dm, "snapshot_download", lambda repo_id, cache_dir=None, **k: str(cache_dir / "datasets--me--synth" / "snapshots" / "abc123"))
    assert dataset_folder(None, "me/synth") == snap
    read_weights(example_weights[3], dataset_folder(None, "me/synth"))                        # the same data: accepted
    shutil.copytree(root, home / "me" / "local")
    assert dataset_folder(None, "me/local") == home / "me" / "local"
    assert dataset_folder(str(root), "me/synth") == root

def test_zero_weights_on_half_the_batch_is_training_on_the_other_half(tmp_path):
    "A real tiny SmolVLA, one step of our update_policy: DAgger with the second half robot-executed == SFT on the first half."
    import copy
    from unittest import mock
    from accelerate import Accelerator
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker
    from advguide.lerobot import AdvantageWeighter, update_policy
    from advguide.tiny import tiny_smolvla, tiny_batch
    init = tiny_smolvla(seed=0, path=tmp_path / "vlm")
    batch = tiny_batch(init, batch_size=4, seed=1)
    batch["index"] = torch.arange(4)
    frames = pd.DataFrame({"index": np.arange(4), "episode_index": 0, "frame_index": np.arange(4), "row": 0, "source": "takeover",
                           "human": [True, True, False, False], "u": 0.0, "z": 0.0})
    g = torch.Generator().manual_seed(2)
    noise, t = torch.randn(4, init.config.chunk_size, init.config.max_action_dim, generator=g), torch.rand(4, generator=g)
    def step(b, condition):
        pol = copy.deepcopy(init)
        opt = torch.optim.SGD(pol.parameters(), lr=0.1)
        meters = MetricsTracker(4, 4, 1, {k: AverageMeter(k, ":.3f") for k in ("loss", "grad_norm", "lr", "update_s")})
        with mock.patch.object(pol.model, "sample_noise", lambda shape, device: noise[:shape[0]]), \
             mock.patch.object(pol.model, "sample_time", lambda n, device: t[:n]):
            update_policy(meters, pol, b, opt, 0.0, Accelerator(cpu=True),
                          sample_weighter=AdvantageWeighter(frames, {"chunk_len": 4}, condition=condition, chunk_size=4))
        return torch.cat([p.detach().flatten() for p in pol.parameters()])
    both = step(dict(batch), "dagger")
    half = step({k: v[:2] for k, v in batch.items()}, "sft")
    moved = both - torch.cat([p.detach().flatten() for p in init.parameters()])
    assert moved.abs().max() > 1e-4                                                      # the step did something
    torch.testing.assert_close(both, half, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(both, step(dict(batch), "sft"), atol=1e-6)                  # and the zero weights mattered

# ---- two processes: the gradient of the global batch -----------------------------------------------------------

Z = np.arange(8, dtype=float)                       # global median 3.5: Filter keeps rank 1's half only; local medians differ
GX = torch.linspace(-1, 1, 16).reshape(8, 2)
GY = torch.tensor([0.3, -1.0, 2.0, 0.5, 1.5, -0.2, 0.0, 1.0])

class _Toy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.lin = torch.nn.Linear(2, 1)
    def forward(self, batch, reduction="mean"):
        per = (self.lin(batch["x"]).squeeze(-1) - batch["y"]) ** 2
        return (per if reduction == "none" else per.mean()), {}

class _Accel:
    "The accelerate calls update_policy makes, for a DDP model on gloo (accelerate's own needs its launcher)."
    num_processes = 2
    def autocast(self):
        from contextlib import nullcontext
        return nullcontext()
    def backward(self, loss): loss.backward()
    def clip_grad_norm_(self, params, norm): return torch.nn.utils.clip_grad_norm_(params, norm)
    def unwrap_model(self, m, keep_fp32_wrapper=True): return getattr(m, "module", m)

def _frames():
    return pd.DataFrame({"index": np.arange(8), "episode_index": 0, "frame_index": np.arange(8), "row": np.arange(8) // 4,
                         "source": ["rollout"] * 4 + ["demo"] * 4, "human": np.arange(8) >= 4, "u": Z, "z": Z})

def _step(update, condition, rows, ddp: bool, weighter=None):
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker
    from advguide.lerobot import AdvantageWeighter
    model = _Toy()
    pol = torch.nn.parallel.DistributedDataParallel(model) if ddp else model
    opt = torch.optim.SGD(model.parameters(), lr=1.0)
    meters = MetricsTracker(4, 8, 1, {k: AverageMeter(k, ":.3f") for k in ("loss", "grad_norm", "lr", "update_s")})
    w = weighter or AdvantageWeighter(_frames(), {"chunk_len": 30}, condition=condition, beta=0.5)
    update(meters, pol, {"x": GX[rows], "y": GY[rows], "index": torch.as_tensor(rows)}, opt, 0.0, _Accel(), sample_weighter=w)
    return torch.cat([p.detach().flatten() for p in model.parameters()])

class _GivenWeights:
    "A lerobot-style SampleWeighter that hands back fixed weights."
    def __init__(self, w): self.w = torch.tensor(w)
    def compute_batch_weights(self, batch): return self.w, {}
    def get_stats(self): return {}

@pytest.mark.parametrize("w", [[float("nan"), 1.0, 1.0, 1.0], [float("inf"), 0.0, 0.0, 0.0], [1.0, -1.0, 1.0, 1.0]])
def test_nan_inf_or_negative_weights_stop_training_instead_of_skipping(w):
    from advguide.lerobot import update_policy
    with pytest.raises(ValueError, match=r"sample weighter _GivenWeights: .*(not finite|negative)"):
        _step(update_policy, "weight", np.arange(4), ddp=False, weighter=_GivenWeights(w))

def _dist_worker(rank, world, port, out):
    import os
    import torch.distributed as dist
    from lerobot.scripts.lerobot_train import update_policy as stock
    from advguide.lerobot import update_policy
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    rows = np.arange(rank * 4, rank * 4 + 4)
    res = {f"{name}_{c}": _step(f, c, rows, ddp=True) for c in ("weight", "filter") for name, f in (("ours", update_policy), ("stock", stock))}
    from unittest import mock
    with mock.patch.object(dist, "all_reduce", wraps=dist.all_reduce) as reduce:     # one all-reduce of sum(w) per step
        _step(update_policy, "weight", rows, ddp=True)
    res["all_reduce_calls"] = reduce.call_count
    if rank == 0: torch.save(res, out)
    dist.barrier()
    dist.destroy_process_group()
    os._exit(0)                                   # skip finalization: gloo's threads can abort an exiting process

def test_two_process_step_is_the_global_batch_step(tmp_path):
    """Two CPU processes (torch.multiprocessing, gloo) each step a plain-DDP toy model on half the batch: our step equals one
    process on the global batch, lerobot's does not, and sum(w) is all-reduced once. Not `accelerate launch --cpu`: the step
    gets a stand-in accelerator (`_Accel`, the calls update_policy makes) because accelerate's own needs its launcher."""
    import socket
    import torch.multiprocessing as mp
    from advguide.lerobot import update_policy
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "params.pt"
    mp.spawn(_dist_worker, args=(2, port, str(out)), nprocs=2, join=True)
    got = torch.load(out)
    assert got["all_reduce_calls"] == 1
    for c in ("weight", "filter"):
        ref = _step(update_policy, c, np.arange(8), ddp=False)                          # one process, the global batch
        torch.testing.assert_close(got[f"ours_{c}"], ref, rtol=1e-5, atol=1e-6)
        assert (got[f"stock_{c}"] - ref).abs().max() > 1e-3, c                          # lerobot's local-sum step is not

# ---- advguide-train end to end: lerobot's own loop on tiny pi0.5 / SmolVLA --------------------------------------

@pytest.mark.parametrize("kind", ["pi05", "smolvla"])
def test_advguide_train_runs_lerobot_loop_and_checkpoint_reloads(example_weights, tmp_path, kind):
    """A tiny policy saved as a checkpoint folder, trained 2 steps by `advguide-train` (lerobot's train(), in-process); the
    test alone injects the offline tokenizer (pi0.5's pipeline names a Hub one) and the tiny-Gemma patch."""
    import sys
    from unittest import mock
    import lerobot.scripts.lerobot_train as lt
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from advguide.actor import load_policy, policy_processors
    from advguide.lerobot import main
    from advguide.tiny import tiny_pi05, tiny_pi05_patch, tiny_smolvla, tiny_tokenizer
    root, table, frames, w30 = example_weights
    if kind == "pi05":                                # C = 4 = the tiny chunk_size: the default mapping
        t4 = load_chunks(root, chunk_len=4)
        weights, extra = write_weights(tmp_path / "w4.parquet", weight_frames(t4, np.cos(np.arange(len(t4))), np.cos(np.arange(len(t4))),
                                                                                root), root, META), "{condition: weight, beta: 2.0}"
    else: weights, extra = w30, "{condition: filter, mapping: containing_chunk}"        # C = 30, chunk_size 4: explicit choice
    tok = tiny_tokenizer()
    pol = tiny_pi05(seed=0) if kind == "pi05" else tiny_smolvla(seed=0, path=tmp_path / "vlm")
    init = tmp_path / "init"
    pol.save_pretrained(init)
    for proc in policy_processors(pol, LeRobotDatasetMetadata("advguide/synth", root=root).stats, tokenizer=tok): proc.save_pretrained(init)
    stock = lt.make_pre_post_processors
    def with_tokenizer(*a, **k):
        k.setdefault("preprocessor_overrides", {})["tokenizer_processor"] = {"tokenizer": tok}
        return stock(*a, **k)
    out = tmp_path / "run"
    argv = ["advguide-train", f"--policy.path={init}", "--dataset.repo_id=advguide/synth", f"--dataset.root={root}", f"--output_dir={out}",
            "--steps=2", "--batch_size=4", "--num_workers=0", "--save_freq=2", "--log_freq=1", "--policy.device=cpu",
            "--wandb.enable=false", "--policy.push_to_hub=false", "--seed=0", "--sample_weighting.type=advguide",
            f"--sample_weighting.progress_path={weights}", f"--sample_weighting.extra_params={extra}"]
    import advguide.lerobot as al
    with mock.patch.object(sys, "argv", argv), mock.patch.object(lt, "make_pre_post_processors", with_tokenizer), tiny_pi05_patch(), \
         mock.patch.object(al, "update_policy", wraps=al.update_policy) as ours:           # what advguide_patches puts in lt
        main()
        assert ours.call_count == 2 and all(c.kwargs["sample_weighter"] is not None for c in ours.call_args_list)  # our step, twice
        ckpt = out / "checkpoints" / "000002" / "pretrained_model"
        back = load_policy(ckpt)                                                          # lerobot's from_pretrained
    assert back.config.type == kind
    assert any(not torch.equal(v, back.state_dict()[k]) for k, v in pol.state_dict().items())       # it trained
    sw = json.loads((ckpt / "train_config.json").read_text())["sample_weighting"]
    assert sw["type"] == "advguide" and sw["progress_path"] == str(weights)
    assert sw["extra_params"]["condition"] == ("weight" if kind == "pi05" else "filter")
    assert kind == "pi05" or sw["extra_params"]["mapping"] == "containing_chunk"
    assert lt.update_policy.__module__ == "lerobot.scripts.lerobot_train"                  # lerobot restored after the run
