"""How many of the ConvNeXt GELU inputs take erf's slow tail in mcstereo's GELU
(|x| >= 1.25 sqrt 2, fdlibm's tail), in the original's fnet and cnet, for two sets
of random weights: the original's own init (what bench/compare times) and the
distribution of `mcstereo bench --random-weights` (unit norm scales and layer
scales, every other tensor N(0, 1/fan_in), fan_in the product of the dims after
the first, so biases have unit variance).

    python bench/gelu_tail_fraction.py --repo MC-Stereo --image ../shared/parity/case-a/image_left.npy
"""
import argparse
import math
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "convert"))
import dump_reference  # noqa: E402

NORM_NAMES = ("norm", "stem_1", "downsample.0", "downsample.1")
CONV_NAMES = ("stages_1.downsample.1", "layer.0.downsample.0")


def is_scale(name):
    """The tensors `--random-weights` sets to one (src/checkpoint/weights.rs)."""
    norm_weight = (name.endswith(".weight") and any(n in name for n in NORM_NAMES)
                   and not any(n in name for n in CONV_NAMES))
    return name.endswith("running_var") or name.endswith("gamma") or norm_weight


def random_weights_like_mcstereo(model, seed):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in list(model.named_parameters()) + list(model.named_buffers()):
            if not p.is_floating_point():
                continue
            if is_scale(name):
                p.fill_(1.0)
            else:
                fan_in = max(1, int(np.prod(p.shape[1:])))
                p.copy_(torch.randn(p.shape, generator=g) / math.sqrt(fan_in))


def tail_count(model, image):
    bound, seen = 1.25 * math.sqrt(2), [0, 0]

    def hook(_module, inputs):
        seen[0] += inputs[0].numel()
        seen[1] += int((inputs[0].abs() >= bound).sum())

    hooks = [m.register_forward_pre_hook(hook) for m in model.modules() if isinstance(m, torch.nn.GELU)]
    with torch.no_grad():
        model.fnet(image)
        model.cnet(image)
    for h in hooks:
        h.remove()
    return seen


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repo", required=True, help="a checkout of github.com/MiaoJieF/MC-Stereo")
    p.add_argument("--image", required=True, help=".npy image, (3, H, W) or (1, 3, H, W), 0..255")
    a = p.parse_args()
    image = torch.from_numpy(np.load(a.image)).float().reshape(1, 3, *np.load(a.image).shape[-2:])
    image = 2 * (image / 255.0) - 1
    torch.manual_seed(0)
    model = dump_reference.random_model(a.repo)
    for label, prepare in [("the original's init, seed 0", lambda m: None),
                           ("mcstereo --random-weights", lambda m: random_weights_like_mcstereo(m, 1))]:
        prepare(model)
        n, tail = tail_count(model, image)
        print(f"{label}: {tail} of {n} GELU inputs take the tail ({100 * tail / n:.2f} %)")


if __name__ == "__main__":
    main()
