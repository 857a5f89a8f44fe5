#!/usr/bin/env python3
"""How each of our precisions agrees with the original on crops of a real pair,
and which crops are fair to judge that on.

For every crop the original runs twice (convert/reference_disparity.py, in
float32 and with --float64). A crop is *stable* when those two agree on every
pixel to 0.01 px: no top-K pick there is decided by float32 rounding. Then
`mcstereo infer` runs at each precision on the same PNGs, and each output is
held against the original's float32 one (the table; the JSON also has each
against the float64 one).

    python bench/precision_crops.py --repo MC-Stereo --checkpoint ckpt.pth \
        --pair ../shared/data/middlebury/Motorcycle --mcstereo target/release/mcstereo \
        [--precisions f64 mixed f32 split:conv1,volume ...] [--crops TOP,LEFT,H,W,ITERS ...] \
        [--cases ../shared/parity/case-a ...] [--cache DIR] [--isa avx2] [--json-out FILE]

--cases adds parity cases: their left.png/right.png at the manifest's
iterations, held against the dump's disparity (the original's float32) and
the original's float64 run. --cache keeps the original's outputs (they do not
depend on our precision) in DIR, keyed by crop and iterations, so a study of
many precisions runs the original once. --isa sets MCSTEREO_ISA for our runs.
--json-out appends each row as it is measured (a long study keeps what it
has). Needs torch and timm (as convert/reference_disparity.py) and Pillow.
Both programs run on 1 thread. Prints a markdown table."""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
REFERENCE = os.path.join(HERE, "..", "convert", "reference_disparity.py")

# (top, left, height, width), iterations: sizes from a patch to the whole
# quarter-size Middlebury image, and iteration counts in all three stages.
CROPS = [
    ((37, 51, 101, 203), 7),
    ((200, 250, 150, 300), 20),
    ((0, 0, 128, 256), 32),
    ((300, 400, 192, 320), 12),
    ((150, 100, 200, 400), 16),
    ((50, 350, 160, 390), 24),
    ((100, 0, 250, 741), 32),
    ((0, 0, 500, 741), 8),
]

TOLERANCE_PX = 0.01


def parse_crop(text):
    values = [int(v) for v in text.split(",")]
    if len(values) != 5:
        raise argparse.ArgumentTypeError(f"want TOP,LEFT,H,W,ITERS, got {text!r}")
    return tuple(values[:4]), values[4]


def cut(pair, crop, folder):
    """The crop of both images as PNGs in `folder`: both programs read these."""
    top, left, h, w = crop
    paths = []
    for name in ("im0.png", "im1.png"):
        img = Image.open(os.path.join(pair, name)).convert("RGB")
        path = os.path.join(folder, name)
        img.crop((left, top, left + w, top + h)).save(path)
        paths.append(path)
    return paths


def original(a, left, right, iters, out, float64):
    """The original's output, from the cache when it has it."""
    if a.cache:
        out = os.path.join(a.cache, os.path.basename(out))
        if os.path.exists(out):
            return np.load(out)
    cmd = [sys.executable, REFERENCE, "--repo", a.repo, "--checkpoint", a.checkpoint,
           "--left", left, "--right", right, "--out", out, "--iters", str(iters), "--threads", "1"]
    subprocess.run(cmd + (["--float64"] if float64 else []), check=True, capture_output=True)
    return np.load(out)


def ours(a, left, right, iters, out, precision):
    cmd = [a.mcstereo, "infer", "--weights", a.checkpoint, "--left", left, "--right", right,
           "--output", out, "--iters", str(iters), "--threads", "1", "--precision", precision]
    env = dict(os.environ, **({"MCSTEREO_ISA": a.isa} if a.isa else {}))
    subprocess.run(cmd, check=True, capture_output=True, env=env)
    return np.load(out)


def agreement(x, ref):
    d = np.abs(x.astype(np.float64) - ref.astype(np.float64))
    return {"within": float((d <= TOLERANCE_PX).mean()), "max": float(d.max())}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name in ("--repo", "--checkpoint", "--pair", "--mcstereo"):
        p.add_argument(name, required=True)
    p.add_argument("--precisions", nargs="+", default=["f64", "mixed", "f32"])
    p.add_argument("--crops", nargs="*", type=parse_crop, default=CROPS,
                   help="TOP,LEFT,H,W,ITERS each (default: the list in this file)")
    p.add_argument("--cases", nargs="*", default=[], help="parity case folders")
    p.add_argument("--cache", help="folder for the original's outputs")
    p.add_argument("--isa", help="MCSTEREO_ISA for our runs (default: the best tier)")
    p.add_argument("--json-out", help="JSON lines, appended row by row")
    a = p.parse_args()
    if a.cache:
        os.makedirs(a.cache, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, left, right, iters, ref32, ref64 in inputs(a, tmp):
            row = {"input": name, "iters": iters, "isa": a.isa or "best",
                   "original_f32_vs_f64": agreement(ref32, ref64)}
            for precision in a.precisions:
                out = ours(a, left, right, iters, os.path.join(tmp, "ours.npy"), precision)
                row[precision] = agreement(out, ref32)
                row[precision + "_vs_original_f64"] = agreement(out, ref64)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
            if a.json_out:
                with open(a.json_out, "a") as f:
                    f.write(json.dumps(row) + "\n")
    print_table(rows, a.precisions)


def inputs(a, tmp):
    """(name, left, right, iterations, original f32, original f64) for each
    crop, then each case; the PNGs lie in `tmp` until the next one."""
    for crop, iters in a.crops:
        left, right = cut(a.pair, crop, tmp)
        key = "_".join(map(str, crop + (iters,)))
        ref32 = original(a, left, right, iters, os.path.join(tmp, f"{key}_f32.npy"), False)
        ref64 = original(a, left, right, iters, os.path.join(tmp, f"{key}_f64.npy"), True)
        yield ", ".join(map(str, crop)), left, right, iters, ref32, ref64
    for case in a.cases:
        name = os.path.basename(os.path.normpath(case))
        with open(os.path.join(case, "manifest.json")) as f:
            iters = json.load(f)["iters"]
        left, right = (os.path.join(case, n) for n in ("left.png", "right.png"))
        ref32 = np.load(os.path.join(case, "disparity.npy")).squeeze()
        ref64 = original(a, left, right, iters, os.path.join(tmp, f"{name}_f64.npy"), True)
        yield name, left, right, iters, ref32, ref64


def cell(r):
    return f"{100 * r['within']:.2f} % ({r['max']:.1e})"


def print_table(rows, precisions):
    print("| crop (top, left, h, w) or case | iterations | original f32 vs f64 | stable | "
          + " | ".join(f"ours {p}" for p in precisions) + " |")
    print("|---" * (4 + len(precisions)) + "|")
    for r in rows:
        stable = r["original_f32_vs_f64"]["within"] == 1.0
        cells = [r["input"], str(r["iters"]), cell(r["original_f32_vs_f64"]),
                 "yes" if stable else "no"] + [cell(r[p]) for p in precisions]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
