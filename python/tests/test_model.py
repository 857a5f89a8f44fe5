"""The model from Python: parity with the original, bit-identity with the CLI,
every input layout, and the errors a user sees."""

import json
import struct

import numpy as np
import pytest
from PIL import Image

import mcstereo
from conftest import cli, crop, dumped, fixture_path, PARITY

# tests/parity.rs: free running within this many pixels of the original.
END_TO_END_MAX_PX = 1e-3


@pytest.mark.parametrize("case, iters", [("case-a", 32), ("case-b", 10)])
def test_parity_with_the_original(model, case, iters):
    disp = model.disparity(crop(case, "left"), crop(case, "right"), iters=iters)
    expected = dumped(case, "disparity")[0, 0]
    assert disp.dtype == np.float32 and disp.shape == expected.shape
    assert np.abs(disp - expected).max() <= END_TO_END_MAX_PX


def test_bit_identical_to_the_cli(model, checkpoint, tmp_path):
    left, right = (fixture_path(PARITY, f"case-b/{s}.png") for s in ("left", "right"))
    out = tmp_path / "cli.npy"
    cli("infer", "--weights", checkpoint, "--left", left, "--right", right,
        "--output", out, "--iters", 3)
    disp = model.disparity(crop("case-b", "left"), crop("case-b", "right"), iters=3)
    assert np.array_equal(np.load(out), disp)


@pytest.fixture(scope="module")
def reference(model):
    """uint8 RGB case-b at 2 iterations: what every other layout must give."""
    return model.disparity(crop("case-b", "left"), crop("case-b", "right"), iters=2)


LAYOUTS = {
    "uint16": lambda a: a.astype(np.uint16) * 257,
    "float32": lambda a: a.astype(np.float32),
    "float64": lambda a: a.astype(np.float64),
    "rgba": lambda a: np.dstack([a, np.full(a.shape[:2], 7, np.uint8)]),
    "non-contiguous": lambda a: np.repeat(a, 2, axis=1)[:, ::2],
    "fortran-order": np.asfortranarray,
    "pil": Image.fromarray,
}


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_every_input_layout_gives_the_uint8_result(model, reference, layout):
    convert = LAYOUTS[layout]
    left, right = convert(crop("case-b", "left")), convert(crop("case-b", "right"))
    assert np.array_equal(model.disparity(left, right, iters=2), reference)


def test_bgr_arrays(model, reference):
    left, right = crop("case-b", "left")[..., ::-1], crop("case-b", "right")[..., ::-1]
    assert np.array_equal(model.disparity(left, right, iters=2, channels="bgr"), reference)


def test_gray_is_the_replicated_image(model):
    gray = [crop("case-b", s)[..., 1] for s in ("left", "right")]
    replicated = [np.dstack([g, g, g]) for g in gray]
    assert np.array_equal(
        model.disparity(*gray, iters=1), model.disparity(*replicated, iters=1)
    )


def test_confidence_and_lr_check_match_the_cli(model, checkpoint, tmp_path):
    left, right = (fixture_path(PARITY, f"case-b/{s}.png") for s in ("left", "right"))
    cli("infer", "--weights", checkpoint, "--left", left, "--right", right, "--iters", 2,
        "--output", tmp_path / "d.npy", "--confidence", tmp_path / "c.npy",
        "--lr-check", "1.0")
    out = model.infer(crop("case-b", "left"), crop("case-b", "right"), iters=2,
                      confidence=True, lr_check=1.0)
    assert np.array_equal(out.disparity, np.load(tmp_path / "d.npy"))
    assert np.array_equal(out.confidence, np.load(tmp_path / "c.npy"))
    assert out.valid.dtype == np.bool_ and out.valid.shape == out.disparity.shape
    assert np.array_equal(np.isinf(out.disparity), ~out.valid)
    assert 0.0 <= out.confidence.min() and out.confidence.max() <= 1.0


def test_infer_without_options_is_disparity(model, reference):
    out = model.infer(crop("case-b", "left"), crop("case-b", "right"), iters=2)
    assert np.array_equal(out.disparity, reference)
    assert out.confidence is None and out.valid is None


def test_repr_names_the_settings(model):
    text = repr(model)
    for part in ("threads=", "precision='split:conv1'", f"isa='{model.isa}'", "max_disp=192"):
        assert part in text, text


@pytest.mark.parametrize("precision", ["f32", "mixed"])
def test_threads_and_precision(checkpoint, precision):
    m = mcstereo.MCStereo.from_pretrained(str(checkpoint), threads=1, precision=precision)
    assert (m.threads, m.precision) == (1, precision)


GOOD = np.zeros((32, 48, 3), np.uint8)

ERRORS = [
    ("wrong ndim", lambda m: m.disparity(GOOD[0, 0], GOOD[0, 0]), ValueError, "shape"),
    ("five channels", lambda m: m.disparity(np.zeros((8, 8, 5), np.uint8),
                                            np.zeros((8, 8, 5), np.uint8)), ValueError, "5"),
    ("mismatched sizes", lambda m: m.disparity(GOOD, GOOD[:16]), ValueError, "one size"),
    ("empty", lambda m: m.disparity(GOOD[:0], GOOD[:0]), ValueError, "empty"),
    ("nan pixel", lambda m: m.disparity(np.full((32, 48, 3), np.nan, np.float32), GOOD),
     ValueError, "left image"),
    ("bad dtype", lambda m: m.disparity(GOOD.astype(np.int8), GOOD), ValueError, "int8"),
    ("iters=0", lambda m: m.disparity(GOOD, GOOD, iters=0), ValueError, "at least 1"),
    ("bad channels", lambda m: m.disparity(GOOD, GOOD, channels="rbg"), ValueError, "rgb"),
    ("negative tolerance", lambda m: m.infer(GOOD, GOOD, lr_check=-1.0), ValueError, "-1"),
]


@pytest.mark.parametrize("name, call, kind, says", ERRORS, ids=[e[0] for e in ERRORS])
def test_bad_inputs_raise_the_right_exception(model, name, call, kind, says):
    with pytest.raises(kind, match=None) as raised:
        call(model)
    assert says in str(raised.value), str(raised.value)


def test_a_missing_checkpoint_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.pth"):
        mcstereo.MCStereo.from_pretrained(tmp_path / "nothing.pth")


def test_a_corrupt_checkpoint_is_a_mcstereo_error(tmp_path):
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(mcstereo.Error, match="bad.pth") as raised:
        mcstereo.MCStereo.from_pretrained(bad)
    assert isinstance(raised.value, RuntimeError)


def test_a_bad_precision_is_a_value_error(checkpoint):
    with pytest.raises(ValueError, match="f16"):
        mcstereo.MCStereo.from_pretrained(checkpoint, precision="f16")


def test_nonfinite_weights_are_refused_unless_allowed(checkpoint, tmp_path):
    folder = tmp_path / "model"
    cli("convert", checkpoint, folder)
    weights = folder / "model.safetensors"
    data = bytearray(weights.read_bytes())
    size = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + size])
    name = min(k for k in header if k != "__metadata__")
    start = 8 + size + header[name]["data_offsets"][0]
    data[start : start + 4] = struct.pack("<f", float("nan"))
    weights.write_bytes(bytes(data))
    with pytest.raises(mcstereo.Error, match=f"{name} holds 1 NaN"):
        mcstereo.MCStereo.from_pretrained(folder)
    model = mcstereo.MCStereo.from_pretrained(folder, allow_nonfinite=True)
    assert model.disparity(crop("case-b", "left"), crop("case-b", "right"), iters=1).shape == (96, 160)
