"""Compact actor: training steps/s at batch 2048 on this machine, and the overhead of weighting.

Baseline: the same actor, batch, noise and times with a plain (unweighted) mean loss and no weight bookkeeping,
run side by side with `actor_update` under SFT, Weight and Filter. Prints seconds per step and ratios.
Run: .venv/bin/python benchmarks/bench_actor.py [--steps 10] [--paper]
"""
import argparse, time
import numpy as np
import torch
import torch.nn as nn
from advguide.actor import ActorConfig, ActorData, Actor, actor_update, lr_factor, paper_actor_config, sample_time

def make_data(n=20_000, obs_dim=3 * 192 + 3, chunk=30, act=3, seed=0):
    "Samples shaped like the bundled example: three 192-D camera embeddings + 3-D state, 30-step chunks of 3-D actions."
    rng = np.random.default_rng(seed)
    return ActorData(rng.standard_normal((n, obs_dim)).astype(np.float32), rng.standard_normal((n, chunk, act)).astype(np.float32),
                     human=rng.random(n) < 0.3, z=rng.standard_normal(n), source=rng.choice(["demo", "rollout", "takeover"], n))

def timed(fn, steps):
    "Seconds per call over `steps` calls."
    t0 = time.perf_counter()
    for _ in range(steps): fn()
    return (time.perf_counter() - t0) / steps

def main(steps: int, paper: bool, rounds: int = 9):
    cfg = paper_actor_config() if paper else ActorConfig(batch_size=2048)
    data = make_data()
    gen = torch.Generator().manual_seed(0)
    def setup(c):
        actor = Actor(c, data)
        opt = torch.optim.AdamW(actor.net.parameters(), lr=c.lr, weight_decay=c.weight_decay)
        return actor, opt, torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, c))
    def draw():
        b = data.batch(torch.randint(data.n, (cfg.batch_size,), generator=gen))
        return b, torch.randn(b["act"].shape, generator=gen), sample_time(cfg.batch_size, gen)
    def plain_step(actor, opt, sched):
        b, noise, t = draw()
        loss = actor.losses(b, noise, t).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(actor.parameters(), cfg.grad_clip)
        opt.step()
        sched.step()
    runs = {"unweighted": (lambda a, o, s, c: plain_step(a, o, s), cfg)}
    for cond in ("sft", "weight", "filter", "dagger"):
        runs[cond] = (lambda a, o, s, c: actor_update(a, o, s, c, *draw(), data.sources), ActorConfig(**{**cfg.__dict__, "condition": cond}))
    states = {k: setup(c) for k, (_, c) in runs.items()}
    times = {k: [] for k in runs}
    for r in range(rounds + 1):                          # interleaved rounds; round 0 is warm-up
        for k, (fn, c) in runs.items():
            dt = timed(lambda: fn(*states[k], c), steps)
            if r: times[k].append(dt)
    med = {k: float(np.median(v)) for k, v in times.items()}
    base = med["unweighted"]
    print(f"{'paper' if paper else 'default'} compact actor (hidden {cfg.hidden} x {cfg.n_layers}), batch {cfg.batch_size}, "
          f"{torch.get_num_threads()} threads, median of {rounds} interleaved rounds of {steps} steps")
    print(f"  unweighted baseline : {base * 1e3:7.1f} ms/step  {1 / base:6.2f} steps/s  {cfg.batch_size / base:8.0f} samples/s")
    for k in runs:
        if k != "unweighted": print(f"  {k:<8} actor_update: {med[k] * 1e3:7.1f} ms/step  overhead vs baseline {med[k] / base - 1:+6.1%}")

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--paper", action="store_true")
    a = ap.parse_args()
    main(a.steps, a.paper)
