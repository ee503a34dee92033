"""Simulator speed: env steps/s with physics only, with one and with three small cameras rendered every step,
the scripted expert's episode time on both tasks, and the stage times of the last `make study` (data/sim/timings.csv)
against its 60-minute budget.

    MUJOCO_GL=egl python benchmarks/bench_sim.py [--steps 1000] [--size 48 64] [--episodes 5] [--timings data/sim/timings.csv]"""
import os
os.environ.setdefault("MUJOCO_GL", "egl")
import argparse, time
from pathlib import Path
import numpy as np
import pandas as pd
from advguide.sim import TASK_NAMES, make_env
from advguide.expert import Expert
from advguide.rollout import rollout

def steps_per_s(task, n, cameras, size):
    "Control steps per second holding the arms still, rendering `cameras` every step."
    env = make_env(task, cameras=cameras or ("top",), image_size=size)
    o = env.observe()
    a = np.r_[o["mocap"][:7], 1, o["mocap"][7:], 1]
    if cameras: env.render_cameras()                       # create the GL context outside the timing
    t = time.perf_counter()
    for _ in range(n):
        env.step(a)
        if cameras: env.render_cameras()
    return n / (time.perf_counter() - t)

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--size", type=int, nargs=2, default=(48, 64))
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--timings", type=Path, default=Path(__file__).resolve().parents[1] / "data" / "sim" / "timings.csv")
    args = ap.parse_args()
    size = tuple(args.size)
    three = ("top", "left_wrist", "right_wrist")
    for task in TASK_NAMES:
        print(f"{task}: physics only {steps_per_s(task, args.steps, (), size):7.0f} steps/s | "
              f"+1 camera {size[0]}x{size[1]} {steps_per_s(task, args.steps // 10, ('top',), size):5.1f} steps/s | "
              f"+3 cameras {steps_per_s(task, args.steps // 10, three, size):5.1f} steps/s")
    for task in TASK_NAMES:
        env, ts, ok, n = make_env(task), [], 0, 0
        for s in range(args.episodes):
            t = time.perf_counter()
            ep = rollout(env, Expert(task), seed=s)
            ts.append(time.perf_counter() - t)
            ok += ep["success"]
            n += ep["n_frames"]
        print(f"{task}: expert episode {np.mean(ts):.2f} s mean ({n / sum(ts):.0f} steps/s incl. planning), "
              f"{n / args.episodes:.0f} steps mean, success {ok}/{args.episodes}")

    if args.timings.is_file():
        t = pd.read_csv(args.timings)
        stages = (t[t.stage != "wall"].pivot(index="stage", columns="task", values="made_s")
                  .reindex(["data", "critics", "diagnostics", "actors", "trials"]))
        print(f"study stage times as made, minutes ({args.timings}):")
        print((stages / 60).round(1).to_string())
        wall = t[t.stage == "wall"].run_s
        if len(wall):
            print(f"last run's wall time {wall.iloc[0] / 60:.1f} min = {wall.iloc[0] / 3600:.2f} x the 60-minute budget "
                  "(a cached rerun is shorter)")
