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
from advguide.data import frame_vectors, load_chunks  # the data section's functions


def _data_ds(ctx, key="ds", fps=30, state_dim=3, cols=("intervention",), human=True):
    "A small frames-only dataset (written once per key): a demo, a rollout and a takeover of 20 frames each."
    def make():
        import numpy as np
        import pandas as pd
        from advguide.synth import write_frames
        n = 20
        fr = {"episode_index": np.repeat([0, 1, 2], n), "frame_index": np.tile(np.arange(n), 3),
              "source": np.repeat([0, 1, 2], n), "success": np.repeat([True, False, True], n)}
        flag = np.r_[np.zeros(2 * n + 5), np.ones(10 if human else 0), np.zeros(5 if human else 15)]
        for c in cols: fr[c] = flag.astype(bool if c == "intervention" else np.float32)
        return write_frames(ctx.tmp(key), pd.DataFrame(fr), fps=fps, state_dim=state_dim)
    return ctx.memo(f"data:{key}", make)


def _data_edited(ctx, edit, key):
    "A fresh copy of the small dataset with `edit(root)` applied."
    import shutil
    root = ctx.tmp(key) / "ds"
    shutil.copytree(_data_ds(ctx), root)
    edit(root)
    return root


def _data_cut(path):
    "Truncate a file to half its bytes."
    b = path.read_bytes()
    path.write_bytes(b[:len(b) // 2])


def _data_info(root, **changes):
    import json
    f = root / "meta" / "info.json"
    f.write_text(json.dumps({**json.loads(f.read_text()), **changes}))


def _data_parquet(root, sub):
    return next((root / sub).glob("**/*.parquet"))


def _data_load(**kw):
    return lambda ctx: load_chunks(_data_ds(ctx), **kw)


case("data-info-truncated", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_cut(r / "meta" / "info.json"), "info_cut")), DatasetError, "info.json: not valid JSON")
case("data-info-v21", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_info(r, codebase_version="v2.1"), "v21")), DatasetError,
    "python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id local/ds --root")
case("data-info-no-fps", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_info(r, fps="thirty"), "nofps")), DatasetError, "no valid 'fps' entry ('thirty')")
case("data-parquet-truncated", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_cut(_data_parquet(r, "data")), "data_cut")), DatasetError, "cannot be read as parquet")
case("data-episodes-parquet-truncated", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_cut(_data_parquet(r, "meta/episodes")), "eps_cut")), DatasetError, "cannot be read as parquet")
case("data-human-col-misspelled", _data_load(human_col="intervnetion"), DatasetError,
     "missing column 'intervnetion' (human_col) (close: intervention)")
case("data-both-human-cols", lambda ctx: load_chunks(
    _data_ds(ctx, "both", cols=("intervention", "complementary_info.is_intervention"))), DatasetError,
    "name the one that marks human-executed frames with human_col=...")
case("data-takeover-without-human", lambda ctx: load_chunks(_data_ds(ctx, "nohuman", human=False)),
     DatasetError, "none of its 1 takeover episode(s) ([2]) has a human-executed frame in 'intervention'")
case("data-takeover-strict", _data_load(empty_takeover="refuse", episodes=__import__("pandas").DataFrame(
    {"episode_index": [0, 1, 2], "source": ["demo", "takeover", "takeover"]})), DatasetError,
    "1 takeover episode(s) ([1]) have no human-executed frame in 'intervention'")
case("data-empty-takeover-unknown", _data_load(empty_takeover="ignore"), ValueError, "empty_takeover must be one of")
case("data-success-col-next-done", _data_load(success_col="next.done"), DatasetError, "next.done marks where an episode ends")
case("data-success-col-missing", _data_load(success_col="sucess"), DatasetError, "missing column 'sucess' (success_col) (close: success")
case("data-source-col-missing", _data_load(source_col="src"), DatasetError, "missing column 'src' (source_col)")
case("data-subtask-col-missing", _data_load(subtask_col="stage"), DatasetError, "missing column 'stage' (subtask_col)")
case("data-extra-col-missing", _data_load(extra={"stalled": "mean"}), DatasetError, "missing column 'stalled' (asked for in extra=)")
case("data-fps-mismatch", lambda ctx: load_chunks([_data_ds(ctx), _data_ds(ctx, "fps12", fps=12)]),
     DatasetError, "(30 fps) and")
