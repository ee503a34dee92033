"""Encoders behind one interface, including the SmolVLM vision tower on a tiny random checkpoint (no hub)."""
import numpy as np
from pathlib import Path
import pytest
import torch
from advguide.data import DatasetError
from advguide.embed import SmolVLMEncoder, PixelEncoder, chunk_features
from advguide.tiny import make_tiny_smolvlm

def test_smolvlm_encoder_on_tiny_checkpoint(tmp_path):
    path = make_tiny_smolvlm(tmp_path / "smolvlm", seed=0)
    enc = SmolVLMEncoder(str(path), device="cpu", batch_size=2)
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 255, (3, 20, 20, 3), dtype=np.uint8)
    f = enc.encode(np.r_[imgs, imgs[:1]])
    assert f.shape == (4, enc.dim) and np.isfinite(f).all()
    np.testing.assert_allclose(f[0], f[3], atol=1e-5)            # deterministic, batch-independent
    assert np.abs(f[0] - f[1]).max() > 1e-4                       # different images, different embeddings
    half = SmolVLMEncoder(str(path), device="cpu", batch_size=2, dtype=torch.float16)   # float16 weights, as on a GPU by default
    assert half.model.dtype == torch.float16 and half.name == enc.name + "-float16"
    fh = half.encode(imgs)
    assert fh.dtype == np.float32 and np.isfinite(fh).all() and np.abs(fh - f[:3]).max() > 0
    np.testing.assert_allclose(fh, f[:3], atol=0.05 * np.abs(f).max())

def test_chunk_features_rejects_nan_embeddings(tmp_path):
    from advguide.data import example_root
    from advguide.synth import load_synth
    class Bad:
        name, dim = "bad", 3
        def encode(self, images): return np.full((len(images), 3), np.nan, np.float32)
    tab = load_synth(example_root()).iloc[:5]
    with pytest.raises(ValueError, match="NaN"): chunk_features(example_root(), tab, Bad())
    class Wide(Bad):
        def encode(self, images): return np.zeros((len(images), 4), np.float32)
    with pytest.raises(ValueError, match=r"encoder 'bad' gave embeddings of shape \(5, 4\) for 5 images; its .dim says 3"):
        chunk_features(example_root(), tab, Wide())

def test_chunk_frames_match_lerobot_decoding():
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from advguide.data import example_root
    from advguide.embed import chunk_frames
    ds = LeRobotDataset("advguide/example", root=example_root())
    idx = np.array([0, 95, 31, 1200])
    got = chunk_frames(example_root(), idx, "observation.images.left_wrist")
    for g, i in zip(got, idx):
        ref = (ds[int(i)]["observation.images.left_wrist"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        np.testing.assert_array_equal(g, ref)


def _copy_example(tmp_path):
    import shutil
    from advguide.data import example_root
    return Path(shutil.copytree(example_root(), tmp_path / "ds"))


def test_cache_follows_the_data_not_the_metadata(tmp_path):
    "Overwrite an image column of a data parquet: the cached embeddings are recomputed, not returned stale."
    import pyarrow.parquet as pq
    from advguide.synth import load_synth
    root = _copy_example(tmp_path)
    tab = load_synth(root)
    cache = tmp_path / "cache"
    before = chunk_features(root, tab, PixelEncoder(4), cache_dir=cache)
    f = next((root / "data").rglob("*.parquet"))
    t = pq.read_table(f)
    base, wrist = "observation.images.base", "observation.images.right_wrist"
    pq.write_table(t.set_column(t.schema.get_field_index(base), base, t.column(wrist)), f)   # same metadata, other images
    with pytest.raises(DatasetError, match="changed since the chunk table was built"):     # the old table is refused
        chunk_features(root, tab, PixelEncoder(4), cache_dir=cache)
    tab = load_synth(root)                                          # the table of the changed data
    after = chunk_features(root, tab, PixelEncoder(4), cache_dir=cache)
    assert not np.array_equal(after.images[:, 0], before.images[:, 0])
    np.testing.assert_array_equal(after.images, chunk_features(root, tab, PixelEncoder(4)).images)
    np.testing.assert_array_equal(after.images[:, 0], before.images[:, 2])
    assert len(list(cache.glob("*.npy"))) == 6                     # another key: the first entries are not overwritten


def test_community_key_names_and_no_cameras(tmp_path):
    "state/actions picked when they are the only fit; cameras=[] gives zero camera features and a critic still trains."
    import json
    import pyarrow.parquet as pq
    from advguide.critic import CriticConfig, train_critic
    from advguide.data import example_root
    from advguide.synth import load_synth
    root = _copy_example(tmp_path)
    f = next((root / "data").rglob("*.parquet"))
    t = pq.read_table(f)
    pq.write_table(t.rename_columns([{"observation.state": "state", "action": "actions"}.get(c, c) for c in t.column_names]), f)
    p = root / "meta" / "info.json"
    info = json.loads(p.read_text())
    info["features"] = {{"observation.state": "state", "action": "actions"}.get(k, k): v for k, v in info["features"].items()}
    p.write_text(json.dumps(info))
    tab = load_synth(root)
    got = chunk_features(root, tab, cameras=[])
    ref = chunk_features(example_root(), load_synth(example_root()), cameras=[])
    assert got.images.shape == (len(tab), 0, 192) and got.cameras == []
    np.testing.assert_array_equal(got.state, ref.state)
    np.testing.assert_array_equal(got.actions, ref.actions)
    critic, _ = train_critic(tab, got, CriticConfig("mc", updates=3, batch_size=16), device="cpu", progress=False)
    assert critic is not None
