"""Simulated-dataset writes: `rollout.write_dataset` with `batched_embed` (each episode's image bytes embedded in one
batched map) against lerobot's own per-frame embedding, in the same run, on the study's demonstrations (top camera,
48 x 64, rendered every `image_every` frames and held in between, as the study records them). Prints both, the ratio,
and whether every parquet column came out equal.

    MUJOCO_GL=egl OMP_NUM_THREADS=1 python benchmarks/bench_write.py [--episodes 8] [--task transfer]"""
import os
os.environ.setdefault("MUJOCO_GL", "egl")
import argparse, sys, tempfile
from pathlib import Path
import pyarrow.parquet as pq
from datasets.utils.logging import disable_progress_bar
sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import best_of  # noqa: E402
from advguide.rollout import collect, write_dataset  # noqa: E402
from advguide.study import StudyConfig  # noqa: E402


def same_tables(a: Path, b: Path) -> bool:
    "Whether the two datasets' parquet files hold equal columns."
    fa, fb = sorted((a / "data").glob("**/*.parquet")), sorted((b / "data").glob("**/*.parquet"))
    if len(fa) != len(fb): return False
    for x, y in zip(fa, fb):
        tx, ty = pq.read_table(x), pq.read_table(y)
        if tx.column_names != ty.column_names or not all(tx[c].equals(ty[c]) for c in tx.column_names): return False
    return True


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--task", default="transfer")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    disable_progress_bar()
    eps = collect(args.task, range(args.episodes), "demo", image_every=StudyConfig().image_every)
    frames = sum(e["n_frames"] for e in eps)
    d = Path(tempfile.mkdtemp())
    t_row, a = best_of(lambda: write_dataset(d / "per_row", eps, batched=False), args.repeats)
    t_bat, b = best_of(lambda: write_dataset(d / "batched", eps), args.repeats)
    print(f"{args.task}: {args.episodes} episodes, {frames} frames")
    print(f"lerobot per-frame embedding: {t_row:.2f} s ({frames / t_row:.0f} frames/s)")
    print(f"batched_embed:               {t_bat:.2f} s ({frames / t_bat:.0f} frames/s)")
    print(f"ratio {t_row / t_bat:.2f}x; tables equal: {same_tables(a, b)}")
