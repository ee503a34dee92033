"""Pilot 18's choice of insertion's SFT length, from pilots 15-17's rollout counts alone (the rule in README.md).

A line through each seed's log-odds of success in log2(updates), with its residual spread as the seed-to-seed spread,
predicts the chance that three fresh seeds meet the regime bar at each candidate length.

    python pilots/length.py          # prints the line and, per candidate, the chance of meeting the bar
"""
import argparse, json
import numpy as np
from scipy.special import expit, logit

COUNTS = {24_000: (1, 10, 8), 32_000: (20, 21, 9), 48_000: (19, 23, 26)}      # pilots 15, 17, 16: successes of 30
FLOOR, LO, HI = 3, 15, 44  # the bar: each seed's least successes; the pooled 90's range (Wilson interval in 10-60 %)

def line(counts: dict = COUNTS,  # SFT updates -> each seed's successes
         n: int = 30):  # rollouts per seed
    "Least-squares intercept and slope of the seeds' log-odds ((k + ½)/(n + 1)) in log2(updates), and the residual sd."
    x = np.concatenate([[np.log2(u)] * len(ks) for u, ks in counts.items()])
    y = logit((np.concatenate(list(counts.values())) + 0.5) / (n + 1))
    a = np.c_[np.ones_like(x), x]
    coef, res, *_ = np.linalg.lstsq(a, y, rcond=None)
    return float(coef[0]), float(coef[1]), float(np.sqrt(res[0] / (len(x) - 2)))

def meets_bar(c: np.ndarray,  # successes, one row per draw and one column per seed
              floor: int = FLOOR,  # each seed's least successes
              lo: int = LO,  # the pooled count's least value (Wilson interval above 10 %)
              hi: int = HI):  # the pooled count's largest value (Wilson interval under 60 %)
    "Whether each draw of three seeds' counts meets the regime bar."
    return (c >= floor).all(1) & (c.sum(1) >= lo) & (c.sum(1) <= hi)

def chances(updates: list,  # candidate SFT lengths
            draws: int = 200_000,  # simulated sets of three seeds
            seed: int = 0,  # the simulation's seed
            n: int = 30):  # rollouts per seed
    "For each candidate length: the pooled mean, and the chances of meeting the bar, of a seed under FLOOR, of over HI."
    b0, b1, s = line(n=n)
    rng = np.random.default_rng(seed)
    out = {}
    for u in updates:
        c = rng.binomial(n, expit(b0 + b1 * np.log2(u) + rng.normal(0, s, (draws, 3))))
        out[u] = dict(pooled=round(float(c.sum(1).mean()), 1), bar=round(float(meets_bar(c).mean()), 3),
                      floor_fails=round(float((c < FLOOR).any(1).mean()), 3), over=round(float((c.sum(1) > HI).mean()), 3))
    return out

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, nargs="+", default=[24_000, 26_000, 28_000, 30_000, 32_000])
    a = ap.parse_args()
    print(json.dumps(dict(line=[round(v, 3) for v in line()], chances=chances(a.updates)), indent=1))
