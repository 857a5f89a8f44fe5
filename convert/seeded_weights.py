"""Random weights that Python and Rust draw alike, tensor by tensor, from a seed.

The variant parity fixtures (tests/fixtures/variants) are too large to commit
with their checkpoints (the update blocks alone hold ~60 MB of float32), so
the Rust tests draw the same weights again: tests/common/seeded.rs is the
twin of this file and must stay in step with it.

Every value is counter-based: value i of the tensor `key` comes from
splitmix64(seed ^ fnv1a64(key), i), as a uniform u in [0, 1) with 53 bits,
mapped to [lo, hi) in float64, cast to float32 and rounded to the nearest
bfloat16 (ties to even), so every step is exact IEEE arithmetic that both
languages compute bit for bit. The spreads follow ../shared/parity/README.md
with uniform draws (a normal's spread given as the uniform of that standard
deviation):
- conv and linear weights: PyTorch's default bound, +-1/sqrt(fan_in);
- biases: std 0.05; norm weights: 1 + std 0.2; running means: std 0.2;
  running variances: 0.5..2.0; ConvNeXt gamma: 0.2..1.0;
- both tensors of each local_cost_head.conv2 times 0.02.
"""
import math

import numpy as np

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
SQRT3 = math.sqrt(3.0)


def fnv1a64(text):
    h = 0xCBF29CE484222325
    for byte in text.encode():
        h = ((h ^ byte) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def splitmix64(state, n):
    with np.errstate(over="ignore"):
        z = np.uint64(state) + GOLDEN * np.arange(1, n + 1, dtype=np.uint64)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def to_bfloat16_exact(x64):
    bits = x64.astype(np.float32).view(np.uint32)
    bits = (bits + np.uint32(0x7FFF) + ((bits >> np.uint32(16)) & np.uint32(1))) & np.uint32(0xFFFF0000)
    return bits.view(np.float32)


def is_norm(key):
    layer = key.rsplit(".", 1)[0]
    return any(part.startswith("norm") for part in layer.split(".")) or layer.endswith(
        ("stem_1", "stages_1.downsample.0", "downsample.1"))


def spread(key, shape):
    """(lo, hi) of the uniform draw for the tensor `key` of `shape`."""
    name = key.rsplit(".", 1)[-1]
    if name == "running_var":
        return 0.5, 2.0
    if name == "running_mean":
        return -0.2 * SQRT3, 0.2 * SQRT3
    if name == "gamma":
        return 0.2, 1.0
    if len(shape) == 1 and name == "weight" and is_norm(key):
        return 1.0 - 0.2 * SQRT3, 1.0 + 0.2 * SQRT3
    if name == "bias":
        lo, hi = -0.05 * SQRT3, 0.05 * SQRT3
    else:
        fan_in = int(np.prod(shape[1:]))
        bound = 1.0 / math.sqrt(fan_in)
        lo, hi = -bound, bound
    if ".local_cost_head.conv2." in "." + key:
        lo, hi = 0.02 * lo, 0.02 * hi
    return lo, hi


def draw(seed, key, shape):
    """The float32 tensor `key` (no `module.` prefix) of `shape`."""
    n = int(np.prod(shape))
    u = (splitmix64(seed ^ fnv1a64(key), n) >> np.uint64(11)).astype(np.float64) * 2.0 ** -53
    lo, hi = spread(key, shape)
    return to_bfloat16_exact(lo + (hi - lo) * u).reshape(shape)


def fill(model, seed):
    """Every float parameter and buffer of `model` drawn from `seed`."""
    import torch
    with torch.no_grad():
        for key, t in model.state_dict().items():
            if t.is_floating_point():
                t.copy_(torch.from_numpy(draw(seed, key, tuple(t.shape))))
