"""Trial throughput: episodes/s of the batched trial runner (`run_trials(..., batch=)`, `rollout_batch`) against the
per-trial loop (`run_trials(...)`, one `rollout` after another) in the same run, on both tasks, with the study's actor
size, camera encoder, query schedule and timeout (`advguide.study.StudyConfig`), and the outcome rates of both.

The actor is the study's SFT actor in miniature: trained for `--updates` steps on `--demos` expert demonstrations, so
that it moves like a policy (and, like the study's, nearly always runs to the timeout). Prints one line per task and
runner, the ratio, and with --profile the top functions of each runner by own time. With --ensemble M it also times the
batched runner as a variant with ACT's temporal ensembling runs its trials (the actor queried every step, `execute` 1,
`ensemble` M), against the design's batched runner: what adopting such a variant costs in trials.

    MUJOCO_GL=egl OMP_NUM_THREADS=1 python benchmarks/bench_trials.py [--trials 32] [--batch 64] [--updates 300]
                                                                       [--ensemble 0.01]"""
import os
os.environ.setdefault("MUJOCO_GL", "egl")
import argparse, cProfile, io, pstats, time
import numpy as np
import torch
from advguide.sim import TASK_NAMES
from advguide.rollout import collect, run_trials
from advguide.embed import BlobEncoder
from advguide.actor import ActorConfig, ActorData, ActorPolicy, train_actor
from advguide.study import StudyConfig, seeds


def sft_policy(task: str, cfg: StudyConfig, n_demo: int, updates: int) -> ActorPolicy:
    "A study-sized actor trained briefly on `n_demo` expert demonstrations (images held as the study renders them)."
    enc, obs, act = BlobEncoder(cfg.pixels), [], []
    for ep in collect(task, range(1000, 1000 + n_demo), "demo", image_every=cfg.image_every):
        for t in range(0, ep["n_frames"], cfg.sample_stride):
            im = ep["images"]["top"][t - t % cfg.image_every]
            obs.append(np.concatenate([enc.encode(im[None])[0], ep["state"][t], ep["ee"][t]]))
            a = ep["action"][t:t + 50]
            act.append(np.concatenate([a, np.repeat(a[-1:], 50 - len(a), 0)]))
    acfg = ActorConfig(hidden=cfg.actor_hidden, n_layers=cfg.actor_layers, batch_size=cfg.actor_batch, updates=updates,
                       warmup=min(100, updates // 10), seed=cfg.seed)
    return ActorPolicy(train_actor(ActorData(np.array(obs), np.array(act)), acfg, device="cpu", progress=False)[0], enc)


def timed(profile: bool, f):
    "(result, seconds, profile text) of f()."
    pr = cProfile.Profile() if profile else None
    if pr: pr.enable()
    t = time.perf_counter()
    out = f()
    dt = time.perf_counter() - t
    if not pr: return out, dt, ""
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(12)
    return out, dt, s.getvalue()


def rates(tr) -> str:
    "Success and mean progress with their normal-approximation 95 % half-widths."
    n, p, g = len(tr), tr.success.mean(), tr.progress.mean()
    return (f"success {p:.2f}±{1.96 * np.sqrt(p * (1 - p) / n):.2f}, "
            f"progress {g:.3f}±{1.96 * tr.progress.std() / np.sqrt(n):.3f}, timeouts {(tr.termination == 'timeout').mean():.0%}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=32)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--demos", type=int, default=4)
    ap.add_argument("--updates", type=int, default=300)
    ap.add_argument("--tasks", nargs="+", default=list(TASK_NAMES))
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--ensemble", type=float, default=None, help="also time the batched runner with ensembling (m)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = StudyConfig()
    kw = dict(image_every=cfg.image_every, execute=cfg.execute)
    print(f"actor {cfg.actor_hidden}x{cfg.actor_layers}, BlobEncoder({cfg.pixels}), query every {cfg.execute} steps, "
          f"{args.trials} trials per task, batch {args.batch}")
    for task in args.tasks:
        pol = sft_policy(task, cfg, args.demos, args.updates)
        sched = seeds(cfg, "trial", args.trials)
        loop, t_loop, p_loop = timed(args.profile, lambda: run_trials(pol, task, sched, **kw))
        bat, t_bat, p_bat = timed(args.profile, lambda: run_trials(pol, task, sched, batch=args.batch, **kw))
        n = len(sched)
        print(f"{task}: per-trial loop {n / t_loop:.2f} episodes/s ({t_loop:.1f} s; {rates(loop)})")
        print(f"{task}: batched        {n / t_bat:.2f} episodes/s ({t_bat:.1f} s; {rates(bat)})")
        cols = ["completed", "success", "termination", "steps"]
        same = (loop[cols].to_numpy() == bat[cols].to_numpy()).all(1).mean()
        print(f"{task}: ratio {t_loop / t_bat:.2f}x; {same:.0%} of trials with the same outcome and length")
        if args.profile: print(f"--- per-trial loop\n{p_loop}--- batched\n{p_bat}")
        if args.ensemble is None: continue
        run = lambda: run_trials(pol, task, sched, batch=args.batch, **{**kw, "execute": 1}, ensemble=args.ensemble)
        ens, t_ens, p_ens = timed(args.profile, run)
        print(f"{task}: batched, ensembled (m {args.ensemble}, a query every step) {n / t_ens:.2f} episodes/s "
              f"({t_ens:.1f} s; {rates(ens)}): {t_ens / t_bat:.2f}x the design's batched time")
        if args.profile: print(f"--- batched, ensembled\n{p_ens}")
