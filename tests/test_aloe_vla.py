"""ALOE with a LeRobot VLA as its sampler: tiny SmolVLA and pi0.5 on a generated dataset (offline, CPU)."""
import numpy as np
import pytest
torch = pytest.importorskip("torch")
pytest.importorskip("lerobot.policies.pi05.modeling_pi05")
import advguide.sampler as sampler_mod
from advguide.actor import policy_processors
from advguide.critic import CriticConfig, critic_outputs, load_outputs, save_outputs, train_critic
from advguide.sampler import vla_chunks, vla_sampler
from advguide.tiny import tiny_pi05, tiny_smolvla, tiny_tokenizer

BUILD = {"smolvla": tiny_smolvla, "pi05": tiny_pi05}
K = 2

@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from advguide.data import load_chunks
    from advguide.embed import chunk_features
    from advguide.synth import SynthConfig, make_synth
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    root = make_synth(tmp_path_factory.mktemp("synth") / "ds", SynthConfig(n_demo=1, n_rollout=1, n_takeover=1, seed=2))
    table = load_chunks(root)
    return table, chunk_features(root, table), LeRobotDataset("advguide/synth", root=root)

def policy(kind, ds, seed=0, chunk=32):
    "A tiny policy of `kind` with the processors of the dataset's statistics."
    pol = BUILD[kind](seed=seed, chunk=chunk)
    return pol, *policy_processors(pol, ds.meta.stats, tokenizer=tiny_tokenizer())

@pytest.fixture(scope="module")
def sampled(synth, tmp_path_factory):
    "Each kind's policy, processors, cache folder and sampler (k = 2, seed 0)."
    table, _, ds = synth
    out = {}
    for kind in BUILD:
        pol, pre, post = policy(kind, ds)
        cache = tmp_path_factory.mktemp(f"cache_{kind}")
        out[kind] = (pol, pre, post, cache, vla_sampler(pol, pre, post, ds, table, k=K, cache_dir=cache, progress=False))
    return out

@pytest.mark.parametrize("kind", BUILD)
def test_vla_chunks_are_seeded_cached_and_keyed(synth, sampled, kind, monkeypatch):
    table, feats, ds = synth
    pol, pre, post, cache, vs = sampled[kind]
    C, A = feats.actions.shape[1:]
    assert vs.chunks.shape == (len(table), K, C, A) and torch.isfinite(vs.chunks).all()
    assert vs.name.startswith(f"vla:{kind}-") and vs.by_row and pol.training
    assert not torch.allclose(vs.chunks[:, 0], vs.chunks[:, 1])               # k distinct noise draws per row
    lo, hi = np.quantile(feats.actions, [0.001, 0.999])                          # the post-processor unnormalised them
    assert vs.chunks.abs().max() < 20 * max(abs(lo), abs(hi))
    rows = [len(table) - 1, 0]                                                   # the same seed: the same chunks, any batch
    np.testing.assert_allclose(vla_chunks(pol, pre, post, [ds], table, rows, k=K, C=C), vs.chunks[rows].numpy(), atol=1e-4)
    files = sorted(cache.glob("vla-*.npy"))
    assert len(files) == 1
    def no_sampling(*a, **kw): raise AssertionError("sampled again instead of loading the cache")
    with monkeypatch.context() as m:
        m.setattr(sampler_mod, "vla_chunks", no_sampling)
        again = vla_sampler(pol, pre, post, ds, table, k=K, cache_dir=cache, progress=False)
    assert torch.equal(again.chunks, vs.chunks) and again.fingerprint == vs.fingerprint
    other_seed = vla_sampler(pol, pre, post, ds, table, k=K, seed=1, cache_dir=cache, progress=False)
    assert not torch.allclose(other_seed.chunks, vs.chunks) and other_seed.fingerprint != vs.fingerprint
    pol1, pre1, post1 = policy(kind, ds, seed=1)
    other_policy = vla_sampler(pol1, pre1, post1, ds, table, k=K, cache_dir=cache, progress=False)
    assert other_policy.name != vs.name and not torch.allclose(other_policy.chunks, vs.chunks)
    assert len(list(cache.glob("vla-*.npy"))) == 3                               # each recomputed into its own file

def test_aloe_trains_with_the_vla_and_records_it(synth, sampled, tmp_path):
    table, feats, ds = synth
    vs = sampled["smolvla"][-1]
    cfg = CriticConfig("aloe", updates=4, batch_size=16, policy_samples=K, checkpoint_every=2)
    critic, hist = train_critic(table, feats, cfg, sampler=vs, ckpt_dir=tmp_path / "ck", device="cpu", progress=False)
    assert len(hist) == 4 and all(np.isfinite(h["q_loss"]) for h in hist)
    out = critic_outputs(critic)
    assert out.attrs["sampler"] == vs.name and np.isfinite(out[["q", "v", "v_target"]].to_numpy()).all()
    back, _ = load_outputs(save_outputs(out, cfg, tmp_path / "aloe.parquet"))
    assert back.attrs["sampler"] == vs.name
    # V(s) is the mean of Q over the row's own K sampled chunks
    C, A = feats.actions.shape[1:]
    g = cfg.action_group
    with torch.no_grad():
        d = critic.data
        a = vs.chunks[:5].reshape(5 * K, C // g, g * A)
        q = critic.q(d.img[:5].repeat_interleave(K, 0), d.state[:5].repeat_interleave(K, 0), a).reshape(5, K).mean(1)
    np.testing.assert_allclose(out.v[:5], q.numpy(), rtol=1e-5, atol=1e-6)
    # a checkpoint made with one sampler is not resumed with another
    for other in (None, sampled["pi05"][-1]):
        with pytest.raises(ValueError, match="trained on other data"):
            train_critic(table, feats, cfg, sampler=other, ckpt_dir=tmp_path / "ck", device="cpu", progress=False)
    with pytest.raises(ValueError, match="policy_samples=3 .* sampled 2 chunks per row"):     # refused before any training
        train_critic(table, feats, CriticConfig("aloe", updates=1, batch_size=8, policy_samples=3), sampler=vs, device="cpu",
                     progress=False)

def test_a_policy_chunk_shorter_than_the_table_is_refused(synth):
    table, _, ds = synth
    pol, pre, post = policy("smolvla", ds, chunk=4)
    with pytest.raises(ValueError, match="chunk_size=4 is shorter than the chunk table's chunk length C=30"):
        vla_sampler(pol, pre, post, ds, table, progress=False)