case("data-state-shape-mismatch", lambda ctx: load_chunks(
    [_data_ds(ctx), _data_ds(ctx, "d26", state_dim=26)]), DatasetError, "different state shapes")
case("data-chunk-s-not-whole", lambda ctx: load_chunks(_data_ds(ctx, "fps12", fps=12), chunk_s=0.3),
     DatasetError, "is 3.6 frames, not a whole number")
case("data-chunk-len-and-chunk-s", _data_load(chunk_len=30, chunk_s=1.0), ValueError, "not both")
case("data-chunk-s-zero", _data_load(chunk_s=0), ValueError, "chunk_s must be a number of seconds > 0")
case("data-chunk-s-string", _data_load(chunk_s="1s"), ValueError, "chunk_s must be a number of seconds > 0, got '1s'")
case("data-chunk-len-string", _data_load(chunk_len="30"), ValueError, "chunk_len must be an integer >= 1 (frames), got '30'")
case("data-partial-unknown", _data_load(partial="trim"), ValueError, "partial must be 'keep' or 'drop', got 'trim'")
case("data-human-rule-unknown", _data_load(human_rule="most"), ValueError, "human_rule must be one of")
case("data-success-string", _data_load(success="yes"), ValueError, "success must be True or False")
case("data-source-list-length", _data_load(source=["demo", "rollout"]), ValueError, "source: 2 values for 1 datasets")
case("data-extra-aggregation", _data_load(extra={"intervention": "median"}), ValueError, "extra['intervention']: unknown aggregation")
case("data-state-key-missing", _data_load(state_key="obs.state"), DatasetError, "no feature 'obs.state' (state_key)")
case("data-index-not-in-dataset", lambda ctx: frame_vectors(_data_ds(ctx), ["action"], index=[10_000]),
     DatasetError, "no frame with index 10000 (its index runs 0..59)")
case("data-episode-csv-ragged", lambda ctx: load_chunks(_data_ds(ctx), episodes=(
    lambda p: (p.write_text("episode_index,source\n0,demo\n1,demo,x,y\n"), p)[1])(ctx.tmp("csv") / "labels.csv")),
    DatasetError, "cannot be read as CSV")

# ---- end data ------------------------------------------------------------------------------------------------------


# ---- video and features (advguide.video, advguide.embed) -----------------------------------------------------------
import numpy as np  # this section's arrays


def _video_ds(ctx):
    "A tiny H.264 dataset (3 episodes, 16x16), written once; rows that change it work on a copy (`_video_copy`)."
    from advguide.synth import SynthConfig, make_synth
    cfg = SynthConfig(n_demo=1, n_rollout=1, n_takeover=1, timeout=2.0)
    return ctx.memo("video-h264", lambda: make_synth(ctx.tmp("video") / "ds", cfg, video="h264"))


def _video_copy(ctx, change=None):
    "A copy of `_video_ds` with `change(root)` applied."
    import shutil
    root = shutil.copytree(_video_ds(ctx), ctx.tmp("videocopy") / "ds")
    if change is not None: change(Path(root))
    return Path(root)


def _example_copy(ctx, change=None):
    import shutil
    root = Path(shutil.copytree(ctx.example, ctx.tmp("excopy") / "ds"))
    if change is not None: change(root)
    return root


def _table(root, **kw):
    from advguide.data import load_chunks
    return load_chunks(root, chunk_len=30, **{"empty_takeover": "keep", **kw})     # synthetic takeovers may need no operator


def _rm_video(root, cam="observation.images.base"):
    from advguide.video import video_files
    video_files(root, [cam]).path.iloc[0].unlink()


def _edit_info(root, fn):
    import json
    p = root / "meta" / "info.json"
    info = json.loads(p.read_text())
    fn(info)
    p.write_text(json.dumps(info))


def _drop_episode_video_columns(root):
    import pyarrow.parquet as pq
    for f in (root / "meta" / "episodes").rglob("*.parquet"):
        t = pq.read_table(f)
        pq.write_table(t.drop_columns([c for c in t.column_names if c.startswith("videos/observation.images.base/")]), f)


