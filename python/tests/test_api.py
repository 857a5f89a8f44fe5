"""The API as a new user meets it: each mistake raises what the README says,
before any work, and the small things (repr, __version__, the callback's
numbering) are what Python code expects."""

import importlib.metadata
import pathlib

import numpy as np
import pytest
from PIL import Image

import mcstereo
from conftest import crop

GOOD = np.zeros((32, 48, 3), np.uint8)


@pytest.mark.parametrize("source", ["run/convx", "./convx", "~/convx", "a/b/c", "x.safetensors",
                                    "someone/config.json"])
def test_a_missing_local_path_is_file_not_found_never_the_hub(tmp_path, monkeypatch, source):
    (tmp_path / "run").mkdir()
    monkeypatch.chdir(tmp_path)
    # A hub request would fail here with a connection error, not FileNotFoundError.
    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")
    with pytest.raises(FileNotFoundError) as raised:
        mcstereo.MCStereo.from_pretrained(source)
    assert raised.value.filename == source, raised.value
    assert "does not exist" in str(raised.value), raised.value


@pytest.mark.parametrize("iters", [-1, 2**64, -(2**70)])
def test_out_of_range_iters_are_a_value_error(model, iters):
    with pytest.raises(ValueError, match="iters") as raised:
        model.disparity(GOOD, GOOD, iters=iters)
    assert not isinstance(raised.value, OverflowError)
    with pytest.raises(ValueError, match="iters"):
        model.infer(GOOD, GOOD, iters=iters)


def test_a_float_iters_is_a_type_error(model):
    with pytest.raises(TypeError, match="iters"):
        model.disparity(GOOD, GOOD, iters=2.5)


@pytest.mark.parametrize("threads", [-1, 2**64])
def test_out_of_range_threads_are_a_value_error(checkpoint, threads):
    with pytest.raises(ValueError, match="threads"):
        mcstereo.MCStereo.from_pretrained(checkpoint, threads=threads)


NOT_IMAGES = [
    ("a str path", "im0.png", "path"),
    ("a pathlib path", pathlib.Path("im0.png"), "path"),
    ("bytes", b"\x89PNG\r\n", "io.BytesIO"),
    ("None", None, "None"),
    ("a number", 3.0, "float"),
]


@pytest.mark.parametrize("name, value, says", NOT_IMAGES, ids=[n for n, _, _ in NOT_IMAGES])
def test_what_is_not_an_image_is_a_type_error_saying_what_is_expected(model, name, value, says):
    with pytest.raises(TypeError) as raised:
        model.disparity(value, GOOD)
    message = str(raised.value)
    assert message.startswith("left image") and says in message, message
    assert "(H, W, 3)" in message and "PIL image" in message, message
    with pytest.raises(TypeError, match="right image"):
        model.infer(GOOD, value)


def test_an_array_of_another_rank_is_a_value_error_naming_its_shape(model):
    with pytest.raises(ValueError, match=r"left image has shape \(2, 32, 48, 3\): expected"):
        model.disparity(np.zeros((2, 32, 48, 3), np.uint8), GOOD)
    with pytest.raises(ValueError, match=r"right image has shape \(48,\)"):
        model.disparity(GOOD, GOOD[0, :, 0])
    with pytest.raises(ValueError, match=r"a disparity map is \(H, W\), got shape \(\)"):
        mcstereo.metrics(np.float32(3.0), np.zeros((2, 2), np.float32))


def test_a_mask_of_another_shape_is_refused():
    disp = np.zeros((2, 3), np.float32)
    with pytest.raises(ValueError, match=r"valid has shape \(3, 2\) but the disparity \(2, 3\)"):
        mcstereo.metrics(disp, disp, valid=np.ones((3, 2), bool))


def test_a_float_image_scaled_to_0_1_is_refused_with_how_to_scale_it(model):
    scaled = np.full((32, 48, 3), 0.5, np.float32)
    scaled[0, 0] = 1.0
    with pytest.raises(ValueError, match="left image") as raised:
        model.disparity(scaled, GOOD)
    assert "multiply it by 255" in str(raised.value), str(raised.value)
    # The same pixels on the 0..255 scale run.
    assert model.disparity(scaled * 255, GOOD.astype(np.float64), iters=1).shape == (32, 48)


def test_a_callback_that_cannot_be_called_is_refused_before_the_work(model):
    calls = []

    class Image2:
        def __array__(self, dtype=None, copy=None):
            calls.append("converted")
            return GOOD

    with pytest.raises(TypeError, match="callback must be callable"):
        model.disparity(Image2(), GOOD, iters=1, callback=5)
    assert calls == [], "the images were converted before the callback was checked"


def test_the_callback_is_called_after_each_iteration_up_to_n_of_n(model):
    """Passes once the library calls progress after each iteration (the api branch)."""
    left, right = crop("case-b", "left"), crop("case-b", "right")
    seen = []
    model.disparity(left, right, iters=3, callback=lambda i, n: seen.append((i, n)))
    assert seen == [(1, 3), (2, 3), (3, 3)]


def test_repr_is_python_syntax(model):
    text = repr(model)
    assert f"precision='{model.precision}'" in text and f"isa='{model.isa}'" in text, text
    out = model.infer(GOOD, GOOD, iters=1, confidence=True)
    assert repr(out) == "Inference(shape=(32, 48), confidence=True, valid=False)"
    calib = mcstereo.Calibration(focal=1000.0, baseline=200.0, cx=370.0, cy=250.5)
    assert repr(calib) == "Calibration(focal=1000.0, baseline=200.0, cx=370.0, cy=250.5, doffs=0.0)"


def test_version_is_the_installed_package_version():
    assert mcstereo.__version__ == importlib.metadata.version("mcstereo")
    assert "__version__" in mcstereo.__all__
