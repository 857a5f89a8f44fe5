#!/usr/bin/env python3
"""The original MC-Stereo's disparity for one pair, the way its demo computes it
(replicate padding to a multiple of 32, test mode, crop back), saved as a float32
(H, W) .npy: the reference to hold `mcstereo infer --output X.npy` against.

    python convert/reference_disparity.py --repo MC-Stereo/ --checkpoint ckpt.pth \
        --left im0.png --right im1.png --out ref.npy [--iters 32] [--crop TOP LEFT H W] [--float64]

--float64 runs the whole original in float64 (weights, inputs, and the casts
it writes as `.float()`): where its float32 and float64 outputs agree, a crop
has no near-tie that float32 rounding decides, and is fair for judging our
precisions against it.

Requirements as for convert/dump_reference.py."""
import argparse

import numpy as np
import torch

import dump_reference


def in_float64(model):
    """The model, every tensor it creates and its own `.float()` casts in float64."""
    model.double()
    torch.set_default_dtype(torch.float64)
    torch.Tensor.float = lambda self, *args, **kwargs: self.to(torch.float64)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name in ("--repo", "--checkpoint", "--left", "--right", "--out"):
        p.add_argument(name, required=True)
    p.add_argument("--iters", type=int, default=32)
    p.add_argument("--crop", type=int, nargs=4, metavar=("TOP", "LEFT", "H", "W"))
    p.add_argument("--threads", type=int)
    p.add_argument("--float64", action="store_true", help="run the original in float64")
    a = p.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.topk = dump_reference.stable_topk
    model = dump_reference.build_model(a.repo, a.checkpoint)
    if a.float64:
        in_float64(model)
    from core.utils.utils import InputPadder
    left = dump_reference.load_image(a.left, a.crop).to(torch.get_default_dtype())
    right = dump_reference.load_image(a.right, a.crop).to(torch.get_default_dtype())
    padder = InputPadder(left.shape, divis_by=32)
    left, right = padder.pad(left, right)
    with torch.no_grad():
        _, disp = model(left, right, iters=a.iters, test_mode=True)
    np.save(a.out, padder.unpad(disp).squeeze().numpy().astype(np.float32))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
