"""advantage / calibrate / weights / eta_squared against plain, obviously-correct loops, plus property tests."""
import re
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, assume, strategies as st
from advguide.advantage import nstep_td, mc_returns, q_minus_v
from advguide.calibrate import Calibrator, value_bins
from advguide.weights import advantage_weights, filter_weights, dagger_weights, weighted_loss, effective_sample_size
from advguide.diagnostics import eta_squared
from advguide.bootstrap import bootstrap_mean
from scipy import stats

# ---------- references: loops written straight from the equations ----------

def ref_nstep(r, d, v, vt, ep, n, gamma):
    "Eq. 3 term by term; an episode that runs out before a terminal bootstraps from its last state."
    N, out = len(r), np.zeros(len(r))
    for t in range(N):
        e = t
        while e + 1 < N and ep[e + 1] == ep[t]: e += 1            # last row of t's episode
        if t + n > e and not d[t:e + 1].any():                    # truncated within the horizon
            h = e - t
            out[t] = sum(gamma ** j * r[t + j] for j in range(h)) + gamma ** h * vt[e] - v[t]
            continue
        R, m = 0.0, 1.0
        for j in range(n):
            if j > 0: m *= 1 - d[t + j - 1]
            if m == 0: break
            R += gamma ** j * m * r[t + j]
        m_n = m * (1 - d[t + n - 1]) if m else 0.0
        out[t] = R + (gamma ** n * m_n * vt[t + n] if m_n else 0.0) - v[t]
    return out

def ref_mc(r, d, ep, gamma):
    N, G = len(r), np.zeros(len(r))
    for t in range(N - 1, -1, -1):
        cont = t + 1 < N and ep[t + 1] == ep[t] and not d[t]
        G[t] = r[t] + (gamma * G[t + 1] if cont else 0.0)
    return G

def ref_calibrate(u, src, key, rule, bins, min_count, floor):
    z = np.empty(len(u))
    for s in np.unique(src):
        m = src == s
        mu_s, sd_s = u[m].mean(), u[m].std()
        if rule == "raw":
            z[m] = u[m]
            continue
        b = np.zeros(len(u), int) if rule == "global" else np.minimum((np.clip(key, 0, 1) * bins).astype(int), bins - 1)
        for k in np.unique(b[m]):
            mk = m & (b == k)
            mu, sd = (u[mk].mean(), u[mk].std()) if mk.sum() >= min_count else (mu_s, sd_s)
            z[mk] = (u[mk] - mu) / max(sd, floor * sd_s)
    return z

def ref_eta(z, g):
    keep = g >= 0
    z, g = z[keep], g[keep]
    m = z.mean()
    return sum((g == k).sum() * (z[g == k].mean() - m) ** 2 for k in np.unique(g)) / ((z - m) ** 2).sum()

# ---------- random tables with the awkward cases ----------

@st.composite
def tables(draw, max_eps=6):
    lens = draw(st.lists(st.integers(1, 14), min_size=1, max_size=max_eps))
    N = sum(lens)
    ep = np.repeat(np.arange(len(lens)), lens)
    last = np.r_[ep[1:] != ep[:-1], True]
    d = np.zeros(N, int)
    ends = draw(st.lists(st.booleans(), min_size=len(lens), max_size=len(lens)))       # episodes with/without done
    d[last] = np.array(ends, int)
    extra = draw(st.lists(st.integers(0, N - 1), max_size=2))                          # mid-episode / consecutive terminals
    d[extra] = 1
    dense = draw(st.booleans())
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 31)))
    r = rng.normal(size=N) if dense else (d * rng.integers(0, 2, N)).astype(float)
    return r, d, rng.normal(size=N), rng.normal(size=N), ep

