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
    return load_chunks(root, chunk_len=30, **kw)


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
    r, t, cameras=[])))(*(lambda r: (r, _table(r)))(_example_copy(ctx)))), DatasetError, "frame index 0 not found")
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
