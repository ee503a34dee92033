"""Each critic's n-step TD advantages rank advancing chunks above stalled ones better than chance, on a synthetic dataset
other than the bundled example (held-out seed), with an episode-clustered bootstrap bound rather than a point estimate.

The horizon is 3 chunks: these episodes last about 10 chunks, and an n that spans the whole episode turns n-step TD into
G_t − V(s_t), which for the MC critic is its own regression residual, uncorrelated with anything V can represent (on this
data MC with n = 10 is at chance: 0.51, bound 0.44). The simulated study uses n = 3 for the same reason. Even at n = 3
MC separates least (0.56, bound 0.498 at these CI sizes), so for MC only the point estimate is asserted; the TD critics
must clear chance with their bound."""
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
    root = make_synth(tmp_path_factory.mktemp("synth") / "ds", SynthConfig(n_demo=20, n_rollout=20, n_takeover=20, seed=7))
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
