"""Tiny random SmolVLA and pi0.5 policies (lerobot's own classes, built offline): per-sample losses and PolicyEncoder."""
import subprocess, sys
import numpy as np
import pytest
torch = pytest.importorskip("torch")
pytest.importorskip("lerobot.policies.pi05.modeling_pi05")
from advguide.tiny import tiny_smolvla, tiny_pi05, tiny_batch, TINY_CAMERAS
from advguide.embed import PolicyEncoder

BUILD = {"smolvla": tiny_smolvla, "pi05": tiny_pi05}

@pytest.fixture(scope="module")
def policies():
    return {k: f(seed=0) for k, f in BUILD.items()}

def seeded_forward(policy, batch, seed=0, **kw):
    "forward under a fixed seed: the flow-matching noise and time are drawn inside it."
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return policy.forward(dict(batch), **kw)[0]

@pytest.mark.parametrize("kind", BUILD)
def test_per_sample_loss_mean_is_lerobot_mean_loss(policies, kind):
    pol = policies[kind]
    b = tiny_batch(pol, batch_size=5, seed=3)
    per, mean = seeded_forward(pol, b, reduction="none"), seeded_forward(pol, b)
    assert per.shape == (5,) and torch.isfinite(per).all() and (per > 0).all()
    assert mean.shape == () and torch.isclose(per.mean(), mean, rtol=1e-6, atol=1e-7)
    # weighted loss with all weights 1 is lerobot's own mean loss, and it back-propagates into the policy
    w = torch.ones(5)
    loss = (w * per).sum() / w.sum()
    assert torch.isclose(loss, mean, rtol=1e-6, atol=1e-7)
    loss.backward()
    assert pol.model.action_out_proj.weight.grad.abs().sum() > 0
    pol.zero_grad()

@pytest.mark.parametrize("kind", BUILD)
def test_padded_steps(policies, kind):
    "SmolVLA: mean = per-sample losses weighted by valid steps; pi0.5 ignores action_is_pad (plain mean)."
    pol = policies[kind]
    b = tiny_batch(pol, batch_size=3, seed=4)
    pad = torch.zeros(3, pol.config.chunk_size, dtype=torch.bool)
    pad[0, 1:] = True
    pad[2, 3:] = True
    b["action_is_pad"] = pad
    per, mean = seeded_forward(pol, b, reduction="none"), seeded_forward(pol, b)
    n = (~pad).sum(1).float() if kind == "smolvla" else torch.full((3,), float(pol.config.chunk_size))
    assert torch.isclose(mean, (per * n).sum() / n.sum(), rtol=1e-6, atol=1e-7)
    if kind == "pi05":
        assert torch.allclose(per, seeded_forward(pol, {k: v for k, v in b.items() if k != "action_is_pad"}, reduction="none"))

@pytest.mark.parametrize("kind", BUILD)
def test_seeded_construction(policies, kind):
    state = torch.get_rng_state()
    again, other = BUILD[kind](seed=0), BUILD[kind](seed=1)
    assert torch.equal(state, torch.get_rng_state())
    ref = policies[kind].state_dict()
    assert list(again.state_dict()) == list(ref)
    assert all(torch.equal(again.state_dict()[k], v) for k, v in ref.items())
    assert not all(torch.equal(other.state_dict()[k], v) for k, v in ref.items())
    assert list(again.config.image_features) == list(TINY_CAMERAS)

@pytest.mark.parametrize("kind", BUILD)
def test_policy_encoder(policies, kind):
    pol = policies[kind]
    enc = PolicyEncoder(pol, device="cpu", batch_size=2)
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 256, (3, 20, 28, 3), dtype=np.uint8)
    f = enc.encode(np.r_[imgs, imgs[:1]])
    assert f.shape == (4, enc.dim) and f.dtype == np.float32 and np.isfinite(f).all()
    np.testing.assert_allclose(f[0], f[3], atol=1e-5)                     # deterministic, batch-independent
    np.testing.assert_allclose(enc.encode(imgs), f[:3], atol=1e-5)
    assert np.abs(f[0] - f[1]).max() > 1e-4 and np.abs(f[1] - f[2]).max() > 1e-4
    assert enc.name.startswith(kind + "-") and enc.name == PolicyEncoder(pol, device="cpu").name
    assert pol.training                                                    # mode restored

def test_tiny_module_imports_nothing_heavy():
    code = "import sys, advguide.tiny; print(*[m in sys.modules for m in ('torch', 'lerobot', 'transformers')])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False", "False"]
