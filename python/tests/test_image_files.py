"""Image files as PIL writes them, one per kind: each that mcstereo reads
decodes to PIL's pixels, and each it refuses says what to do. (JPEG is left
out of the pixel check: its decoders differ by a level here and there; the
kinds PIL cannot write, premultiplied TIFFs among them, are crafted in the
Rust tests of src/io.)

The pixels are compared through the model: `mcstereo infer` on the two files
must give, bit for bit, the disparity the binding gives for PIL's decoded
arrays, so any sample decoded differently from PIL fails the test.
"""

import subprocess

import numpy as np
import pytest
from PIL import Image

from conftest import cli, crop, BINARY

ITERS = 1


def as_16_bit(image):
    """16-bit gray from the green channel, spread over 0..65535."""
    return Image.fromarray((np.asarray(image)[..., 1].astype(np.uint16) * 257 + 3))


def rotated_exif():
    exif = Image.Exif()
    exif[274] = 6  # Orientation: rotate 90
    return exif


# name: (how the pair is made from the RGB crop, PIL's save options)
READ = {
    "rgb.png": (lambda im: im, {}),
    "palette.png": (lambda im: im.quantize(64), {}),
    "gray16.png": (as_16_bit, {}),
    "gray_alpha.png": (lambda im: im.convert("LA"), {}),
    "rgb.bmp": (lambda im: im, {}),
    "gray.pgm": (lambda im: im.convert("L"), {}),
    "rgb.ppm": (lambda im: im, {}),
    "lzw.tif": (lambda im: im, {"compression": "tiff_lzw"}),
    "deflate.tif": (lambda im: im, {"compression": "tiff_adobe_deflate"}),
    "gray16.tif": (as_16_bit, {}),
    "bigtiff.tif": (lambda im: im, {"big_tiff": True}),
}

# name: (how the file is made, what the refusal must say)
REFUSED = {
    "palette.tif": (lambda im: im.quantize(64), {}, "palette (indexed-colour) TIFFs are not supported"),
    "orientation-6.jpg": (lambda im: im, {"exif": rotated_exif()}, "orientation tag says Rotate90"),
    "orientation-6.tif": (lambda im: im, {"tiffinfo": {274: 6}}, "orientation tag says Rotate90"),
}


def write_pair(tmp_path, name, make, options):
    paths = []
    for side in ("left", "right"):
        path = tmp_path / f"{side}-{name}"
        make(Image.fromarray(crop("case-b", side))).save(path, **options)
        paths.append(path)
    return paths


@pytest.mark.parametrize("name", sorted(READ))
def test_each_kind_decodes_to_pils_pixels(model, checkpoint, tmp_path, name):
    make, options = READ[name]
    left, right = write_pair(tmp_path, name, make, options)
    out = tmp_path / "cli.npy"
    cli("infer", "--weights", checkpoint, "--left", left, "--right", right,
        "--output", out, "--iters", ITERS)
    # What PIL shows: palette colours, gray without its alpha, 16 bits kept.
    arrays = []
    for path in (left, right):
        with Image.open(path) as image:
            if image.mode in ("P", "LA"):
                image = image.convert("RGB")
            arrays.append(np.asarray(image))
    expected = model.disparity(*arrays, iters=ITERS)
    assert np.array_equal(np.load(out), expected)


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_each_refused_kind_says_what_to_do(checkpoint, tmp_path, name):
    make, options, message = REFUSED[name]
    left, right = write_pair(tmp_path, name, make, options)
    out = tmp_path / "cli.npy"
    done = subprocess.run(
        [str(BINARY), "infer", "--weights", str(checkpoint), "--left", str(left),
         "--right", str(right), "--output", str(out), "--iters", str(ITERS)],
        capture_output=True, text=True,
    )
    assert done.returncode == 1, done.stderr
    assert message in done.stderr and "left-" + name in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not out.exists()
