"""Critic update speed at batch 2048 (on this CPU, or `--device cuda`), and the share of step time spent building batches.

    python benchmarks/bench_critic.py [--rows 100000] [--steps 10] [--device cuda]

Configurations: an MLP of the size of a well-known single-file IQL (256 x 2 hidden, 78-D observation, 420-D action
chunk = 30 steps x 14 dims; that reference, with twin Q, V and an actor, runs ~60 ms per update at batch 2048 here,
~34 k samples/s), the small default Transformer, and the paper-scale Transformer preset."""
import argparse, time
import numpy as np
import pandas as pd
import torch
from advguide.critic import CriticConfig, CriticData, Critic, paper_config
from advguide.embed import ChunkFeatures

def fake(n, cams=1, img_dim=64, state_dim=14, C=30, A=14, seed=0):
    "A chunk table and features of n rows (episodes of 100 chunks, terminal reward on half of them)."
    rng = np.random.default_rng(seed)
    ep = np.arange(n) // 100
    last = np.r_[ep[1:] != ep[:-1], True]
    tab = pd.DataFrame({"episode": ep, "t": np.arange(n) % 100, "reward": (last & (ep % 2 == 0)).astype(float), "done": last.astype(int),
                        "next_row": np.where(last, -1, np.arange(n) + 1), "source": "demo"})
    f = ChunkFeatures(rng.normal(size=(n, cams, img_dim)).astype(np.float32), rng.normal(size=(n, state_dim)).astype(np.float32),
                      rng.normal(size=(n, C, A)).astype(np.float32), np.ones((n, C), bool), ["cam"] * cams)
    return tab, f

def _sync(device):
    if str(device).startswith("cuda"): torch.cuda.synchronize()

def measure(name, cfg, tab, feats, steps, device="cpu"):
    data = CriticData(tab, feats, cfg, device)
    critic = Critic(cfg, data).to(device)
    gen = torch.Generator(device=device).manual_seed(0)
    draw = lambda: torch.randint(data.n, (cfg.batch_size,), generator=gen, device=device)
    for _ in range(2): critic.update(data.batch(draw()))
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps): critic.update(data.batch(draw()))
    _sync(device)
    step = (time.perf_counter() - t0) / steps
    t0 = time.perf_counter()
    for _ in range(steps): data.batch(draw())
    _sync(device)
    load = (time.perf_counter() - t0) / steps
    print(f"{name:38s} {step*1000:8.1f} ms/update  {1/step:6.2f} updates/s  {cfg.batch_size/step:9,.0f} samples/s  "
          f"batch building {load/step:5.1%} of the step")
    return step

def main(rows, steps, device="cpu"):
    torch.manual_seed(0)
    print(f"device: {device}, torch threads: {torch.get_num_threads()}, rows: {rows:,}")
    tab, f = fake(rows)                                   # 64 + 14 = 78-D observation, 30 x 14 = 420-D action chunk
    mlp = measure("IQL, MLP 256x2 (reference sizes)", CriticConfig("iql", arch="mlp", hidden=256, n_layers=2, batch_size=2048), tab, f, steps, device)
    print(f"  vs the reference single-file IQL (~60 ms, ~34 k samples/s, twin Q + V + actor): {0.060/mlp:.2f}x its speed per sample")
    tab3, f3 = fake(rows, cams=3, img_dim=256)
    measure("IQL, small Transformer (default)", CriticConfig("iql", batch_size=2048), tab3, f3, steps, device)
    measure("IQL, paper Transformer preset", paper_config(method="iql"), tab3, f3, max(2, steps // 5), device)
    measure("MC, small Transformer (V only)", CriticConfig("mc", batch_size=2048), tab3, f3, steps, device)

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=100_000)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--device", default="cpu", help="cpu, cuda, ...")
    a = p.parse_args()
    main(a.rows, a.steps, a.device)
