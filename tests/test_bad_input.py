"""Bad inputs and faults, one row each: a public function called on one bad input, the named error it must raise and a
phrase of the message (which names the argument, column, row or file, and the fix).

Each area of the package has its own section of `CASES` below; a row is `case(id, fn, error, phrase)` where `fn(ctx)`
makes the bad call. `ctx` gives every row a fresh folder (`ctx.tmp()`), the bundled example dataset (`ctx.example`) and
a per-module memo (`ctx.memo(key, make)`) for inputs several rows share. Faults that need more than one call (a kill,
then a resume) are tests of their own below the table."""
import re
from pathlib import Path

import pytest

from advguide.data import DatasetError, example_root

CASES = []


def case(id: str, fn, err: type, phrase: str):
    "Add a row: `fn(ctx)` must raise `err` whose message contains `phrase` (a literal string, not a pattern)."
    CASES.append(pytest.param(fn, err, phrase, id=id))


class Ctx:
    "Shared inputs of the table's rows."
    def __init__(self, factory):
        self.factory, self.example, self._memo = factory, example_root(), {}

    def tmp(self, name: str = "case") -> Path:
        "A fresh empty folder."
        return self.factory.mktemp(name)

    def memo(self, key: str, make):
        "`make()` once per test module under `key`."
        if key not in self._memo: self._memo[key] = make()
        return self._memo[key]


# ---- data: datasets, labels, keys, frame rates (advguide.data) -----------------------------------------------------


# ---- end data ------------------------------------------------------------------------------------------------------


# ---- video and features (advguide.video, advguide.embed) -----------------------------------------------------------


# ---- end video and features ----------------------------------------------------------------------------------------


# ---- training: critics, actors, the loop, weights (advguide.critic, actor, loop, weights) --------------------------

def _chain():
    "A tiny chain-MDP table and its features (advguide.critic.chain_dataset)."
    from advguide.critic import chain_dataset
    return chain_dataset(12)


def _critic_cfg(**kw):
    from advguide.critic import CriticConfig
    return CriticConfig(**{**dict(method="iql", arch="mlp", action_group=1, hidden=8, n_layers=1, batch_size=8, updates=4,
                                  checkpoint_every=2), **kw})


def _train_critic(ctx, table=None, feats=None, ckpt_dir=None, **kw):
    from advguide.critic import train_critic
    tab, f = ctx.memo("training.chain", _chain)
    return train_critic(tab if table is None else table, f if feats is None else feats, _critic_cfg(**kw), ckpt_dir=ckpt_dir,
                        device="cpu", progress=False)


def _critic_then(ctx, second, **kw):
    "Train a critic with checkpoints in a fresh folder, then make the bad call `second(ckpt_dir)`."
    ck = ctx.tmp("critic_ck")
    _train_critic(ctx, ckpt_dir=ck, **kw)
    return second(ck)


def _corrupt(ck, name: str, cut: int | None = None):
    "Truncate checkpoint `name` in `ck` to `cut` bytes (None: replace it by garbage)."
    f = ck / name
    f.write_bytes(f.read_bytes()[:cut] if cut is not None else b"\x00garbage")


def _other_chain(ctx):
    tab, f = ctx.memo("training.chain", _chain)
    return tab.assign(reward=tab.reward * 0.5), f


def _toy(ctx, **kw):
    from advguide.actor import toy_mixture
    return ctx.memo("training.toy", lambda: toy_mixture(32, chunk=2, seed=0))


def _actor_cfg(**kw):
    from advguide.actor import ActorConfig
    return ActorConfig(**{**dict(hidden=8, n_layers=1, batch_size=8, updates=4, warmup=1, checkpoint_every=2, use_images=False), **kw})


def _actor_then(ctx, second):
    "Train an actor with checkpoints in a fresh folder, then make the bad call `second(ckpt_dir)`."
    from advguide.actor import train_actor
    ck = ctx.tmp("actor_ck")
    train_actor(_toy(ctx), _actor_cfg(), ckpt_dir=ck, device="cpu", progress=False)
    return second(ck)


def _train_actor(data, ck, **kw):
    from advguide.actor import train_actor
    return train_actor(data, _actor_cfg(**kw), ckpt_dir=ck, device="cpu", progress=False)


def _torch(*a):
    import torch
    return torch.tensor(a, dtype=torch.float32)


def _no_cam_dims(ctx):
    "Chain features whose state is 1-D: not (N, state_dim)."
    import dataclasses
    tab, f = ctx.memo("training.chain", _chain)
    return dataclasses.replace(f, state=f.state[:, 0])


