"""Checkpoints of the architectures the original's flags build (ResNet
encoders, 1 or 2 GRU levels, another hidden width) load from a plain file,
their architecture read off the keys, and give the original's disparity on
the dumps in tests/fixtures/variants (see docs/variants.md). The weights are
drawn again from the seed the dumps were made with, by
convert/seeded_weights.py (numpy only), and written as a safetensors file."""

import json
import pathlib
import struct
import sys

import numpy as np
import pytest

import mcstereo

REPO = pathlib.Path(__file__).resolve().parents[2]
FIXTURES = REPO / "tests" / "fixtures" / "variants"
sys.path.insert(0, str(REPO / "convert"))
import seeded_weights  # noqa: E402

SEED = 40
ITERS = 17


def write_safetensors(path, fixture):
    """Every float tensor of the fixture's state_dict.txt, drawn from SEED."""
    header, blobs, offset = {}, [], 0
    for line in (fixture / "state_dict.txt").read_text().splitlines():
        key, rest = line.split(" ", 1)
        shape_text, dtype = rest.rsplit(" ", 1)
        if dtype != "float32":
            continue
        shape = tuple(int(d) for d in shape_text.strip("()").split(",") if d.strip())
        name = key[len("module."):].replace(".norm3.", ".downsample.1.")
        blob = seeded_weights.draw(SEED, name, shape).astype("<f4").tobytes()
        header[key] = {"dtype": "F32", "shape": list(shape), "data_offsets": [offset, offset + len(blob)]}
        blobs.append(blob)
        offset += len(blob)
    text = json.dumps(header).encode()
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text)
        for blob in blobs:
            f.write(blob)


@pytest.mark.parametrize("name", ["resnet-3", "convnext-2", "convnext-1", "resnet-2-h64"])
def test_a_variant_checkpoint_gives_the_original_disparity(tmp_path, name):
    fixture = FIXTURES / name
    weights = tmp_path / f"{name}.safetensors"
    write_safetensors(weights, fixture)
    model = mcstereo.MCStereo.from_pretrained(str(weights))
    image = lambda side: np.load(fixture / f"image_{side}.npy")[0].transpose(1, 2, 0)
    disparity = model.disparity(image("left"), image("right"), iters=ITERS)
    expected = np.load(fixture / "disparity.npy")[0, 0]
    assert disparity.shape == expected.shape
    assert np.abs(disparity - expected).max() <= 1e-3
