"""advguide.video on tiny generated video datasets (H.264 16x16, AV1 32x32): lerobot's frames, offline, with missing
files named, their episodes skipped on request, and rows found by `index` value."""
import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from advguide.data import DatasetError, load_chunks
from advguide.embed import PixelEncoder, chunk_features, chunk_frames
from advguide.segment import episode_inputs
from advguide.synth import SynthConfig, make_synth
from advguide.video import decode_frames, drop_missing_videos, video_files

CFG = dict(n_demo=1, n_rollout=1, n_takeover=1, timeout=2.0)
CAMS = [f"observation.images.{c}" for c in ("base", "left_wrist", "right_wrist")]


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    "{codec: root} of two tiny video datasets written with lerobot's writer."
    d = tmp_path_factory.mktemp("videos")
    return {"h264": make_synth(d / "h264", SynthConfig(**CFG, image_size=16), video="h264"),
            "av1": make_synth(d / "av1", SynthConfig(**CFG, image_size=32), video="av1")}


def copy(root, dst):
    shutil.copytree(root, dst)
    return dst


def lerobot_frames(root, index, camera):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    ds = LeRobotDataset("local/check", root=root)
    return np.stack([(ds[int(i)][camera].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for i in index])


@pytest.mark.parametrize("codec", ["h264", "av1"])
def test_frames_equal_lerobot_decode(videos, codec):
    root = videos[codec]
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"][CAMS[0]]["dtype"] == "video"
    n = info["total_frames"]
    idx = np.r_[np.arange(0, n, 7), n - 1, 3, 3]                   # every 7th frame, the last, a repeat, out of order
    for cam in CAMS:
        got, kept = decode_frames(root, idx, cam, batch=4)
        assert kept.all() and got.dtype == np.uint8
        np.testing.assert_array_equal(got, lerobot_frames(root, idx, cam))
    np.testing.assert_array_equal(decode_frames(root, idx, CAMS[0], backend="pyav")[0],
                                  decode_frames(root, idx, CAMS[0])[0])          # the PyAV fallback: the same frames
    allf, _ = decode_frames(root, np.arange(n), CAMS[0])            # every frame, as the actor reads them
    np.testing.assert_array_equal(allf[idx[:-2]], decode_frames(root, idx[:-2], CAMS[0])[0])


def test_features_and_inputs_need_no_lerobot_dataset(videos, monkeypatch):
    from lerobot.datasets import lerobot_dataset
    def refuse(*a, **k): raise AssertionError("LeRobotDataset was opened")
    monkeypatch.setattr(lerobot_dataset.LeRobotDataset, "__init__", refuse)
    root = videos["h264"]
    tab = load_chunks(root, chunk_len=30, empty_takeover="keep")
    f = chunk_features(root, tab, PixelEncoder(4))
    assert f.images.shape == (len(tab), 3, 48) and np.isfinite(f.images).all()
    want = PixelEncoder(4).encode(chunk_frames(root, tab["index"].to_numpy(), CAMS[1]))
    np.testing.assert_array_equal(f.images[:, 1], want)
    inp = episode_inputs(root, tab, n_frames=2)
    assert len(inp) == 3 and inp[0].frames["base"][0][1].shape == (16, 16, 3)


def test_missing_video_is_named_and_can_be_skipped(videos, tmp_path):
    root = copy(videos["h264"], tmp_path / "gap")
    tab = load_chunks(root, chunk_len=30, empty_takeover="keep")
    gone = video_files(root, [CAMS[2]]).path.iloc[0]
    gone.unlink()
    for call in (lambda: chunk_features(root, tab), lambda: chunk_frames(root, tab["index"].to_numpy(), CAMS[2]),
                 lambda: episode_inputs(root, tab)):
        with pytest.raises(DatasetError, match=r"right_wrist/chunk-000/file-000\.mp4 \(episodes \[0, 1, 2\]\)"): call()
    said = []
    part, kept = decode_frames(root, tab["index"].to_numpy(), CAMS[2], skip_missing=True, log=said.append)
    assert len(part) == 0 and not kept.any() and "skipping 3 episode(s)" in said[0]
    assert len(drop_missing_videos(root, tab, log=said.append)) == 0
    f = chunk_features(root, tab, PixelEncoder(2), cameras=CAMS[:2])     # the other cameras are all there
    assert f.images.shape[:2] == (len(tab), 2)
    assert episode_inputs(root, tab, skip_missing=True, log=said.append) == []


def test_missing_one_episode_skips_only_it(tmp_path):
    root = make_synth(tmp_path / "ds", SynthConfig(**CFG, image_size=16), video="h264")
    eps = pq.read_table(next((root / "meta" / "episodes").rglob("*.parquet")))
    # move episode 2 of the base camera into a file of its own that does not exist: one episode loses its video
    col = f"videos/{CAMS[0]}/file_index"
    fi = eps.column(col).to_numpy().copy()
    fi[2] = 7
    eps = eps.set_column(eps.schema.get_field_index(col), col, pa.array(fi))
    pq.write_table(eps, next((root / "meta" / "episodes").rglob("*.parquet")))
    tab = load_chunks(root, chunk_len=30, empty_takeover="keep")
    with pytest.raises(DatasetError, match=r"file-007\.mp4 \(episodes \[2\]\)"): chunk_features(root, tab)
    said = []
    kept = drop_missing_videos(root, tab, log=said.append)
    assert set(kept.episode) == {0, 1} and "skipping 1 episode(s)" in said[0]
    assert (kept.next_row.to_numpy()[kept.next_row.to_numpy() >= 0] < len(kept)).all()
    f = chunk_features(root, kept, PixelEncoder(2))
    assert len(f) == len(kept)


def test_videos_in_another_folder_are_the_missing_file_error(videos, tmp_path):
    root = copy(videos["h264"], tmp_path / "moved")
    (root / "videos").rename(root / "my_videos")
    want = r"3 video file\(s\) missing: .*moved/videos/observation\.images\.base/chunk-000/file-000\.mp4.*my_videos/.* is there"
    with pytest.raises(DatasetError, match=want):
        chunk_features(root, load_chunks(root, chunk_len=30, empty_takeover="keep"))


def shift_index(root, by: int):
    "Add `by` to the `index` column of the data files and to meta/episodes' dataset_from/to_index."
    for f in (root / "data").rglob("*.parquet"):
        t = pq.read_table(f)
        t = t.set_column(t.schema.get_field_index("index"), "index", pc.add(t.column("index"), by))
        pq.write_table(t, f)
    for f in (root / "meta" / "episodes").rglob("*.parquet"):
        t = pq.read_table(f)
        for c in ("dataset_from_index", "dataset_to_index"):
            t = t.set_column(t.schema.get_field_index(c), c, pc.add(t.column(c), by))
        pq.write_table(t, f)


@pytest.mark.parametrize("codec", ["h264", "images"])
def test_shifted_index_reads_the_same_rows(videos, tmp_path, codec):
    src = videos["h264"] if codec == "h264" else make_synth(tmp_path / "img", SynthConfig(**CFG, image_size=16))
    root = copy(src, tmp_path / "shifted")
    shift_index(root, 1000)
    a, b = load_chunks(src, chunk_len=30, empty_takeover="keep"), load_chunks(root, chunk_len=30, empty_takeover="keep")
    assert (b["index"] - a["index"] == 1000).all()
    fa, fb = chunk_features(src, a, PixelEncoder(4)), chunk_features(root, b, PixelEncoder(4))
    for k in ("images", "state", "actions", "mask"): np.testing.assert_array_equal(getattr(fa, k), getattr(fb, k))
    ia, ib = episode_inputs(src, a, n_frames=2), episode_inputs(root, b, n_frames=2)
    assert [i.state_summary for i in ia] == [i.state_summary for i in ib]
    np.testing.assert_array_equal(ia[2].frames["base"][1][1], ib[2].frames["base"][1][1])


def test_an_offset_after_the_table_never_misaligns(videos, tmp_path):
    root = copy(videos["h264"], tmp_path / "later")
    tab = load_chunks(root, chunk_len=30, empty_takeover="keep")
    shift_index(root, 1)                                   # the dataset changes under a table built before
    with pytest.raises(DatasetError, match="changed since the chunk table was built"):
        chunk_features(root, tab, PixelEncoder(2))
    tab.attrs["datasets"] = None                           # a table without its fingerprint record: still never misaligned
    with pytest.raises(DatasetError, match="frame index 0 not found"): chunk_features(root, tab, PixelEncoder(2))


@pytest.mark.parametrize("backend", ["torchcodec", "pyav"])
def test_frames_off_their_timestamps_are_refused(videos, tmp_path, backend):
    "A frame that decodes away from the time the data asks for is refused, as lerobot's decoder refuses it."
    root = copy(videos["h264"], tmp_path / "late")
    f = next((root / "data").rglob("*.parquet"))
    t = pq.read_table(f)
    late = pc.add(t.column("timestamp"), pa.scalar(0.01, t.schema.field("timestamp").type))   # a third of a frame late
    pq.write_table(t.set_column(t.schema.get_field_index("timestamp"), "timestamp", late), f)
    index = pq.read_table(f, columns=["index"]).column("index").to_numpy()[:5]
    with pytest.raises(DatasetError, match=r"decodes at .* s \(more than 0.0001 s away\)"):
        decode_frames(root, index, CAMS[0], backend=backend)
    frames, kept = decode_frames(root, index, CAMS[0], backend=backend, tolerance_s=0.02)     # a looser tolerance, asked for
    assert kept.all() and len(frames) == 5