def _shift_index(root, by=1):
    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    for f in (root / "data").rglob("*.parquet"):
        t = pq.read_table(f)
        pq.write_table(t.set_column(t.schema.get_field_index("index"), "index", pc.add(t.column("index"), by)), f)


def _ambiguous_state(info):
    f = info["features"]
    f["joint_state"] = dict(f["observation.state"])
    f["ee_state"] = f.pop("observation.state")


def _with_attrs(table, **attrs):
    t = table.copy()
    t.attrs = {**table.attrs, **attrs}
    return t


def _vf(ctx, fn):
    from advguide import embed, segment, video
    return fn(video, embed, segment)


BASE = "observation.images.base"
case("video-missing-file", lambda ctx: _vf(ctx, lambda v, e, s: e.chunk_frames(
    _video_copy(ctx, _rm_video), np.array([0, 40]), BASE)), DatasetError, "base/chunk-000/file-000.mp4 (episodes [0, 1, 2])")
case("video-missing-file-features", lambda ctx: _vf(ctx, lambda v, e, s: (lambda r: e.chunk_features(r, _table(r)))(
    _video_copy(ctx, _rm_video))), DatasetError, "or pass skip_missing=True")
case("video-missing-file-episode-inputs", lambda ctx: _vf(ctx, lambda v, e, s: (lambda r: s.episode_inputs(r, _table(r)))(
    _video_copy(ctx, _rm_video))), DatasetError, "1 video file(s) missing")
case("video-another-folder", lambda ctx: _vf(ctx, lambda v, e, s: v.decode_frames(
    _video_copy(ctx, lambda r: (r / "videos").rename(r / "cams")), np.array([0]), BASE)), DatasetError,
    "is there: info.json's video_path is 'videos/")
case("video-damaged-file", lambda ctx: _vf(ctx, lambda v, e, s: v.decode_frames(_video_copy(
    ctx, lambda r: v.video_files(r, [BASE]).path.iloc[0].write_bytes(b"\0" * 999)), np.array([0]), BASE)),
    DatasetError, "the file is damaged or truncated")
case("video-not-a-video-feature", lambda ctx: _vf(ctx, lambda v, e, s: v.video_files(_video_ds(ctx), ["observation.state"])),
     DatasetError, "'observation.state' is not a video feature")
case("video-unknown-index", lambda ctx: _vf(ctx, lambda v, e, s: v.decode_frames(_video_ds(ctx), np.array([10**6]), BASE)),
     DatasetError, "frame index 1000000 not found")
case("video-bad-backend", lambda ctx: _vf(ctx, lambda v, e, s: v.decode_frames(_video_ds(ctx), np.array([0]), BASE,
                                                                              backend="ffmpeg")), ValueError, "backend must be")
case("video-episodes-lack-video-columns", lambda ctx: _vf(ctx, lambda v, e, s: v.decode_frames(
    _video_copy(ctx, _drop_episode_video_columns), np.array([0]), BASE)), DatasetError, "meta/episodes lacks 'videos/")
case("video-no-video-path", lambda ctx: _vf(ctx, lambda v, e, s: v.video_files(
    _video_copy(ctx, lambda r: _edit_info(r, lambda i: i.update(video_path=None))))), DatasetError, "no 'video_path'")
case("features-unknown-camera", lambda ctx: _vf(ctx, lambda v, e, s: e.chunk_features(
    ctx.example, _table(ctx.example), cameras=["observation.images.top"])), DatasetError, "no camera 'observation.images.top'")
case("features-table-of-two-roots", lambda ctx: _vf(ctx, lambda v, e, s: e.chunk_features(
    ctx.example, _table([ctx.example, ctx.example]))), DatasetError, "are not the chunk table's datasets")
case("features-table-of-another-dataset", lambda ctx: _vf(ctx, lambda v, e, s: e.chunk_features(
    _video_ds(ctx), _table(ctx.example))), DatasetError, "pass chunk_features the roots given to load_chunks")
