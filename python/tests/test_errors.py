"""Library errors become Python exceptions by their kind, as the README lists
them: OSError (FileNotFoundError for a missing file) with errno and filename,
ValueError for bad values and pairs over the memory, mcstereo.Error for
unusable weights and file contents, and a callback's own exception as raised."""

import errno

import numpy as np
import pytest

import mcstereo

from conftest import crop


def test_a_missing_checkpoint_is_file_not_found_with_errno_and_filename(tmp_path):
    missing = tmp_path / "nothing.pth"
    with pytest.raises(FileNotFoundError) as raised:
        mcstereo.MCStereo.from_pretrained(missing)
    assert raised.value.errno == errno.ENOENT
    assert raised.value.filename == str(missing)


def test_a_missing_calibration_is_file_not_found_with_its_filename():
    with pytest.raises(FileNotFoundError) as raised:
        mcstereo.Calibration.from_file("/no/such/calib.txt")
    assert raised.value.filename == "/no/such/calib.txt"


def test_a_write_that_fails_is_an_os_error_with_errno_and_filename(tmp_path):
    target = tmp_path / "no" / "such" / "d.npy"
    with pytest.raises(OSError) as raised:
        mcstereo.write_disparity(target, np.ones((2, 2), np.float32))
    assert raised.value.errno is not None, raised.value
    assert raised.value.filename is not None and "no" in raised.value.filename, raised.value
    assert not isinstance(raised.value, mcstereo.Error)


def test_bad_parameters_are_value_errors(model, checkpoint):
    left = crop("case-b", "left")
    with pytest.raises(ValueError, match="at least 1"):
        model.disparity(left, left, iters=0)
    with pytest.raises(ValueError, match="f16"):
        mcstereo.MCStereo.from_pretrained(checkpoint, precision="f16")
    with pytest.raises(ValueError, match="threads"):
        mcstereo.MCStereo.from_pretrained(checkpoint, threads=0)


def test_unusable_weights_and_files_are_mcstereo_errors(tmp_path):
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(mcstereo.Error, match="bad.pth"):
        mcstereo.MCStereo.from_pretrained(bad)
    npy = tmp_path / "d.npy"
    npy.write_bytes(b"\x93NUMPY not really")
    with pytest.raises(mcstereo.Error, match="d.npy"):
        mcstereo.read_disparity(npy)


class Stop(Exception):
    pass


def test_the_callbacks_own_exception_stops_the_run(model):
    left = crop("case-b", "left")
    stop = Stop("enough")

    def callback(i, n):
        raise stop

    with pytest.raises(Stop) as raised:
        model.disparity(left, left, iters=3, callback=callback)
    assert raised.value is stop
