"""Each critic's n-step TD advantages rank advancing chunks above stalled ones better than chance, on a synthetic dataset
other than the bundled example (held-out seed and frame rate: 15 fps, so one-second chunks of 15 frames), with an
episode-clustered bootstrap bound rather than a point estimate.

The horizon is 3 chunks: these episodes last about 10 chunks, and an n that spans the whole episode turns n-step TD into
G_t − V(s_t), which for the MC critic is its own regression residual. MC separates least reliably at n = 3 too: an MC
V that fitted its returns exactly would give n-step TD advantages of exactly zero (the returns satisfy the n-step
identity; see nbs/03_critic.ipynb), so what MC's advantages carry is how V generalises, and that varies with the data.
On five held-out datasets (seeds 7-10 at 15 fps, seed 7 at 30 fps; 150 updates) MC's separation was 0.59, 0.51, 0.60,
0.52 and 0.56, with 95% bounds 0.53, 0.46, 0.54, 0.45 and 0.50, while the TD critics' bounds were 0.59-0.82. So for MC
only the point estimate is asserted; the TD critics must clear chance with their bound. The paper finds the same: its MC
configuration is "generally closer to chance" (Sec. V-B)."""
import numpy as np
import pytest
torch = pytest.importorskip("torch")
from advguide.synth import SynthConfig, make_synth, load_synth
from advguide.embed import chunk_features, PixelEncoder
from advguide.critic import CriticConfig, METHODS, train_critic, critic_outputs
from advguide.advantage import nstep_td

def separation(adv, stalled) -> float:
    "P(advantage of an advancing chunk > that of a stalled chunk), ties counted half."
    a, s = adv[~stalled], adv[stalled]
    return float((a[:, None] > s[None]).mean() + 0.5 * (a[:, None] == s[None]).mean())

def lower_bound(adv, stalled, episode, n_boot=400, seed=0) -> float:
    "One-sided 95% lower bound of `separation`, resampling whole episodes."
    rng, eps = np.random.default_rng(seed), np.unique(episode)
    rows = {e: np.flatnonzero(episode == e) for e in eps}
    boots = []
    for _ in range(n_boot):
        idx = np.concatenate([rows[e] for e in rng.choice(eps, len(eps))])
        if stalled[idx].any() and (~stalled[idx]).any(): boots.append(separation(adv[idx], stalled[idx]))
    return float(np.percentile(boots, 5))

@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = make_synth(tmp_path_factory.mktemp("synth") / "ds", SynthConfig(n_demo=20, n_rollout=20, n_takeover=20, seed=7, fps=15))
    tab = load_synth(root)
    return tab, chunk_features(root, tab, PixelEncoder(8))

@pytest.mark.parametrize("method", METHODS)
def test_nstep_td_separates_advancing_from_stalled(data, method):
    tab, feats = data
    critic, _ = train_critic(tab, feats, CriticConfig(method, updates=150, batch_size=64, lr=1e-3, ema=0.02), device="cpu", progress=False)
    o = critic_outputs(critic)
    adv = np.asarray(nstep_td(tab.reward, tab.done, o.v, o.v_target, tab.episode, n=3), float)
    stalled = tab.stalled.to_numpy() > 0.5
    assert 0.2 < stalled.mean() < 0.8
    if method == "mc": assert separation(adv, stalled) > 0.5
    else: assert lower_bound(adv, stalled, tab.episode.to_numpy()) > 0.5, separation(adv, stalled)
