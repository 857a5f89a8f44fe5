#!/usr/bin/env python3
"""Times `model.disparity` from Python against `mcstereo bench` on the same
checkpoint, sizes, iterations and threads, and reports the ratio: the Python
call should cost what the binary costs (the conversions are a copy or two).
With --torch-repo it also times the original PyTorch model in this same
process, on the same images and threads. Also prints the import time, the
load time of the checkpoint and the size of the installed package. Medians of
--repeats runs after one warm-up each.

    python bench/python_bench.py --weights ../shared/parity/case-a/checkpoint.pth \\
        --sizes 128x256 384x1248 --threads 1 2 --iters 32 --repeats 3 \\
        [--torch-repo PATH/TO/MC-Stereo]

Run it with the venv that holds the installed wheel (.ci/python makes one);
--torch-repo also needs torch, timm==0.5.4, opt_einsum and scipy there (see
convert/dump_reference.py). Sizes must be multiples of 32 for the original."""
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
    p.add_argument("--torch-repo", help="a checkout of github.com/MiaoJieF/MC-Stereo")
    a = p.parse_args()
    original = load_original(a) if a.torch_repo else None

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
    torch_head = (" PyTorch s | Python / PyTorch |", "---|---|") if original else ("", "")
    print("| size | threads | Python s | binary s | Python / binary |" + torch_head[0])
    print("|---|---|---|---|---|" + torch_head[1])
    for size in a.sizes:
        h, w = map(int, size.split("x"))
        left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        right = np.clip(left.astype(np.int16) + 3, 0, 255).astype(np.uint8)
        for threads in a.threads:
            model = mcstereo.MCStereo.from_pretrained(a.weights, threads=threads)
            ours = median_time(a.repeats, lambda: model.disparity(left, right, iters=a.iters))
            binary = binary_median(a, h, w, threads)
            row = f"| {size} | {threads} | {ours:.3f} | {binary:.3f} | {ours / binary:.3f} |"
            if original:
                theirs = original(left, right, threads)
                row += f" {theirs:.3f} | {ours / theirs:.3f} |"
            print(row)


def median_time(repeats, run):
    """The median of `repeats` timed calls of `run`, after one warm-up call."""
    run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def load_original(a):
    """The original model on --weights; returns a timer of one pair."""
    import numpy as np
    import torch

    sys.path.insert(0, str(REPO / "convert"))
    import dump_reference  # our own loader for the original model

    model = dump_reference.build_model(a.torch_repo, a.weights)

    def timed(left, right, threads):
        torch.set_num_threads(threads)
        as_tensor = lambda x: torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))).float()[None]
        l, r = as_tensor(left), as_tensor(right)
        with torch.no_grad():
            return median_time(a.repeats, lambda: model(l, r, iters=a.iters, test_mode=True))

    return timed


def binary_median(a, h, w, threads):
    args = [a.binary, "bench", "--weights", a.weights, "--height", str(h), "--width", str(w),
            "--iters", str(a.iters), "--threads", str(threads), "--repeats", str(a.repeats), "--json"]
    done = subprocess.run(args, capture_output=True, text=True, env=dict(os.environ))
    if done.returncode != 0:
        sys.exit(f"{' '.join(args)} failed: {done.stderr}")
    return json.loads(done.stdout.splitlines()[-1])["median_s"]


if __name__ == "__main__":
    main()
