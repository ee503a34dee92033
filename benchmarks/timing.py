"""The one timing helper of the benchmark scripts (each imports it from this folder)."""
import time


def best_of(fn, k: int = 3):
    "(the fastest of `k` wall-clock times of `fn()`, in seconds; its last result)."
    ts = []
    for _ in range(k):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return min(ts), out
