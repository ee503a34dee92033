"""Simulator speed: env steps/s with physics only, with one and with three small cameras rendered every step,
and the scripted expert's episode time on both tasks.

    MUJOCO_GL=egl python benchmarks/bench_sim.py [--steps 1000] [--size 48 64] [--episodes 5]"""
import os
os.environ.setdefault("MUJOCO_GL", "egl")
import argparse, time
import numpy as np
from advguide.sim import TASK_NAMES, Expert, make_env, rollout

def steps_per_s(task, n, cameras, size):
    "Control steps per second holding the arms still, rendering `cameras` every step."
    env = make_env(task, cameras=cameras or ("top",), image_size=size)
    o = env.observe(); a = np.r_[o["mocap"][:7], 1, o["mocap"][7:], 1]
    if cameras: env.render_cameras()                       # create the GL context outside the timing
    t = time.perf_counter()
    for _ in range(n):
        env.step(a)
        if cameras: env.render_cameras()
    return n / (time.perf_counter() - t)

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000); ap.add_argument("--size", type=int, nargs=2, default=(48, 64))
    ap.add_argument("--episodes", type=int, default=5)
    args = ap.parse_args(); size = tuple(args.size)
    three = ("top", "left_wrist", "right_wrist")
    for task in TASK_NAMES:
        print(f"{task}: physics only {steps_per_s(task, args.steps, (), size):7.0f} steps/s | "
              f"+1 camera {size[0]}x{size[1]} {steps_per_s(task, args.steps // 10, ('top',), size):5.1f} steps/s | "
              f"+3 cameras {steps_per_s(task, args.steps // 10, three, size):5.1f} steps/s")
    for task in TASK_NAMES:
        env, ts, ok, n = make_env(task), [], 0, 0
        for s in range(args.episodes):
            t = time.perf_counter(); ep = rollout(env, Expert(task), seed=s); ts.append(time.perf_counter() - t)
            ok += ep["success"]; n += ep["n_frames"]
        print(f"{task}: expert episode {np.mean(ts):.2f} s mean ({n / sum(ts):.0f} steps/s incl. planning), "
              f"{n / args.episodes:.0f} steps mean, success {ok}/{args.episodes}")