case("features-dataset-changed", lambda ctx: _vf(ctx, lambda v, e, s: e.chunk_features(ctx.example, _with_attrs(
    _table(ctx.example), datasets=[{"root": str(ctx.example), "fingerprint": "0" * 16}]))), DatasetError,
    "changed since the chunk table was built (fingerprint 0000000000000000")
case("features-dataset-column-too-large", lambda ctx: _vf(ctx, lambda v, e, s: e.chunk_features(ctx.example, _with_attrs(
    _table([ctx.example, ctx.example]), roots=None))), DatasetError, "'dataset' column does not fit 1 root(s)")
case("features-index-shifted-after-table", lambda ctx: _vf(ctx, lambda v, e, s: (lambda r, t: (_shift_index(r), e.chunk_features(
    r, _with_attrs(t, datasets=None), cameras=[])))(*(lambda r: (r, _table(r)))(_example_copy(ctx)))), DatasetError,
    "frame index 0 not found")                                      # no fingerprint record (a hand-made table): still caught
case("features-ambiguous-state", lambda ctx: _vf(ctx, lambda v, e, s: (lambda r: e.chunk_features(r, _table(r), cameras=[]))(
    _example_copy(ctx, lambda r: _edit_info(r, _ambiguous_state)))), DatasetError, "several float vectors could be the state")
case("features-misspelled-state-key", lambda ctx: _vf(ctx, lambda v, e, s: e.chunk_features(
    ctx.example, _table(ctx.example), cameras=[], state_key="observation.stat")), DatasetError, "(state_key) (close: observation.state")
case("synth-unknown-video-codec", lambda ctx: __import__("advguide.synth", fromlist=["x"]).make_synth(
    ctx.tmp() / "ds", video="vp9"), ValueError, "video must be None or one of")


def test_video_kill_while_caching_embeddings(tmp_path):
    "SIGKILL a process while it writes an embedding cache file; the rerun cleans the orphan and gives the right result."
    import os, signal, subprocess, sys, textwrap
    from advguide.embed import PixelEncoder, chunk_features
    from advguide.synth import load_synth
    cache = tmp_path / "cache"
    script = textwrap.dedent(f"""
        import time, numpy as np
        from advguide.data import example_root
        from advguide.embed import PixelEncoder, chunk_features
        from advguide.synth import load_synth
        def stuck(f, arr, *a, **k):
            f.write(b"\\x93NUMPY half a file")
            f.flush()
            print("writing", flush=True)
            time.sleep(120)
        np.save = stuck
        chunk_features(example_root(), load_synth(example_root()).iloc[:40], PixelEncoder(2), cache_dir={str(cache)!r})
    """)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env=env, text=True)
    try:
        while "writing" not in (line := p.stdout.readline()): assert line, "the writer ended before writing"
    finally:
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    assert len(list(cache.glob(".*.npy"))) == 1 and not list(cache.glob("[!.]*.npy"))   # the orphan of the killed write
    tab = load_synth(example_root()).iloc[:40]
    got = chunk_features(example_root(), tab, PixelEncoder(2), cache_dir=cache)
    np.testing.assert_array_equal(got.images, chunk_features(example_root(), tab, PixelEncoder(2)).images)
    assert not list(cache.glob(".*.npy")) and len(list(cache.glob("*.npy"))) == 3


def test_video_corrupt_cache_file_is_rebuilt(tmp_path, caplog):
    "A truncated embedding cache file is rebuilt with a log line, never an error or a wrong array."
    from advguide.embed import PixelEncoder, chunk_features
    from advguide.synth import load_synth
    tab = load_synth(example_root()).iloc[:40]
    want = chunk_features(example_root(), tab, PixelEncoder(2), cache_dir=tmp_path).images
    for f in sorted(tmp_path.glob("*.npy")): f.write_bytes(f.read_bytes()[:70])
    with caplog.at_level("WARNING", logger="advguide.embed"):
        np.testing.assert_array_equal(chunk_features(example_root(), tab, PixelEncoder(2), cache_dir=tmp_path).images, want)
    assert sum("rebuilding it" in r.getMessage() for r in caplog.records) == 3
    np.testing.assert_array_equal(chunk_features(example_root(), tab, PixelEncoder(2), cache_dir=tmp_path).images, want)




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
def _outputs_file(ctx, content: bytes) -> Path:
    f = ctx.tmp("outputs") / "iql.parquet"
    f.write_bytes(content)
    return f


