"""Chunk-table build time at paper scale (≈4.3 M frames, 30 Hz, ~2,000 episodes), side by side with
a raw pyarrow read of the same columns and lerobot's own `LeRobotDataset` iterating the frames' non-image columns;
and the cost of the data fingerprint (`advguide.core.data_fingerprint`, computed by every `load_chunks`) on that
dataset and on generated datasets with images in parquet and in video (target: under 10 % of `load_chunks`).

    python benchmarks/bench_chunks.py [--frames 4300000] [--lerobot-frames 20000]

The dataset is written directly as parquet (`advguide.synth.write_frames`, no images): writing it through
`save_episode` would take ~30 min. lerobot's per-frame time is measured on `--lerobot-frames` random frames and
extrapolated to the whole dataset."""
import argparse, tempfile, time
from pathlib import Path
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from advguide.core import data_fingerprint
from advguide.data import load_chunks
from advguide.synth import SynthConfig, make_synth, write_frames
from timing import best_of

def paper_scale_frames(n_frames: int, seed: int = 0) -> pd.DataFrame:
    "Per-frame labels for ~n_frames frames in episodes of ~72 s (2,150 frames) at 30 Hz."
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1200, 3100, size=n_frames // 2150 + 1)
    lengths = lengths[np.cumsum(lengths) <= n_frames]
    n = int(lengths.sum())
    ep = np.repeat(np.arange(len(lengths)), lengths)
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
    src = rng.choice(3, len(lengths), p=[0.9, 0.05, 0.05])
    return pd.DataFrame({"episode_index": ep, "frame_index": np.arange(n) - starts, "source": src[ep],
                         "success": rng.random(len(lengths))[ep] < 0.7, "intervention": (src[ep] == 2) & (rng.random(n) < 0.3),
                         "subtask": ((np.arange(n) - starts) * 5 // lengths[ep]).astype(np.int64)})


def fingerprint_cost(label: str, root: Path, t_load: float):
    "Print the data fingerprint's time beside the time of the load_chunks that computes it."
    t_fp, fp = best_of(lambda: data_fingerprint(root))
    mb = sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) / 1e6
    print(f"data_fingerprint, {label} ({mb:,.0f} MB): {t_fp * 1e3:.0f} ms = {t_fp / t_load:.1%} of load_chunks "
          f"({t_load:.2f} s, fingerprint included); target < 10 %")

def main(n_frames: int, lr_frames: int):
    root = Path(tempfile.mkdtemp()) / "paper_scale"
    frames = paper_scale_frames(n_frames)
    t0 = time.perf_counter()
    write_frames(root, frames)
    print(f"wrote {len(frames):,} frames, {frames.episode_index.nunique():,} episodes in {time.perf_counter()-t0:.1f} s")
    cols = ["episode_index", "frame_index", "index", "task_index", "source", "success", "intervention", "subtask"]
    t_raw, _ = best_of(lambda: pq.read_table(next((root / "data").glob("**/*.parquet")), columns=cols))
    t_ours, table = best_of(lambda: load_chunks(root))
    print(f"raw pyarrow read of the {len(cols)} columns: {t_raw:.2f} s")
    print(f"load_chunks: {t_ours:.2f} s for {len(frames):,} frames -> {len(table):,} chunks ({len(frames)/t_ours/1e6:.1f} M frames/s); target < 5 s")
    print(f"  = {t_ours/t_raw:.2f}x the raw column read")
    fingerprint_cost("paper scale, labels only", root, t_ours)
    for video in (None, "h264"):
        gen = Path(tempfile.mkdtemp()) / f"synth-{video or 'parquet'}"
        make_synth(gen, SynthConfig(n_demo=20, n_rollout=10, n_takeover=10, image_size=64), video=video)
        t_load, _ = best_of(lambda: load_chunks(gen, empty_takeover="keep"))
        fingerprint_cost(f"generated, images in {'video (' + video + ')' if video else 'parquet'}", gen, t_load)
    if lr_frames:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
        ds = LeRobotDataset("advguide/bench", root=root)
        idx = np.random.default_rng(0).choice(len(frames), lr_frames, replace=False)
        t0 = time.perf_counter()
        for i in idx: ds[int(i)]
        per = (time.perf_counter() - t0) / lr_frames
        print(f"LeRobotDataset ds[i]: {1/per:,.0f} frames/s -> {per*len(frames):.0f} s for all frames (extrapolated from {lr_frames:,})")
        print(f"ratio: load_chunks is {per*len(frames)/t_ours:,.0f}x faster than iterating LeRobotDataset")

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=4_300_000)
    p.add_argument("--lerobot-frames", type=int, default=20_000)
    a = p.parse_args()
    main(a.frames, a.lerobot_frames)
