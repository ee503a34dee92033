"""Insertion after alignment (pilots 13 and 14, reported, not judged): how rollouts hold the peg once it is first in
line with the socket, read from their recorded poses, and what the SFT actor's sampled chunks do there along the
socket's axis, against what the expert did at its own in-line frames.

    python pilots/in_line.py poses 4 5     # each variant's rollouts (and the demonstrations) after alignment
    python pilots/in_line.py samples 4 5   # the SFT actors' sampled chunks at in-line frames: push or hold
    python pilots/in_line.py fit 4 --updates 24000   # the same at the demonstrations alone, for an SFT of that length
"""
import argparse
from dataclasses import replace
from pathlib import Path
import numpy as np
import pandas as pd
import torch
from advguide import rollout, study
from advguide.core import data_fingerprint
from advguide.data import frame_vectors, read_frames
from advguide.sim import axis_x

E = {"execute": 1, "ensemble": 0.01}
VARIANTS = {"design": {"objects": True}, "T": {"objects": True, **E}, "R": {"objects": True, "relative": True},
            "RT": {"objects": True, "relative": True, **E},
            "L": {"objects": True, "sft_updates": 24000, **E},
            "L48": {"objects": True, "sft_updates": 48000, **E},
            "M": {"objects": True, "sft_updates": 32000, **E},
            "N": {"objects": True, "sft_updates": 28000, **E}}  # pilot 9's P-insertion, pilots 13, 11, 14, 15, 16, 17 and 18
IN_LINE = 3  # insertion's stage with the peg in line with the socket (`advguide.sim.ALIGNED`)
PUSH_MM = 4.0  # the expert pushes the peg in only this close to the socket's axis (mm)


def config(seed: int, own: dict) -> study.StudyConfig:
    "The study's settings of insertion at `seed` with the task's own settings `own` (as `regime.py` runs them)."
    return study.task_config(replace(study.StudyConfig(), seed=seed, task_settings=(("insertion", own),)), "insertion")


def roots(seed: int, own: dict, work: Path = Path("data/sim/_work")) -> tuple[Path, Path, Path]:
    "(demonstrations, SFT actor, autonomous rollouts) of insertion at `seed` under settings `own`, as the study keys them."
    cfg, w = config(seed, own), work / "insertion"
    demo = study.stage_path(w, cfg, "demo")
    fp = {"demo": data_fingerprint(demo)}                                      # read once: it hashes the dataset's files
    return demo, study.stage_path(w, cfg, "sft", ".pt", fp), study.stage_path(w, cfg, "rollout", "", fp)


