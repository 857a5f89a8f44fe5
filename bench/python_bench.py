#!/usr/bin/env python3
"""Times `model.disparity` from Python against `mcstereo bench` on the same
checkpoint, sizes, iterations and threads, and reports the ratio: the Python
call should cost what the binary costs (the conversions are a copy or two).
Each of --repeats rounds runs every tool once (order reversed every other
round) and the ratios are medians of the per-round ratios.
With --torch-repo it also times the original PyTorch model in this same
process, on the same images and threads. Also prints the import time, the
load time of the checkpoint and the size of the installed package. Each tool
has one warm-up pass first (the binary, one per round: it is a new process).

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
            tools = {"python": timer(lambda: model.disparity(left, right, iters=a.iters)),
                     "binary": lambda: binary_time(a, h, w, threads)}
            if original:
                tools["torch"] = original(left, right, threads)
            times = rounds(tools, a.repeats)
            median = {name: statistics.median(t) for name, t in times.items()}
            ratio = lambda other: statistics.median(p / o for p, o in zip(times["python"], times[other]))
            row = f"| {size} | {threads} | {median['python']:.3f} | {median['binary']:.3f} | {ratio('binary'):.3f} |"
            if original:
                row += f" {median['torch']:.3f} | {ratio('torch'):.3f} |"
            print(row)


def timer(run):
    """`run` timed, after one warm-up call."""
    run()

    def timed():
        start = time.perf_counter()
        run()
        return time.perf_counter() - start

    return timed


def rounds(tools, count):
    """Seconds of each tool in each of `count` rounds; every round runs every
    tool once, in reverse order every other round, so that a change of load
    on a shared machine falls on both sides of a ratio."""
    times = {name: [] for name in tools}
    for r in range(count):
        order = list(tools) if r % 2 == 0 else list(tools)[::-1]
        for name in order:
            times[name].append(tools[name]())
    return times


def load_original(a):
    """The original model on --weights; returns a function of (left, right,
    threads) that warms it up on that pair and returns a timer of one pass."""
    import numpy as np
    import torch

    sys.path.insert(0, str(REPO / "convert"))
    import dump_reference  # our own loader for the original model

    model = dump_reference.build_model(a.torch_repo, a.weights)

    def as_tensor(x):
        return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))).float()[None]

    def on_pair(left, right, threads):
        torch.set_num_threads(threads)
        l, r = as_tensor(left), as_tensor(right)

        def run():
            with torch.no_grad():
                model(l, r, iters=a.iters, test_mode=True)

        return timer(run)

    return on_pair


def binary_time(a, h, w, threads):
    """One timed pass of `mcstereo bench` (after its own warm-up pass)."""
    args = [a.binary, "bench", "--weights", a.weights, "--height", str(h), "--width", str(w),
            "--iters", str(a.iters), "--threads", str(threads), "--repeats", "1", "--json"]
    done = subprocess.run(args, capture_output=True, text=True, env=dict(os.environ))
    if done.returncode != 0:
        sys.exit(f"{' '.join(args)} failed: {done.stderr}")
    return json.loads(done.stdout.splitlines()[-1])["median_s"]


if __name__ == "__main__":
    main()
