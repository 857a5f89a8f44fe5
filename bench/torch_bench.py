#!/usr/bin/env python3
"""Times the original MC-Stereo (PyTorch, CPU or --device cuda[:N]) the way `mcstereo bench` times ours:
one warm-up forward pass, then REPEATS timed ones, test mode, padded input size.
Prints one JSON line (median_s, min_s, max_s, peak_rss_bytes; on CUDA also
peak_cuda_bytes, and each timed run ends with torch.cuda.synchronize, as CUDA
kernels run asynchronously).

--threads 1,2 times each count in turn within every round (order reversed every
other round, torch.set_num_threads before each run; start the process with
OMP_NUM_THREADS at the largest count) and prints one line per count, the later
ones with the speed-up over the first as the median of the per-round ratios.

Imports the model from a checkout of github.com/MiaoJieF/MC-Stereo (--repo);
see convert/dump_reference.py for the requirements."""
import argparse
import json
import os
import resource
import sys
import time

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "convert"))
import dump_reference  # noqa: E402  (our own loader for the original model)


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repo", required=True)
    p.add_argument("--weights", help=".pth checkpoint; random weights if omitted")
    p.add_argument("--feature_extractor", choices=["convnext", "resnet"], default="convnext",
                   help="the original's flag; with --n_gru_layers and --hidden_dims, the "
                        "architecture of --weights")
    p.add_argument("--n_gru_layers", type=int, choices=[1, 2, 3], default=3)
    p.add_argument("--hidden_dims", type=int, nargs=3, default=[128] * 3)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--iters", type=int, default=32)
    p.add_argument("--threads", default="2", help="a count, or a comma list such as 1,2")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--stages", action="store_true",
                   help="also time each stage (bench/torch_stages.py) at the first thread count")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    a = p.parse_args()
    counts = [int(t) for t in a.threads.split(",")]
    torch.manual_seed(0)
    device = torch.device(a.device)
    flags = {"feature_extractor": a.feature_extractor, "n_gru_layers": a.n_gru_layers,
             "hidden_dims": a.hidden_dims}
    if a.weights:
        model = dump_reference.build_model(a.repo, a.weights, flags)
    elif flags["feature_extractor"] == "convnext" and flags["n_gru_layers"] == 3:
        model = dump_reference.random_model(a.repo)
    else:
        sys.exit("give --weights for an architecture other than the released one")
    model = model.to(device)
    left = (torch.rand(1, 3, a.height, a.width) * 255).to(device)
    right = (torch.rand(1, 3, a.height, a.width) * 255 + 3).clamp(0, 255).to(device)

    def run(threads):
        torch.set_num_threads(threads)
        start = time.perf_counter()
        model(left, right, iters=a.iters, test_mode=True)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return time.perf_counter() - start

    times = {t: [] for t in counts}
    with torch.no_grad():
        for t in counts:
            run(t)
        for r in range(a.repeats):
            for t in (counts if r % 2 == 0 else counts[::-1]):
                times[t].append(run(t))
    if a.stages:
        import torch_stages

        torch.set_num_threads(counts[0])
        stages = torch_stages.profile(model, left, right, a.iters, a.repeats, a.device)
        print(json.dumps({"height": a.height, "width": a.width, "iters": a.iters,
                          "threads": counts[0], "stages": stages}))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    for t in counts:
        line = {"height": a.height, "width": a.width, "iters": a.iters, "threads": t, "device": a.device,
                **summary(times[t], "_s"), "peak_rss_bytes": rss}
        if device.type == "cuda":
            line["peak_cuda_bytes"] = torch.cuda.max_memory_allocated(device)
        if t != counts[0]:
            ratios = [b / o for b, o in zip(times[counts[0]], times[t])]
            line.update(speedup_over_threads=counts[0], **summary(ratios, "", "speedup_"))
        print(json.dumps(line))


def summary(values, suffix, prefix=""):
    values = sorted(values)
    return {f"{prefix}median{suffix}": values[len(values) // 2], f"{prefix}min{suffix}": values[0],
            f"{prefix}max{suffix}": values[-1]}


if __name__ == "__main__":
    main()