def gap(objects: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    "Per row of object poses (peg 0-6, socket 7-13): the socket's axis, the signed gap along it (m), the distance off it (m)."
    a_s = np.stack([axis_x(o[10:14]) for o in objects])
    off = objects[:, 0:3] - objects[:, 7:10]
    along = np.einsum("ij,ij->i", off, a_s)
    return a_s, along, np.linalg.norm(off - along[:, None] * a_s, axis=1)


def after_alignment(stage: np.ndarray, objects: np.ndarray) -> dict | None:
    "One episode's frames from the peg's first in-line frame on: share in line, median mm off the axis, closest gap (mm)."
    hit = np.flatnonzero(stage >= IN_LINE)
    if not len(hit): return None
    _, along, off = gap(objects[hit[0]:])
    return dict(first=int(hit[0]), share=float((stage[hit[0]:] >= IN_LINE).mean()), off_mm=1000 * float(np.median(off)),
                closest_mm=1000 * float(np.abs(along).min()))


def episodes_after_alignment(root: Path) -> pd.DataFrame:
    "`after_alignment` of every episode of a dataset that brings the peg in line."
    cols = ["episode_index", "observation.environment_state", "stage"]
    df = pd.concat([pd.read_parquet(f, columns=cols) for f in sorted(Path(root).glob("data/*/*.parquet"))])
    rows = [after_alignment(g.stage.to_numpy(), np.stack(g["observation.environment_state"].to_numpy()))
            for _, g in df.groupby("episode_index")]
    return pd.DataFrame([r for r in rows if r is not None])


def closing(objects: np.ndarray, ee: np.ndarray, targets: np.ndarray) -> np.ndarray:
    "mm by which gripper targets `targets` (..., 16) close the peg-socket gap along the axis, from ee poses `ee`."
    a_s, along, _ = gap(objects)
    move = (targets[..., 8:11] - ee[:, None, 7:10]) - (targets[..., 0:3] - ee[:, None, 0:3])   # right arm: peg; left: socket
    return -1000 * np.einsum("ikj,ij->ik", move, a_s) * np.sign(along)[:, None]


def in_line_frames(root: Path, stride: int) -> tuple[np.ndarray, dict]:
    "The rows of every `stride`-th frame (the actor's samples), and every frame's stage, episode, poses and action."
    fr = read_frames(root, ["frame_index", "stage", "episode_index"])
    v = frame_vectors(root, ["observation.environment_state", "observation.ee_pose", "action"])
    sel = np.flatnonzero(fr["frame_index"] % stride == 0)
    return sel, {"stage": fr["stage"], "episode": fr["episode_index"], **v}


def sampled_closing(seed: int, own: dict, h: int = 10, n: int = 32, work: Path = Path("data/sim/_work"),
                    kinds: tuple = ("rollout", "demo")) -> pd.DataFrame:  # kinds: the datasets read
    "At every in-line frame (actor samples' stride) of the rollouts and demonstrations: n sampled chunks' closing over h steps."
    cfg, roll = config(seed, own), roots(seed, own, work)[2]
    demo, actor = study.stage_sft("insertion", cfg, work / "insertion")   # cached; made for an SFT no rollout has used yet
    out = []
    for kind, root in ((k, {"rollout": roll, "demo": demo}[k]) for k in kinds):
        data, _ = study.actor_samples(cfg, [root], rollout.load_sim(root))
        sel, v = in_line_frames(root, cfg.sample_stride)
        at = np.flatnonzero(v["stage"][sel] == IN_LINE)
        obs = torch.as_tensor(np.asarray(data.obs)[at], dtype=torch.float32)
        with torch.no_grad(): chunks = actor.sample(obs, n, torch.Generator().manual_seed(seed)).double().numpy()
        rows = sel[at]
        obj, ee = v["observation.environment_state"][rows], v["observation.ee_pose"][rows]
        later = np.minimum(rows + h - 1, len(v["stage"]) - 1)
        same = v["episode"][later] == v["episode"][rows]                  # what was executed h steps on, in the episode
        targets = np.concatenate([chunks[:, :, h - 1], chunks.mean(1)[:, None, h - 1], v["action"][later][:, None]], 1)
        *c, mean, done = np.moveaxis(closing(obj, ee, targets), 1, 0)    # the samples, their (executed) mean, what was done
        c = np.stack(c, 1)
        out.append(pd.DataFrame(dict(seed=seed, kind=kind, off_mm=1000 * gap(obj)[2], mean_chunk=mean, push=(c > 2).mean(1),
                                     back=(c < -2).mean(1), sd=c.std(1), executed=np.where(same, done, np.nan))))
    return pd.concat(out, ignore_index=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("poses", "samples", "fit"))
    ap.add_argument("seeds", type=int, nargs="+")
    ap.add_argument("--updates", type=int, default=6000, help="fit: the SFT's updates (P-insertion's settings otherwise)")
    a = ap.parse_args()
    near = lambda df: np.where(df.off_mm < PUSH_MM, f"< {PUSH_MM:g} mm", f">= {PUSH_MM:g} mm")
    cols = ["off_mm", "mean_chunk", "push", "back", "sd", "executed"]
    if a.what == "poses":
        demo = pd.concat([episodes_after_alignment(roots(k, VARIANTS["design"])[0]) for k in a.seeds]).assign(variant="demos")
        have = {n: [r for k in a.seeds if (r := roots(k, own)[2]).exists()] for n, own in VARIANTS.items()}  # what ran
        runs = [pd.concat([episodes_after_alignment(r) for r in rs]).assign(variant=n) for n, rs in have.items() if rs]
        df = pd.concat([*runs, demo])
        print(df.groupby("variant").agg(in_line=("share", "size"), share=("share", "median"), off_mm=("off_mm", "median"),
                                        closest_mm=("closest_mm", "median")).round(3).to_string())
    elif a.what == "fit":
        own = {**VARIANTS["design"], "sft_updates": a.updates}
        df = pd.concat([sampled_closing(k, own, kinds=("demo",)) for k in a.seeds])
        g = df.assign(near=near(df)).groupby("near")
        print(f"SFT at {a.updates} updates, the demonstrations' in-line frames (medians; closing in mm over 10 steps)")
        print(g[cols].median().round(2).join(g.size().rename("frames")).to_string())
    else:
        for name in ("T", "RT"):
            df = pd.concat([sampled_closing(k, VARIANTS[name]) for k in a.seeds])
            print(name, "(median per in-line frame; closing in mm over 10 steps, > 0 towards insertion)")
            g = df.assign(near=near(df)).groupby(["kind", "near"])
            print(g[cols].median().round(2).join(g.size().rename("frames")).to_string())