case("critic-batch-size-0", lambda ctx: _critic_cfg(batch_size=0), ValueError, "batch_size must be >= 1, got 0")
case("critic-updates-negative", lambda ctx: _critic_cfg(updates=-5), ValueError, "updates must be >= 1, got -5")
case("critic-checkpoint-every-0", lambda ctx: _critic_cfg(checkpoint_every=0), ValueError, "checkpoint_every must be >= 1, got 0")
case("critic-lr-string", lambda ctx: _critic_cfg(lr="3e-4"), ValueError, "lr must be float, got '3e-4' (str)")
case("critic-hidden-object", lambda ctx: _critic_cfg(hidden=object()), ValueError, "hidden must be int, got <object object")
case("critic-gamma-nan", lambda ctx: _critic_cfg(gamma=float("nan")), ValueError, "gamma must be a finite number, got nan")
def _into_next_episode(ctx):
    "The chain table with row 0's next_row pointing at the first chunk of episode 1."
    tab = ctx.memo("training.chain", _chain)[0]
    first = int((tab.episode == 1).to_numpy().argmax())
    return tab.assign(next_row=tab.next_row.where(tab.index != 0, first))


case("critic-next-row-other-episode", lambda ctx: _train_critic(ctx, table=_into_next_episode(ctx)),
     DatasetError, "next_row at row 0 points to row")
case("critic-next-row-out-of-range",
     lambda ctx: _train_critic(ctx, table=ctx.memo("training.chain", _chain)[0].assign(next_row=lambda t: t.next_row.where(t.index != 1, 10**6))),
     DatasetError, "next_row at row 1 is 1000000: not a row of the chunk table")
case("critic-table-lacks-done", lambda ctx: _train_critic(ctx, table=ctx.memo("training.chain", _chain)[0].drop(columns="done")),
     DatasetError, "the chunk table lacks the columns ['done']")
case("critic-state-not-2d", lambda ctx: _train_critic(ctx, feats=_no_cam_dims(ctx)), ValueError, "features.state must be (N, state_dim)")
case("critic-checkpoint-other-data", lambda ctx: _critic_then(ctx, lambda ck: _train_critic(ctx, *_other_chain(ctx), ckpt_dir=ck)),
     ValueError, "checkpoint was trained on other data (data fingerprint ")
case("critic-resume-past-updates", lambda ctx: _critic_then(ctx, lambda ck: _train_critic(ctx, ckpt_dir=ck, updates=2), updates=4),
     ValueError, "checkpoint has 4 updates done, past this run's updates=2")
case("critic-checkpoint-truncated", lambda ctx: _critic_then(ctx, lambda ck: (_corrupt(ck, "critic.pt", 200), _train_critic(ctx, ckpt_dir=ck))),
     ValueError, "critic.pt: checkpoint cannot be read, it is truncated or corrupt")
case("critic-checkpoint-garbage", lambda ctx: _critic_then(ctx, lambda ck: (_corrupt(ck, "critic.pt"), _train_critic(ctx, ckpt_dir=ck))),
     ValueError, "to start fresh")
case("critic-outputs-batch-size-0", lambda ctx: __import__("advguide.critic").critic.critic_outputs(_train_critic(ctx)[0], batch_size=0),
     ValueError, "batch_size must be an integer >= 1, got 0")
case("actor-batch-size-0", lambda ctx: _actor_cfg(batch_size=0), ValueError, "batch_size must be >= 1, got 0")
case("actor-beta-nan", lambda ctx: _actor_cfg(beta=float("nan")), ValueError, "beta must be a finite number, got nan")
case("actor-clip-inf", lambda ctx: _actor_cfg(clip=float("inf")), ValueError, "clip must be a finite number, got inf")
case("actor-updates-string", lambda ctx: _actor_cfg(updates="20"), ValueError, "updates must be int, got '20' (str)")
case("actor-human-flags", lambda ctx: __import__("advguide.actor").actor.ActorData([[0.0]] * 3, [[[0.0]]] * 3, human=[0, 2, -1]),
     ValueError, "human must be boolean (0/1), got 2 at row 1")
case("actor-checkpoint-other-data",
     lambda ctx: _actor_then(ctx, lambda ck: _train_actor(__import__("advguide.actor").actor.toy_mixture(32, chunk=2, seed=1), ck)),
     ValueError, "checkpoint was trained on other data")
case("actor-checkpoint-other-updates", lambda ctx: _actor_then(ctx, lambda ck: _train_actor(_toy(ctx), ck, updates=2)),
     ValueError, "(updates: 4 in the checkpoint, 2 now)")
case("actor-checkpoint-truncated", lambda ctx: _actor_then(ctx, lambda ck: (_corrupt(ck, "actor.pt", 300), _train_actor(_toy(ctx), ck))),
     ValueError, "actor.pt: checkpoint cannot be read, it is truncated or corrupt")