case("critic-outputs-file-truncated", lambda ctx: __import__("advguide.critic").critic.load_outputs(
    _outputs_file(ctx, b"PAR1\x00\x01")), ValueError, "not a readable critic outputs file")
case("critic-outputs-file-without-config", lambda ctx: __import__("advguide.critic").critic.load_outputs(
    _plain_parquet(ctx)), ValueError, "has no critic configuration")


def _plain_parquet(ctx) -> Path:
    import pandas as pd
    f = ctx.tmp("outputs") / "plain.parquet"
    pd.DataFrame({"q": [0.0], "v": [0.0], "v_target": [0.0]}).to_parquet(f)
    return f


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
import json as _json
import numpy as _np
import pandas as _pd


def _tab(**kw):
    "A chunk table with one takeover after two policy chunks."
    return _pd.DataFrame({"episode": [0] * 6, "t": range(6), "source": "takeover", "human": [0, 0, 1, 1, 0, 0]}).astype(
        {"human": bool}).assign(**kw)


def _segs(**kw):
    "Two segments (stalled, advancing) of two episodes over 10 rows."
    return _pd.DataFrame({"episode": [0, 1], "subtask": [0, 0], "status": ["stalled", "advancing"], "row_start": [0, 5],
                          "row_end": [4, 9]}).assign(**kw)


def _r_prog(**kw):
    from advguide.diagnostics import r_prog
    boot = {k: kw.pop(k) for k in ("n_boot",) if k in kw}
    return r_prog(_np.zeros(10), _segs(**kw), _np.zeros((2, 2)), **boot)


def _cal_file(ctx, **edit):
    "A saved calibrator (2 sources x 2 bins) with fields replaced."
    from advguide.calibrate import Calibrator
    def make():
        p = ctx.tmp("cal") / "cal.json"
        Calibrator("value", bins=2, min_count=1).fit(_np.arange(12.), _np.array(["a", "b"] * 6), _np.linspace(0, 1, 12)).save(p)
        return p
    saved = ctx.memo("calibrator", make)
    q = ctx.tmp("edited") / "edited.json"
    q.write_text(_json.dumps({**_json.loads(saved.read_text()), **edit}))
    return q


def _trials_csv(ctx, cut: int | None = None, text: str | None = None):
    "A trial-record CSV, cut `cut` characters short, or with `text` as its whole content."
    q = ctx.tmp("trials") / "trials.csv"
    df = _pd.DataFrame({"task": "T", "condition": "Weight", "trial": [1, 2], "completed": [1, 2], "n_subtasks": 2,
                        "success": [False, True], "termination": ["timeout", "success"]})
    q.write_text(text if text is not None else df.to_csv(index=False)[:-cut] if cut else df.to_csv(index=False))
    return q


def _vlm(**cfg):
    from advguide.segment import VLMSegmenter, VLMConfig
    return VLMSegmenter("pack", ["grasp"], VLMConfig(model="m", max_attempts=1, backoff=0, **cfg))


def _episode():
    from advguide.segment import EpisodeInput
    return EpisodeInput(0, 4, True, {"base": [(0, _np.zeros((4, 4, 3), _np.uint8))]}, "")


def _refused_key(status):
    import os
    from conftest import ChatEndpoint
    os.environ["ADVGUIDE_BAD_INPUT_KEY"] = "sk-bad-input-SECRET-42"
    srv = ChatEndpoint(lambda body: (status, "key sk-bad-input-SECRET-42 is not valid"))
    try: return _vlm(base_url=srv.url, api_key_env="ADVGUIDE_BAD_INPUT_KEY").segment([_episode()] * 2)
    finally: srv.close()


def _stage_key(stage):
    from advguide.study import stage_key, tiny_study
    return stage_key(tiny_study(), stage)