@settings(max_examples=150, deadline=None)
@given(tables(), st.integers(1, 12), st.sampled_from([0.5, 0.96, 1.0]))
def test_nstep_td_matches_loop(tab, n, gamma):
    r, d, v, vt, ep = tab
    np.testing.assert_allclose(nstep_td(r, d, v, vt, ep, n=n, gamma=gamma), ref_nstep(r, d, v, vt, ep, n, gamma), rtol=1e-12, atol=1e-12)

@settings(max_examples=100, deadline=None)
@given(tables(), st.sampled_from([0.5, 0.96]))
def test_mc_returns_matches_loop(tab, gamma):
    r, d, _, _, ep = tab
    np.testing.assert_allclose(mc_returns(r, d, ep, gamma), ref_mc(r, d, ep, gamma), rtol=1e-12, atol=1e-12)

def test_single_row_and_short_episodes():
    r, d, ep = np.array([1.0, 0, 0]), np.array([1, 0, 1]), np.array([0, 1, 1])
    v = np.array([.2, .3, .4])
    np.testing.assert_allclose(nstep_td(r, d, v, v, ep, n=10), [1 - .2, 0 + .96 * 0 - .3, -.4])
    np.testing.assert_allclose(mc_returns(r, d, ep), [1, 0, 0])

def test_never_reads_across_episodes():
    rng = np.random.default_rng(1)
    ep = np.repeat([0, 1], [5, 5])
    d = np.r_[np.zeros(4), 1, np.zeros(4), 1].astype(int)
    r = d.astype(float)
    v = rng.normal(size=10)
    v2 = v.copy()
    v2[5:] += 100          # change only episode 1's values
    np.testing.assert_array_equal(nstep_td(r, d, v, v, ep)[:5], nstep_td(r, d, v2, v2, ep)[:5])

def test_unsorted_and_bad_inputs():
    z = np.zeros(3)
    with pytest.raises(ValueError, match="not sorted"): nstep_td(z, z, z, z, np.array([1, 0, 0]))
    with pytest.raises(ValueError, match="not sorted"): mc_returns(z, z, np.array([1, 1, 0]))
    with pytest.raises(ValueError, match="v_target has 2 rows"): nstep_td(z, z, z, z[:2], z)
    with pytest.raises(ValueError, match="q has NaN"): q_minus_v(np.array([np.nan]), np.zeros(1))

def test_torch_inputs_match_numpy():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    ep = np.repeat(np.arange(4), 6)
    d = np.r_[ep[1:] != ep[:-1], True].astype(int)
    r, v, vt = d * 1.0, rng.random(24), rng.random(24)
    out = nstep_td(*(torch.tensor(a) for a in (r, d, v, vt, ep)))
    assert isinstance(out, torch.Tensor)
    np.testing.assert_allclose(out.numpy(), nstep_td(r, d, v, vt, ep))

# ---------- calibration ----------

@st.composite
def advantages(draw):
    n = draw(st.integers(40, 400))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 31)))
    src = rng.choice(np.array(["demo", "rollout", "takeover"]), n)
    key = rng.random(n) ** draw(st.sampled_from([0.3, 1.0, 3.0]))
    u = rng.normal(size=n) * (1 + 3 * key) + 2 * key
    return u, src, key

@settings(max_examples=60, deadline=None)
@given(advantages(), st.sampled_from(["raw", "global", "temporal", "value"]), st.integers(1, 9), st.sampled_from([1, 10, 32]))
def test_calibrator_matches_loop(a, rule, bins, min_count):
    u, src, key = a
    got = Calibrator(rule, bins=bins, min_count=min_count).fit_transform(u, src, key)
    np.testing.assert_allclose(got, ref_calibrate(u, src, key, rule, bins, min_count, 0.1), rtol=1e-10, atol=1e-10)

