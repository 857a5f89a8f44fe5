#!/usr/bin/env python3
"""Frame after frame from Python: one model, `model.disparity` on N consecutive
random pairs of one size, no warm-up; prints the first frame's seconds, the
median and the p99 of the rest, as `mcstereo bench --frames N` does for the
binary (same nearest-rank p99).

    python bench/python_frames.py --weights ../shared/parity/case-a/checkpoint.pth \\
        --size 480x640 --iters 8 --threads 2 --frames 8 [--json]

Run it with the venv that holds the installed wheel (.ci/python makes one)."""
import argparse
import json
import math
import time


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", required=True)
    p.add_argument("--size", default="480x640")
    p.add_argument("--iters", type=int, default=8)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    if a.frames < 2:
        p.error("--frames needs the first frame and at least one more")
    import mcstereo
    import numpy as np

    h, w = map(int, a.size.split("x"))
    model = mcstereo.MCStereo.from_pretrained(a.weights, threads=a.threads)
    rng = np.random.default_rng(0)
    times = []
    for _ in range(a.frames):
        left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        right = np.clip(left.astype(np.int16) + 3, 0, 255).astype(np.uint8)
        start = time.perf_counter()
        model.disparity(left, right, iters=a.iters)
        times.append(time.perf_counter() - start)
    rest = sorted(times[1:])
    summary = {"size": a.size, "iters": a.iters, "threads": a.threads, "frames": a.frames,
               "first_s": times[0], "median_s": rest[len(rest) // 2],
               "p99_s": rest[math.ceil(len(rest) * 99 / 100) - 1]}
    if a.json:
        print(json.dumps(summary))
    else:
        print(f"{a.size}, {a.iters} iterations, {a.frames} frames: first {summary['first_s']:.3f} s; "
              f"the other {a.frames - 1}: median {summary['median_s']:.3f} s, p99 {summary['p99_s']:.3f} s")


if __name__ == "__main__":
    main()