case("r_prog-row-end-before-start", lambda ctx: _r_prog(row_start=[4, 9], row_end=[0, 5]), ValueError, "segment 0 ends before it starts")
case("r_prog-negative-row-start", lambda ctx: _r_prog(row_start=[-3, 5]), ValueError, "row_start -3 of segment 0 is negative")
case("r_prog-status-wrong-case", lambda ctx: _r_prog(status=["Stalled", "advancing"]), ValueError, "unknown status 'Stalled'")
case("r_prog-fractional-row", lambda ctx: _r_prog(row_end=[4.5, 9]), ValueError, "row_end 4.5 of segment 0 is not a whole row number")
case("r_prog-row-past-adv", lambda ctx: _r_prog(row_end=[4, 12]), ValueError, "adv has 10 rows but segments reach row 12")
case("r_prog-n-boot-zero", lambda ctx: _r_prog(n_boot=0), ValueError, "n_boot must be a whole number >= 1")
case("r_int-reverse-time-order", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    _np.arange(6.), _tab(t=range(6)[::-1])), ValueError, "rows are not in time order within episode 0")
case("r_int-episodes-interleaved", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    _np.arange(6.), _tab(episode=[0, 0, 1, 1, 0, 0], t=[0, 1, 0, 1, 2, 3])), ValueError, "rows of episode 0 are not contiguous")
case("r_int-n-boot-string", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    _np.arange(6.), _tab(), n_boot="1000"), ValueError, "n_boot must be a whole number >= 1 (bootstrap resamples), got '1000'")
case("r_int-adv-strings", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    ["a"] * 6, _tab()), ValueError, "adv must be numeric")
case("eta-squared-empty", lambda ctx: __import__("advguide.diagnostics").diagnostics.eta_squared([], []), ValueError,
     "eta_squared: z is empty")
case("r_int-policy-unknown", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    _np.arange(6.), _tab(), policy="majority"), ValueError, "policy must be 'auto', 'clean' or 'label'")
case("r_int-clean-without-human-frac", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    _np.arange(6.), _tab(), policy="clean"), ValueError, "needs the per-chunk column 'human_frac'")
case("eta-squared-ci-one-episode", lambda ctx: __import__("advguide.diagnostics").diagnostics.eta_squared_ci(
    _np.arange(4.), _np.array([0, 0, 1, 1]), _np.zeros(4)), ValueError, "the episode bootstrap needs at least 2")
case("success-glm-few-clusters", lambda ctx: (lambda tr: tr.success_glm(tr.simulate_trials({"DAgger": .8, "Weight": .9}),
    cluster="block"))(__import__("advguide.trials").trials), ValueError, "'block' gives 4 clusters; cluster-robust SEs need at least 10")
case("check-boot-level-out-of-range", lambda ctx: __import__("advguide.diagnostics").diagnostics.check_boot(100, level=95),
     ValueError, "level must be in (0, 1), got 95")
case("calibrator-scale-zero", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    _cal_file(ctx, scale=[0, 1, 1, 1])), ValueError, "edited.json: field 'scale' must hold 4 finite numbers > 0")
case("calibrator-scale-negative", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    _cal_file(ctx, scale=[-1, -1, -1, -1])), ValueError, "field 'scale' must hold 4 finite numbers > 0")
case("calibrator-scale-short", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    _cal_file(ctx, scale=[1.0])), ValueError, "field 'scale' must hold 4 finite numbers > 0 (one per source and bin), got [1.0]")
case("calibrator-loc-null", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    _cal_file(ctx, loc=None)), ValueError, "field 'loc' must hold 4 finite numbers (one per source and bin), got None")
case("calibrator-file-truncated", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    (lambda q: (q.write_text(q.read_text()[:50]), q)[1])(_cal_file(ctx))), ValueError, "not a readable calibrator JSON file")
case("calibrator-missing-field", lambda ctx: __import__("advguide.calibrate").calibrate.from_dict(
    {"format": "advguide.Calibrator/1", "rule": "value"}), ValueError, "missing field(s) ['bins'")
case("trials-csv-cut-mid-row", lambda ctx: __import__("advguide.trials").trials.load_trials(_trials_csv(ctx, cut=12)),
     ValueError, "trials.csv: the file is cut mid-row")
case("trials-csv-empty", lambda ctx: __import__("advguide.trials").trials.load_trials(_trials_csv(ctx, text="")),
     ValueError, "trials.csv: the file is empty (no header, no rows)")
