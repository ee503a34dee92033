"""Stacked actors: is training a seed's post-trained actors together faster than training them one after another?

Issue 18 proposes training the post-trained actors of a seed together where they share batches. In the study they
do share them: every post-trained actor of a task starts from the same SFT actor (so the same normalisers), reads
the same samples with the same seed, and so draws the same batch indices, noise and flow times; only each
condition's weights differ (SFT-continued, which reads the demonstrations alone, is the exception and is left out).

Baseline: `advguide.actor.actor_update`, the study's step, run for each of K actors in turn.
Candidates: one step of the K velocity fields stacked (`torch.func.stack_module_state` and `vmap`, or the matmuls
written out as one wide GEMM and batched GEMMs) on that shared batch, each network with its own condition's weights,
its own gradient-norm clip and AdamW (elementwise, so one optimiser over the stacked parameters is K optimisers).
Both run at the study's shapes: `StudyConfig`'s actor width, depth,
batch and learning rate, and the observation and action chunk of transfer's actor (top-camera embedding, joint
state, end-effector poses, the cube's pose; 50-step chunks of 16-D actions).

The baseline skips the samples of weight 0 (Filter's lower half, DAgger's policy chunks), which a stacked step over
networks with different weights cannot; `--conditions weight,weight,...` times Weight conditions alone, where neither
skips anything.

Before timing, the candidate's per-network losses and gradients are checked against the baseline's on one batch,
so that both times are for the same work. Prints ms per actor-update of each (median of interleaved rounds), and the
ratio baseline / candidate, and the floating-point rate the baseline's matmuls alone reach (a rate near what one core
can do means the step is compute-bound, and stacking cannot make it faster).

    OMP_NUM_THREADS=1 python benchmarks/bench_stack.py [--conditions dagger,weight,...] [--steps 5] [--rounds 5]
"""
import argparse, copy, os, sys
import numpy as np
import torch
from torch.func import functional_call, stack_module_state, vmap
sys.path.insert(0, os.path.dirname(__file__))
from timing import best_of
from advguide.actor import (ActorData, Actor, actor_update, actor_weights, flow_path, flow_matching_loss, lr_factor,
                            sample_time, time_embedding)
from advguide.embed import BlobEncoder
from advguide.sim import ACTION_DIM, FPS, STATE_DIM
from advguide.study import StudyConfig, actor_config, task_config

CONDITIONS = ("dagger", "weight", "filter") + ("weight",) * 6   # DAgger, Weight, Filter, Weight · Oracle, 5 ablations


def study_data(cfg: StudyConfig, k: int, n: int = 20_000, seed: int = 0) -> list:
    "K post-training sample sets shaped like transfer's: the same observations and chunks, each its own z."
    obs_dim = BlobEncoder(cfg.pixels).dim * len(cfg.cameras) + STATE_DIM + 14 + 7      # embedding, qpos, ee poses, cube
    rng = np.random.default_rng(seed)
    base = ActorData(rng.standard_normal((n, obs_dim)).astype(np.float32),
                     rng.standard_normal((n, FPS, ACTION_DIM)).astype(np.float32), human=rng.random(n) < 0.4,
                     z=rng.standard_normal(n), source=rng.choice(["demo", "rollout", "takeover"], n))
    out = []
    for i in range(k):
        d = copy.copy(base)
        d.z = torch.as_tensor(rng.standard_normal(n), dtype=torch.float32)
        out.append(d)
    return out


def setup(cfg: StudyConfig, conditions: tuple):
    "An actor per condition (each from one common init, as the study's from its SFT actor), its optimiser and schedule."
    k = len(conditions)
    data = study_data(cfg, k)
    cfgs = [actor_config(cfg, c, cfg.post_updates) for c in conditions]
    init = Actor(cfgs[0], data[0])
    actors = [copy.deepcopy(init) for _ in range(k)]
    for a, c in zip(actors, cfgs): a.cfg = c
    opts = [torch.optim.AdamW(a.net.parameters(), lr=c.lr, weight_decay=c.weight_decay) for a, c in zip(actors, cfgs)]
    scheds = [torch.optim.lr_scheduler.LambdaLR(o, lambda s, c=c: lr_factor(s, c)) for o, c in zip(opts, cfgs)]
    return data, cfgs, actors, opts, scheds


