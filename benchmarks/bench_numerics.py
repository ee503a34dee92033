"""Speed of the numeric core at 10 M rows, each next to a baseline run in the same process:

- n-step TD (n=10) vs a plain Python loop (timed on 100 k rows, extrapolated) and vs one pass over the inputs;
- Calibrator fit+transform (Value rule, 3 sources) vs a straightforward pandas groupby().transform implementation;
- eta squared vs statsmodels ols + anova_lm (same value to 1e-9).

    python benchmarks/bench_numerics.py [--rows 10000000] [--anova-rows 1000000]
"""
import argparse, time
import numpy as np
import pandas as pd
from advguide.advantage import nstep_td
from advguide.calibrate import Calibrator
from advguide.diagnostics import eta_squared
from timing import best_of as best


def table(n, seed=0):
    "A chunk-table-like set of columns: episodes of 50-300 chunks, terminal rewards on 60% of episodes."
    rng = np.random.default_rng(seed)
    L = rng.integers(50, 300, n // 100)
    L = L[np.cumsum(L) <= n]
    L = np.r_[L, n - L.sum()] if n > L.sum() else L
    ep = np.repeat(np.arange(len(L)), L)
    done = np.r_[ep[1:] != ep[:-1], True].astype(np.int8)
    r = (done.astype(bool) & (rng.random(len(L)) < .6)[ep]).astype(np.float64)
    src = pd.Categorical.from_codes(rng.choice(3, len(L), p=[.8, .1, .1])[ep], ["demo", "rollout", "takeover"])
    return dict(r=r, d=done, v=rng.random(n), vt=rng.random(n), ep=ep, src=src, sub=rng.integers(0, 5, n))

def loop_nstep(r, d, v, vt, ep, n=10, gamma=0.96):
    "The obvious per-row loop (episode ends found in one backward pass)."
    N = len(r)
    end = [0] * N
    e = N - 1
    for t in range(N - 1, -1, -1):
        if t < N - 1 and ep[t + 1] != ep[t]: e = t
        end[t] = e
    out = [0.0] * N
    for t in range(N):
        R, m, e, h = 0.0, 1.0, end[t], 0
        for j in range(n):
            if t + j > e: break
            R += gamma ** j * m * r[t + j]
            m *= 1 - d[t + j]
            h = j + 1
            if m == 0: break
        out[t] = R + (gamma ** h * vt[t + h] if m and t + h <= e else 0.0) - v[t]
    return out

def pandas_value_calibration(u, src, vt, bins=8, min_count=32, floor=0.1):
    "The Value rule written with pandas groupby().transform."
    df = pd.DataFrame({"u": u, "s": src, "b": np.minimum((np.clip(vt, 0, 1) * bins).astype(int), bins - 1)})
    gs = df.groupby("s", observed=True)["u"]
    mu_s, sd_s = gs.transform("mean"), gs.transform(lambda x: x.std(ddof=0))
    gb = df.groupby(["s", "b"], observed=True)["u"]
    n, mu, sd = gb.transform("size"), gb.transform("mean"), gb.transform(lambda x: x.std(ddof=0))
    small = n < min_count
    return ((df.u - mu.where(~small, mu_s)) / np.maximum(sd.where(~small, sd_s), floor * sd_s)).to_numpy()

def main(rows, anova_rows):
    T = table(rows)
    print(f"rows: {rows:,}")
    # n-step TD
    t_ours, adv = best(lambda: nstep_td(T["r"], T["d"], T["v"], T["vt"], T["ep"]))
    t_pass, _ = best(lambda: [a.sum() for a in (T["r"], T["v"], T["vt"], T["ep"])])
    k = int(np.flatnonzero(T["d"][:100_000])[-1]) + 1          # ~100 k rows, cut at an episode end
    S = {c: T[c][:k].tolist() for c in ("r", "d", "v", "vt", "ep")}
    t0 = time.perf_counter()
    ref = loop_nstep(S["r"], S["d"], S["v"], S["vt"], S["ep"])
    t_loop = (time.perf_counter() - t0) * rows / k
    assert np.allclose(ref, adv[:k], atol=1e-12), "nstep_td disagrees with the plain loop"
    print(f"nstep_td n=10: {t_ours:.3f} s (target < 0.25 s); plain loop {rows/t_loop:,.0f} rows/s -> {t_loop:.1f} s extrapolated; "
          f"ratio {t_loop/t_ours:,.0f}x (target >= 250x); one pass over the inputs {t_pass:.3f} s -> nstep_td = {t_ours/t_pass:.1f} passes")
    # calibration
    t_cal, z = best(lambda: Calibrator("value").fit_transform(adv, T["src"], T["vt"]))
    t_pd, z_pd = best(lambda: pandas_value_calibration(adv, T["src"], T["vt"]), k=1)
    assert np.allclose(z, z_pd, atol=1e-9)
    print(f"Calibrator value fit+transform: {t_cal:.3f} s (target < 0.5 s); pandas groupby.transform {t_pd:.2f} s; "
          f"ratio {t_pd/t_cal:.1f}x (target >= 10x)")
    # eta squared
    t_eta, e = best(lambda: eta_squared(z, T["sub"]))
    import statsmodels.formula.api as smf
    from statsmodels.stats.anova import anova_lm
    m = anova_rows
    df = pd.DataFrame({"z": z[:m], "g": T["sub"][:m]})
    t0 = time.perf_counter()
    aov = anova_lm(smf.ols("z ~ C(g)", data=df).fit())
    t_sm = time.perf_counter() - t0
    e_sm = aov.sum_sq.iloc[0] / aov.sum_sq.sum()
    e_m = eta_squared(z[:m], T["sub"][:m])
    t_eta_m, _ = best(lambda: eta_squared(z[:m], T["sub"][:m]))
    print(f"eta_squared: {t_eta:.3f} s at {rows:,} rows (target < 0.3 s); statsmodels ols+anova_lm {t_sm:.2f} s at {m:,} rows "
          f"vs ours {t_eta_m:.4f} s there: ratio {t_sm/t_eta_m:,.0f}x (target >= 100x); |difference| {abs(e_m - e_sm):.1e} (<= 1e-9)")

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=10_000_000)
    p.add_argument("--anova-rows", type=int, default=1_000_000, help="statsmodels size (10,000,000 takes ~30 s and several GB)")
    a = p.parse_args()
    main(a.rows, a.anova_rows)