@settings(max_examples=60, deadline=None)
@given(advantages(), st.sampled_from(["global", "temporal", "value"]), st.floats(0.1, 50), st.floats(-20, 20))
def test_calibration_is_affine_invariant(a, rule, scale, shift):
    u, src, key = a
    z1 = Calibrator(rule).fit_transform(u, src, key)
    z2 = Calibrator(rule).fit_transform(scale * u + shift, src, key)
    np.testing.assert_allclose(z1, z2, rtol=1e-7, atol=1e-7)

@settings(max_examples=60, deadline=None)
@given(advantages(), st.sampled_from(["global", "temporal", "value"]))
def test_large_groups_are_standardized(a, rule):
    u, src, key = a
    cal = Calibrator(rule, bins=3, floor=0.0).fit(u, src, key)
    z = cal.transform(u, src, key)
    b = np.zeros(len(u), int) if rule == "global" else value_bins(key, 3)
    for s in np.unique(src):
        for k in np.unique(b[src == s]):
            m = (src == s) & (b == k)
            if m.sum() >= 32 and u[m].std() > 1e-9:
                assert abs(z[m].mean()) < 1e-9 and abs(z[m].std() - 1) < 1e-9

def test_group_of_exactly_min_count_uses_own_stats():
    u = np.r_[np.arange(32.0), np.arange(31.0) * 5]
    key = np.r_[np.zeros(32), np.ones(31)]
    cal = Calibrator("value", bins=2, min_count=32).fit(u, np.array(["demo"] * 63), key)
    assert cal.stats.fallback.tolist() == [False, True]
    z = cal.transform(u, np.array(["demo"] * 63), key)
    assert abs(z[:32].mean()) < 1e-12 and abs(z[:32].std() - 1) < 1e-12

# ---------- eta squared ----------

@settings(max_examples=80, deadline=None)
@given(st.integers(5, 300), st.integers(1, 6), st.integers(0, 2 ** 31), st.floats(0.1, 100), st.floats(-50, 50))
def test_eta_squared_loop_bounds_and_affine_invariance(n, k, seed, a, b):
    rng = np.random.default_rng(seed)
    g = rng.integers(-1, k, n)
    z = rng.normal(g * 0.5, 1)
    assume((g >= 0).sum() >= 2 and z[g >= 0].std() > 1e-6)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        e = eta_squared(z, g)
        assert 0 <= e <= 1 + 1e-12
        np.testing.assert_allclose(e, ref_eta(z, g), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(eta_squared(a * z + b, g), e, rtol=1e-7, atol=1e-9)

def test_eta_squared_against_statsmodels_anova():
    smf = pytest.importorskip("statsmodels.formula.api")
    from statsmodels.stats.anova import anova_lm
    rng = np.random.default_rng(3)
    g = rng.integers(0, 6, 5000)
    z = rng.standard_t(3, 5000) + 0.2 * g
    aov = anova_lm(smf.ols("z ~ C(g)", data=pd.DataFrame({"z": z, "g": g})).fit())
    assert abs(eta_squared(z, g) - aov.sum_sq.iloc[0] / aov.sum_sq.sum()) < 1e-9

# ---------- weights ----------

@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=200), st.floats(0.01, 5), st.floats(0, 5), st.floats(0, 1))
def test_weight_properties(z, beta, c, q):
    z = np.array(z)
    w = advantage_weights(z, beta, c)
    assert (w > 0).all() and (w <= np.exp(c) * (1 + 1e-12)).all() and (w >= np.exp(-c) * (1 - 1e-12)).all()
    f = filter_weights(z, q)
    assert set(np.unique(f)) <= {0.0, 1.0}
    thr = np.quantile(z, q)
    assert f.sum() == (z > thr).sum() <= int(np.ceil((1 - q) * len(z))) + 1
    if len(np.unique(z)) == len(z): assert f.sum() >= int(np.floor((1 - q) * len(z))) - 1

