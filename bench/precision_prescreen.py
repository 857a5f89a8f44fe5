#!/usr/bin/env python3
"""A cheap pre-screen of precisions: `mcstereo verify` on a parity dump
(teacher forcing, so each stage gets the original's inputs) for each, and the
relative L2 error of `fnet` (the worse of left and right) and of the
correlation volume against the original's float32 dumps, one JSON line per
precision (the input of bench/precision_split_table.py --prescreen). The
volume is formed from the dumped features, so its error shows only the dtype
of its own sums.

    python bench/precision_prescreen.py --mcstereo target/release/mcstereo \\
        --dumps ../shared/parity/case-a --isa avx2 --precisions f64 f32 split:conv1 ... >> FILE.jsonl

Runs on 1 thread."""
import argparse
import json
import os
import subprocess

STAGES = {"fnet left": "fnet", "fnet right": "fnet", "correlation volume": "volume"}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name in ("--mcstereo", "--dumps", "--isa"):
        p.add_argument(name, required=True)
    p.add_argument("--precisions", nargs="+", required=True)
    a = p.parse_args()
    env = dict(os.environ, MCSTEREO_ISA=a.isa)
    weights = os.path.join(a.dumps, "checkpoint.pth")
    for precision in a.precisions:
        cmd = [a.mcstereo, "verify", "--dumps", a.dumps, "--weights", weights, "--threads", "1",
               "--precision", precision]
        # verify exits 1 when a pick differs; its rows are printed either way.
        out = subprocess.run(cmd, capture_output=True, text=True, env=env).stdout
        errors = {}
        for line in out.splitlines():
            for stage, key in STAGES.items():
                if line.startswith(stage + " "):
                    rel_l2 = float(line[len(stage):].split()[0])
                    errors[key] = max(errors.get(key, 0.0), rel_l2)
        if set(errors) != set(STAGES.values()):
            raise SystemExit(f"{precision}: no fnet or volume row in:\n{out}")
        print(json.dumps({"precision": precision, "isa": a.isa, "fnet_rel_l2": errors["fnet"],
                          "volume_rel_l2": errors["volume"]}), flush=True)


if __name__ == "__main__":
    main()