case("weights-beta-nan", lambda ctx: __import__("advguide.weights").weights.advantage_weights([0.0, 1.0], beta=float("nan")),
     ValueError, "beta must be a finite number, got nan")
case("weights-clip-inf-torch", lambda ctx: __import__("advguide.weights").weights.advantage_weights(_torch(0, 1), clip=float("inf")),
     ValueError, "clip must be >= 0 and finite, got inf")
case("weights-z-nan-torch", lambda ctx: __import__("advguide.weights").weights.advantage_weights(_torch(0, float("nan"))),
     ValueError, "z has NaN or inf at row 1")
case("weights-filter-z-inf-torch", lambda ctx: __import__("advguide.weights").weights.filter_weights(_torch(0, 1, float("inf"))),
     ValueError, "z has NaN or inf at row 2")
case("weights-w-negative-torch", lambda ctx: __import__("advguide.weights").weights.weighted_loss(_torch(1, 1, 1), _torch(1, -1, 1)),
     ValueError, "w has a negative weight at row 1")
case("weights-w-nan-torch", lambda ctx: __import__("advguide.weights").weights.weighted_loss(_torch(1, 1), _torch(1, float("nan"))),
     ValueError, "w has NaN or inf at row 1")
case("weights-human-flags-torch", lambda ctx: __import__("advguide.weights").weights.dagger_weights(_torch(0, 2, -1)),
     ValueError, "human must be boolean (0/1), got 2.0 at row 1")
case("loop-stop-at-negative", lambda ctx: __import__("advguide.loop").loop.train_loop(lambda step: {}, _critic_cfg(), {}, _generator(), stop_at=-1),
     ValueError, "stop_at must be an integer >= 0 or None, got -1")


def _generator():
    import torch
    return torch.Generator()


KILL_SCRIPT = """
import sys, torch
torch.set_num_threads(int(sys.argv[2]))
from advguide.critic import chain_dataset
from advguide.critic import CriticConfig, train_critic
tab, feats = chain_dataset(40)
cfg = CriticConfig("iql", arch="mlp", action_group=1, hidden=16, n_layers=1, batch_size=32, updates=400, checkpoint_every=1)
train_critic(tab, feats, cfg, ckpt_dir=sys.argv[1], device="cpu", progress=False)
"""


def test_training_kill_during_critic_checkpoints_resumes_exactly(tmp_path):
    "SIGKILL a critic run that checkpoints every update (most kills land mid-write), rerun: the result is the uninterrupted one."
    import os, signal, subprocess, sys, time
    import torch
    from advguide.critic import CriticConfig, chain_dataset, train_critic
    ck, script = tmp_path / "ck", tmp_path / "run.py"
    script.write_text(KILL_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1]), "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, str(script), str(ck), str(torch.get_num_threads())], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not (ck / "critic.pt").is_file() and p.poll() is None and time.time() < deadline: time.sleep(0.005)
    time.sleep(0.02)                                                       # a few more updates and writes
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert p.returncode == -signal.SIGKILL, p.stderr.read().decode()[-2000:]
    (ck / ".critic.pt.killedwrite.pt").write_bytes(b"half a checkpoint")   # what a write killed half-way leaves
    step = torch.load(ck / "critic.pt", weights_only=False)["step"]
    assert 0 < step < 400, step                                            # killed mid-run
    tab, feats = chain_dataset(40)
    cfg = CriticConfig("iql", arch="mlp", action_group=1, hidden=16, n_layers=1, batch_size=32, updates=400, checkpoint_every=400)
    full, h_full = train_critic(tab, feats, cfg, device="cpu", progress=False)
    res, h_res = train_critic(tab, feats, cfg, ckpt_dir=ck, device="cpu", progress=False)   # the cadence may change
    assert h_res == h_full
    for k, v in full.state_dict().items(): assert torch.equal(v, res.state_dict()[k]), k
    assert sorted(f.name for f in ck.iterdir()) == ["critic.pt"]           # orphans removed


# ---- end training --------------------------------------------------------------------------------------------------


# ---- analysis: segments, diagnostics, calibration, trials, VLM client, study ---------------------------------------


# ---- end analysis --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ctx(tmp_path_factory):
    return Ctx(tmp_path_factory)


def test_table_is_large_enough():
    assert len(CASES) >= 60, f"the issue asks for at least 60 distinct bad inputs, the table has {len(CASES)}"


@pytest.mark.parametrize("fn,err,phrase", CASES)
def test_bad_input(fn, err, phrase, ctx):
    with pytest.raises(err, match=re.escape(phrase)):
        fn(ctx)


def test_dataset_error_is_a_value_error():
    assert issubclass(DatasetError, ValueError)