case("trials-csv-header-only", lambda ctx: __import__("advguide.trials").trials.load_trials(_trials_csv(ctx, text="task,trial\n")),
     ValueError, "trials.csv: the file has a header but no records")
case("trials-csv-bad-value-names-file", lambda ctx: __import__("advguide.trials").trials.load_trials(
    _trials_csv(ctx, text="task,condition,trial,success\nT,Nope,1,True\n"), success_only=True), ValueError,
     "trials.csv: condition: unknown value 'Nope'")
case("trial-table-n-boot-zero", lambda ctx: __import__("advguide.trials").trials.trial_table(
    __import__("advguide.trials").trials.load_trials(_trials_csv(ctx)), n_boot=0), ValueError, "n_boot must be a whole number >= 1")
case("vlm-base-url-without-scheme", lambda ctx: _vlm(base_url="127.0.0.1:8000/v1").segment_episode(_episode()), ValueError,
     "VLMConfig.base_url '127.0.0.1:8000/v1' is not an http(s) URL: give it with its scheme")
case("vlm-http-401-stops-the-run", lambda ctx: _refused_key(401), ValueError, "refused the request with HTTP 401")
case("vlm-http-403-stops-the-run", lambda ctx: _refused_key(403), ValueError, "check the key in $ADVGUIDE_BAD_INPUT_KEY")
case("study-stage-key-without-data", lambda ctx: _stage_key("critics"), ValueError, "'critics' reads the datasets")


# ---- end analysis --------------------------------------------------------------------------------------------------


# ---- commands: advguide construct (advguide.cli) -------------------------------------------------------------------
def _construct(ctx, *args):
    from advguide.cli import main
    return main(["construct", *args, f"--output_dir={ctx.tmp('cli')}"])


def _other_fps(ctx) -> Path:
    "A copy of the example dataset that says it runs at 15 fps (lerobot refuses to merge it with the example)."
    import json, shutil
    def make():
        root = ctx.tmp("fps15") / "ds"
        shutil.copytree(ctx.example, root)
        info = json.loads((root / "meta" / "info.json").read_text())
        (root / "meta" / "info.json").write_text(json.dumps({**info, "fps": 15}))
        return root
    return ctx.memo("fps15", make)


case("cli-no-datasets", lambda ctx: _construct(ctx), ValueError, "--datasets: no dataset given")
case("cli-unknown-flag", lambda ctx: _construct(ctx, "--chunk_lenght=3"), ValueError, "unrecognized arguments: --chunk_lenght=3")
case("cli-misspelled-dataset-field", lambda ctx: _construct(ctx, "--datasets=[{root: a, sorce: demo}]"), ValueError,
     "The fields `sorce` are not valid for DatasetSpec")
case("cli-bad-source-label", lambda ctx: _construct(ctx, "--datasets=[{root: a, source: demos}]"), ValueError,
     "--datasets[0].source='demos': expected one of ['demo', 'rollout', 'takeover']")
case("cli-unknown-critic", lambda ctx: _construct(ctx, "--datasets=[{root: a}]", "--compare_critics=[ppo]"), ValueError,
     "--compare_critics='ppo': expected one of")
case("cli-bad-critic-setting", lambda ctx: _construct(ctx, "--datasets=[{root: a}]", "--critic.gamma=2"), ValueError,
     "gamma must be in [0, 1]")
case("cli-dataset-listed-twice", lambda ctx: _construct(ctx, "--datasets=[{root: a}, {root: ./a}]"), ValueError,
     "a dataset is listed twice")
case("cli-missing-dataset", lambda ctx: _construct(ctx, "--datasets=[{root: /nowhere/ds, source: demo}]"), DatasetError,
     "/nowhere/ds: not a LeRobot dataset")
case("cli-merge-other-fps", lambda ctx: _construct(ctx, f"--datasets=[{{root: {ctx.example}}}, {{root: {_other_fps(ctx)}}}]"),
     DatasetError, "lerobot cannot merge them")
case("cli-unknown-command", lambda ctx: __import__("advguide.cli").cli.main(["constrcut"]), ValueError,
     "unknown command 'constrcut'")


# ---- end commands --------------------------------------------------------------------------------------------------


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
