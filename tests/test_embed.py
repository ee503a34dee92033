"""Encoders behind one interface, including the SmolVLM vision tower on a tiny random checkpoint (no hub)."""
import numpy as np
import pytest
import torch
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
    class Bad(PixelEncoder):
        name = "bad"
        def encode(self, images): return np.full((len(images), 3), np.nan, np.float32)
    tab = load_synth(example_root()).iloc[:5]
    with pytest.raises(ValueError, match="NaN"): chunk_features(example_root(), tab, Bad())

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
