#!/usr/bin/env python3
"""Times `model.disparity` from Python against `mcstereo bench` on the same
checkpoint, sizes, iterations and threads, and reports the ratio: the Python
call should cost what the binary costs (the conversions are a copy or two).
Also prints the import time, the load time of the checkpoint and the size of
the installed package. Medians of --repeats runs after one warm-up each.

    python bench/python_bench.py --weights ../shared/parity/case-a/checkpoint.pth \\
        --sizes 128x256 384x1248 --threads 1 2 --iters 32 --repeats 3

Run it with the venv that holds the installed wheel (.ci/python makes one)."""
import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", required=True)
    p.add_argument("--sizes", nargs="+", default=["128x256", "384x1248"])
    p.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    p.add_argument("--iters", type=int, default=32)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--binary", default=str(REPO / "target" / "release" / "mcstereo"))
    a = p.parse_args()

    start = time.perf_counter()
    import mcstereo
    import numpy as np

    import_s = time.perf_counter() - start
    package = pathlib.Path(mcstereo.__file__).parent
    size_mb = sum(f.stat().st_size for f in package.rglob("*") if f.is_file()) / 2**20
    start = time.perf_counter()
    mcstereo.MCStereo.from_pretrained(a.weights)
    load_s = time.perf_counter() - start
    print(f"import {import_s:.3f} s, load {load_s:.3f} s, installed package {size_mb:.1f} MiB")

    rng = np.random.default_rng(0)
    print("| size | threads | Python s | binary s | Python / binary |")
    print("|---|---|---|---|---|")
    for size in a.sizes:
        h, w = map(int, size.split("x"))
        left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        right = np.clip(left.astype(np.int16) + 3, 0, 255).astype(np.uint8)
        for threads in a.threads:
            model = mcstereo.MCStereo.from_pretrained(a.weights, threads=threads)
            model.disparity(left, right, iters=a.iters)
            times = []
            for _ in range(a.repeats):
                start = time.perf_counter()
                model.disparity(left, right, iters=a.iters)
                times.append(time.perf_counter() - start)
            ours = statistics.median(times)
            binary = binary_median(a, h, w, threads)
            print(f"| {size} | {threads} | {ours:.3f} | {binary:.3f} | {ours / binary:.3f} |")


def binary_median(a, h, w, threads):
    args = [a.binary, "bench", "--weights", a.weights, "--height", str(h), "--width", str(w),
            "--iters", str(a.iters), "--threads", str(threads), "--repeats", str(a.repeats), "--json"]
    done = subprocess.run(args, capture_output=True, text=True, env=dict(os.environ))
    if done.returncode != 0:
        sys.exit(f"{' '.join(args)} failed: {done.stderr}")
    return json.loads(done.stdout.splitlines()[-1])["median_s"]


if __name__ == "__main__":
    main()