class Stacked:
    "K velocity fields as one: stacked parameters, one vmapped forward and backward, per-network clip, one AdamW."
    def __init__(self, actors: list, cfgs: list):
        self.a0, self.cfgs = actors[0], cfgs
        self.params, self.bufs = stack_module_state([a.net for a in actors])
        self.base = copy.deepcopy(actors[0].net).to("meta")
        c = cfgs[0]
        self.opt = torch.optim.AdamW(list(self.params.values()), lr=c.lr, weight_decay=c.weight_decay, foreach=True)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, lambda s: lr_factor(s, c))

    def losses(self, b: dict, noise, t, datas: list) -> torch.Tensor:
        "(K,) the weighted flow-matching loss of each network on the shared batch (Eq. 5 per condition)."
        a = self.a0
        x_t, u = flow_path((b["act"] - a.anchor(b["obs"])[:, None] - a.act_mu) / a.act_sd, noise, t)
        o = (b["obs"] - a.obs_mu) / a.obs_sd
        v = self.forward(o, x_t, t)                                                     # (K, B, C, A)
        per = torch.stack([flow_matching_loss(v[i], u, b["mask"]) for i in range(len(v))])   # (K, B)
        w = torch.stack([actor_weights(c, {**b, "z": d.z[b["idx"]]}) for c, d in zip(self.cfgs, datas)])
        return (w * per).sum(1) / w.sum(1)

    def forward(self, o, x_t, t) -> torch.Tensor:
        "Every network's velocity (K, B, C, A): `vmap` over the stacked parameters."
        call = lambda p, q: functional_call(self.base, (p, q), (o, x_t, t))
        return vmap(call)(self.params, self.bufs)

    def update(self, b: dict, noise, t, datas: list) -> torch.Tensor:
        "One step of every network; returns the (K,) losses."
        loss = self.losses(b, noise, t, datas)
        self.opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        g = [p.grad for p in self.params.values()]
        norm = torch.stack([x.flatten(1).pow(2).sum(1) for x in g]).sum(0).sqrt()      # (K,) each network's grad norm
        coef = (self.cfgs[0].grad_clip / (norm + 1e-6)).clamp(max=1.0)
        for x in g: x.mul_(coef.view(-1, *[1] * (x.dim() - 1)))
        self.opt.step()
        self.sched.step()
        return loss.detach()


class StackedBmm(Stacked):
    "`Stacked` with the matmuls written out: the shared input's first layer as one wide GEMM, then batched GEMMs."
    def forward(self, o, x_t, t) -> torch.Tensor:
        "Every network's velocity (K, B, C, A)."
        h = torch.cat([o, x_t.flatten(1), time_embedding(t, self.a0.net.time_dim)], 1)          # (B, D), shared
        ws = [v for k, v in self.params.items() if k.endswith("weight")]
        bs = [v for k, v in self.params.items() if k.endswith("bias")]
        k, hid = ws[0].shape[:2]
        h = (h @ ws[0].reshape(k * hid, -1).T).view(len(h), k, hid).transpose(0, 1) + bs[0][:, None]   # (K, B, H)
        for w, b in zip(ws[1:], bs[1:]):
            h = torch.baddbmm(b[:, None], torch.nn.functional.silu(h), w.transpose(1, 2))
        return x_t + h.view(k, len(o), *self.a0.net.shape)


def check_same(datas, cfgs, actors, stacked: Stacked, batch: int):
    "The candidate's losses and gradients equal the baseline's on one batch (else the times compare different work)."
    gen = torch.Generator().manual_seed(123)
    b, noise, t = draw_idx(datas[0], batch, gen)
    loss = stacked.losses(b, noise, t, datas)
    loss.sum().backward()
    for i, (a, c, d) in enumerate(zip(actors, cfgs, datas)):
        w = actor_weights(c, {**b, "z": d.z[b["idx"]]})
        a.net.zero_grad(set_to_none=True)
        ref = (w * a.losses(b, noise, t)).sum() / w.sum()
        ref.backward()
        torch.testing.assert_close(loss[i], ref.detach(), rtol=1e-5, atol=1e-6)
        for (name, p), sp in zip(a.net.named_parameters(), stacked.params.values()):
            torch.testing.assert_close(sp.grad[i], p.grad, rtol=1e-4, atol=1e-6, msg=lambda m: f"{name}: {m}")
        a.net.zero_grad(set_to_none=True)
    for p in stacked.params.values(): p.grad = None


