"""Readers given bytes and file objects (io.BytesIO, open files) read what
they read from a path, and their errors name the source."""

import io

import numpy as np
import pytest

import mcstereo
from conftest import cli, crop

MIDDLEBURY = (
    "cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]\n"
    "cam1=[3979.911 0 1369.115; 0 3979.911 1019.507; 0 0 1]\n"
    "doffs=124.343\nbaseline=193.001\nwidth=2964\nheight=1988\nndisp=270\n"
)


def sources(path):
    """The file at `path` as bytes, a bytearray, an io.BytesIO and an open file."""
    data = path.read_bytes()
    yield from (data, bytearray(data), io.BytesIO(data))
    with open(path, "rb") as f:
        yield f


@pytest.mark.parametrize("ext", ["npy", "pfm", "png"])
def test_read_disparity_of_bytes_and_file_objects_is_that_of_the_path(tmp_path, ext):
    disparity = np.array([[0.5, 1.0, 2.25], [3.0, 64.5, 100.0]], dtype=np.float32)
    path = tmp_path / f"d.{ext}"
    mcstereo.write_disparity(path, disparity)
    expected = mcstereo.read_disparity(path)
    assert np.array_equal(expected, disparity)
    for source in sources(path):
        assert np.array_equal(mcstereo.read_disparity(source), expected), type(source)


def test_a_bad_disparity_from_bytes_names_the_source(tmp_path):
    with pytest.raises(mcstereo.Error, match=r"<bytes>: does not start as a map file"):
        mcstereo.read_disparity(b"not a map")
    path = tmp_path / "cut.pfm"
    mcstereo.write_disparity(path, np.ones((4, 4), dtype=np.float32))
    cut = tmp_path / "named.pfm"
    cut.write_bytes(path.read_bytes()[:-4])
    with open(cut, "rb") as f, pytest.raises(mcstereo.Error, match="named.pfm"):
        mcstereo.read_disparity(f)


def test_a_text_file_object_is_a_type_error(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(MIDDLEBURY)
    with open(path) as f, pytest.raises(TypeError, match="binary mode"):
        mcstereo.Calibration.from_file(f)
    with pytest.raises(TypeError, match="a path"):
        mcstereo.read_disparity(3.5)


def test_calibration_from_bytes_and_file_objects_is_that_of_the_path(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(MIDDLEBURY)
    expected = repr(mcstereo.Calibration.from_file(path))
    assert "focal=3979.911" in expected
    for source in sources(path):
        assert repr(mcstereo.Calibration.from_file(source)) == expected, type(source)
    with pytest.raises(mcstereo.Error, match=r"<bytes>.*baseline"):
        mcstereo.Calibration.from_file(MIDDLEBURY.replace("baseline", "b").encode())


def test_a_checkpoint_from_bytes_gives_the_disparity_of_the_file(model, checkpoint, tmp_path):
    left, right = crop("case-b", "left"), crop("case-b", "right")
    expected = model.disparity(left, right, iters=1)
    folder = tmp_path / "converted"
    cli("convert", checkpoint, folder)
    with open(folder / "model.safetensors", "rb") as safetensors:
        for source in [io.BytesIO(checkpoint.read_bytes()), safetensors]:
            loaded = mcstereo.MCStereo.from_pretrained(source)
            assert np.array_equal(loaded.disparity(left, right, iters=1), expected), source


def test_a_bad_checkpoint_from_bytes_names_the_source():
    with pytest.raises(mcstereo.Error, match=r"weights <bytes>: .*not a zip-format PyTorch checkpoint"):
        mcstereo.MCStereo.from_pretrained(b"garbage, not a checkpoint")
    legacy = io.BytesIO(b"\x80\x02}q\x00.")
    with pytest.raises(mcstereo.Error, match=r"<bytes>: is a legacy"):
        mcstereo.MCStereo.from_pretrained(legacy)