def test_weighted_loss_and_ess_match_definitions():
    rng = np.random.default_rng(0)
    l = rng.random(50)
    w = rng.random(50)
    assert abs(weighted_loss(l, w) - sum(wi * li for wi, li in zip(w, l)) / sum(w)) < 1e-12
    assert abs(effective_sample_size(w) - w.sum() ** 2 / (w ** 2).sum()) < 1e-12
    assert dagger_weights(np.array([1, 0])).tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match="w has NaN"): weighted_loss(l, np.r_[w[:49], np.nan])

@pytest.mark.parametrize("fn,args,phrase", [
    (advantage_weights, ([0.0, np.nan, 1.0],), "z has NaN or inf at row 1"),
    (filter_weights, ([0.0, 1.0, -np.inf],), "z has NaN or inf at row 2"),
    (lambda z: advantage_weights(z, beta=float("nan")), ([0.0, 1.0],), "beta must be a finite number"),
    (lambda z: advantage_weights(z, clip=float("inf")), ([0.0, 1.0],), "clip must be >= 0 and finite"),
    (dagger_weights, ([0.0, 2.0, -1.0],), "human must be boolean (0/1), got 2.0 at row 1"),
    (dagger_weights, ([1.0, np.nan],), "human has NaN or inf at row 1"),
    (weighted_loss, ([1.0, 1.0, 1.0], [1.0, -1.0, 1.0]), "w has a negative weight at row 1"),
    (weighted_loss, ([1.0, 1.0, 1.0], [1.0, np.nan, 1.0]), "w has NaN or inf at row 1"),
])
def test_torch_weights_refuse_what_numpy_refuses(fn, args, phrase):
    torch = pytest.importorskip("torch")
    for conv in (np.array, lambda a: torch.tensor(a, dtype=torch.float32)):
        with pytest.raises(ValueError, match=re.escape(phrase)): fn(*map(conv, args))

def test_weights_import_without_torch():
    import subprocess, sys
    code = "import sys, advguide.weights; assert 'torch' not in sys.modules, 'advguide.weights imported torch'"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]

# ---------- bootstrap: singleton strata and strata within clusters (issue 18) ----------

def _scipy_strata_bca(parts, const, n_boot=20000):
    "scipy's BCa of the mean of stratum means, strata `parts` (each >= 2 units) plus constant stratum means `const`."
    G = len(parts) + len(const)
    f = lambda *a, axis=-1: (sum(v.mean(axis) for v in a) + sum(const)) / G
    return stats.bootstrap(tuple(parts), f, method="BCa", n_resamples=n_boot, random_state=1, vectorized=True).confidence_interval

def test_stratified_bca_matches_scipy_with_unequal_strata():
    rng = np.random.default_rng(0)
    x1, x2, x3 = rng.exponential(1, 8), rng.exponential(1, 25), rng.exponential(2, 60)
    c = bootstrap_mean(np.r_[x1, x2, x3], 20000, strata=np.repeat([0, 1, 2], [8, 25, 60]), seed=1)
    ref = _scipy_strata_bca([x1, x2, x3], [])
    assert c.bca == pytest.approx((ref.low, ref.high), abs=0.02)

def test_singleton_stratum_gets_no_jackknife_term():
    # issue 18: the singleton's leave-one-out gave it a jackknife value and a spurious acceleration: BCa
    # [2.270, 2.953] against scipy's [2.244, 2.853] (scipy refuses a 1-unit sample; here it enters as a constant)
    rng = np.random.default_rng(0)
    x1, x2 = rng.exponential(1, 15), rng.exponential(1, 25)
    with pytest.warns(UserWarning, match="stratum 2.0 holds a single unit"):
        c = bootstrap_mean(np.r_[x1, x2, 5.0], 20000, strata=np.r_[np.zeros(15), np.ones(25), 2], seed=1)
    ref = _scipy_strata_bca([x1, x2], [5.0])
    assert c.stat == pytest.approx((x1.mean() + x2.mean() + 5) / 3)
    assert c.bca == pytest.approx((ref.low, ref.high), abs=0.02)
