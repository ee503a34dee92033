"""Video decoding of `advguide.video.decode_frames` on a generated video dataset, side by side with lerobot's
`LeRobotDataset[i]` on the same frames and with one sequential decode of the files with the same decoder (torchcodec).

    python benchmarks/bench_video.py [--codec h264|av1] [--size 64] [--episodes 12] [--lerobot-frames 300]

Two workloads: the chunk-start frames (one frame in 30, what `chunk_features` decodes) and every frame (what the
actor reads). `LeRobotDataset[i]` decodes every camera of frame i, so both sides decode all cameras; its time is
measured on `--lerobot-frames` of the chunk-start indices and given per frame. Targets (issue 15): at least 5x the
frames/s of `LeRobotDataset[i]`, and within 2x of the sequential decode."""
import argparse, tempfile, time
from pathlib import Path
import numpy as np
from advguide.synth import SynthConfig, make_synth
from advguide.data import load_chunks
from advguide.video import decode_frames, video_cameras, video_files
from advguide.data import read_info
from timing import best_of




def sequential(paths) -> int:
    "Decode every frame of every file once, in order, with torchcodec (batches of 256); the frame count."
    from torchcodec.decoders import VideoDecoder
    n = 0
    for p in paths:
        dec = VideoDecoder(str(p), seek_mode="approximate")
        for b in range(0, dec.metadata.num_frames, 256):
            n += len(dec.get_frames_in_range(b, min(b + 256, dec.metadata.num_frames)).data)
    return n


def lerobot(ds, index, cams) -> int:
    "LeRobotDataset[i] on `index`; every camera decoded."
    for i in index:
        item = ds[int(i)]
        assert all(c in item for c in cams)
    return len(index) * len(cams)


def main(codec: str, size: int, episodes: int, lr_frames: int):
    root = Path(tempfile.mkdtemp()) / f"bench_{codec}"
    k = episodes // 3
    t0 = time.perf_counter()
    make_synth(root, SynthConfig(n_demo=episodes - 2 * k, n_rollout=k, n_takeover=k, image_size=size), video=codec)
    info = read_info(root)
    cams, n = video_cameras(info), info["total_frames"]
    paths = sorted(set(video_files(root).path))
    print(f"dataset: {codec} {size}x{size}, {episodes} episodes, {n} frames x {len(cams)} cameras in {len(paths)} files "
          f"(written in {time.perf_counter() - t0:.1f} s)")
    starts = load_chunks(root, chunk_len=30, source="demo", success=True)["index"].to_numpy()
    every = np.arange(n)
    ours = lambda idx: sum(len(decode_frames(root, idx, c, display=False)[0]) for c in cams)
    t_seq, n_seq = best_of(lambda: sequential(paths))
    t_cs, n_cs = best_of(lambda: ours(starts))
    t_all, n_all = best_of(lambda: ours(every))
    sub = starts[:lr_frames]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    ds = LeRobotDataset("local/bench", root=root)                                  # opened outside the timing
    t_lr, n_lr = best_of(lambda: lerobot(ds, sub, cams), k=2)
    fps = lambda f, t: f / t
    rows = [("advguide.video, chunk starts", n_cs, t_cs), ("advguide.video, every frame", n_all, t_all),
            ("LeRobotDataset[i], chunk starts", n_lr, t_lr), ("sequential torchcodec decode", n_seq, t_seq)]
    print(f"{'':34s} {'frames':>8s} {'seconds':>8s} {'frames/s':>10s}")
    for name, f, t in rows: print(f"{name:34s} {f:8d} {t:8.3f} {fps(f, t):10.0f}")
    lr = fps(n_lr, t_lr)
    seq = fps(n_seq, t_seq)
    print(f"chunk starts vs LeRobotDataset[i]: {fps(n_cs, t_cs) / lr:.1f}x (target >= 5x)")
    print(f"every frame  vs LeRobotDataset[i]: {fps(n_all, t_all) / lr:.1f}x")
    print(f"every frame  vs sequential decode: {fps(n_all, t_all) / seq:.2f}x of its frames/s (target >= 0.5x)")
    print(f"chunk starts vs sequential decode: {fps(n_cs, t_cs) / seq:.2f}x of its frames/s; "
          f"wall time {t_cs / t_seq:.2f}x of decoding the whole files")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--codec", default="h264", choices=["h264", "av1"])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--lerobot-frames", type=int, default=300)
    a = ap.parse_args()
    main(a.codec, a.size, a.episodes, a.lerobot_frames)