def draw_idx(data: ActorData, batch: int, gen: torch.Generator):
    "One shared batch with its row indices (each condition's z is looked up by them), its noise and flow times."
    idx = torch.randint(data.n, (batch,), generator=gen)
    b = {**data.batch(idx), "idx": idx}
    return b, torch.randn(b["act"].shape, generator=gen), sample_time(batch, gen)


def gemm_rate(n: int = 2048) -> float:
    "GFLOP/s of one n x n float32 matmul on this process's threads (what the hardware gives a large GEMM)."
    a, b = torch.randn(n, n), torch.randn(n, n)
    dt, _ = best_of(lambda: a @ b, 5)
    return 2 * n ** 3 / dt / 1e9


def main(conditions: tuple, steps: int, rounds: int):
    cfg, k = task_config(StudyConfig(), "transfer"), len(conditions)
    datas, cfgs, actors, opts, scheds = setup(cfg, conditions)
    cands = {"stacked (vmap)": Stacked(actors, cfgs), "stacked (bmm)": StackedBmm(actors, cfgs)}
    for c in cands.values(): check_same(datas, cfgs, actors, c, cfg.actor_batch)
    gens = {name: torch.Generator().manual_seed(0) for name in ("base", *cands)}

    def baseline():
        for _ in range(steps):
            b, noise, t = draw_idx(datas[0], cfg.actor_batch, gens["base"])
            idx, bb = b["idx"], {key: v for key, v in b.items() if key != "idx"}
            for a, o, s, c, d in zip(actors, opts, scheds, cfgs, datas):
                actor_update(a, o, s, c, {**bb, "z": d.z[idx]}, noise, t, d.sources)

    def candidate(name):
        def run():
            for _ in range(steps):
                b, noise, t = draw_idx(datas[0], cfg.actor_batch, gens[name])
                cands[name].update(b, noise, t, datas)
        return run

    runs = {"one after another (actor_update)": baseline, **{name: candidate(name) for name in cands}}
    times = {name: [] for name in runs}
    for r in range(rounds + 1):                                                   # interleaved; round 0 warms up
        for name, fn in runs.items():
            dt, _ = best_of(fn, 1)
            if r: times[name].append(dt / steps / k)
    med = {name: float(np.median(v)) for name, v in times.items()}
    print(f"{k} post-trained actors ({', '.join(conditions)}) of transfer's study shape "
          f"(hidden {cfg.actor_hidden} x {cfg.actor_layers}, batch "
          f"{cfg.actor_batch}), {torch.get_num_threads()} torch thread(s); median of {rounds} interleaved rounds of "
          f"{steps} shared batches; losses and gradients checked equal first")
    for name, v in med.items():
        total = v * k * cfg.post_updates / 60
        print(f"  {name:<34}: {v * 1e3:7.1f} ms per actor-update  ({k} x {cfg.post_updates} updates: {total:5.1f} min)")
    base = med["one after another (actor_update)"]
    macs = sum(m.in_features * m.out_features for m in actors[0].net.modules() if isinstance(m, torch.nn.Linear))
    print(f"  the baseline's matmuls alone (forward + backward, 6 flops a weight a sample, every sample counted: with "
          f"Filter or DAgger, which skip some, this overstates): "
          f"{6 * macs * cfg.actor_batch / base / 1e9:.0f} GFLOP/s; one large matmul on these threads: "
          f"{gemm_rate():.0f} GFLOP/s")
    for name in cands:
        print(f"  ratio one-after-another / {name}: {base / med[name]:.2f}x")

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help="comma-separated: dagger, weight, filter, sft")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    main(tuple(a.conditions.split(",")), a.steps, a.rounds)
