"""Calibrations and metrics are checked by the library, as `mcstereo infer`
and `mcstereo eval` check them, with the same words."""

import subprocess

import numpy as np
import pytest

import mcstereo
from conftest import BINARY, DATA, fixture_path

# Middlebury 2014 Motorcycle's calib.txt, made for the full 2964x1988 images.
CALIB = (
    "cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]\n"
    "cam1=[3979.911 0 1369.115; 0 3979.911 1019.507; 0 0 1]\n"
    "doffs=124.343\nbaseline=193.001\nwidth=2964\nheight=1988\nndisp=270\n"
)
SIZE_REFUSAL = "the calibration is for 2964x1988 images but this one is 741x500"


@pytest.fixture()
def calib_file(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(CALIB)
    return path


def test_a_calibration_for_another_size_is_refused_as_the_cli_refuses_it(
    calib_file, checkpoint, tmp_path
):
    left, right = (fixture_path(DATA, f"middlebury/Motorcycle/{n}") for n in ("im0.png", "im1.png"))
    disp = np.full((500, 741), 40.0, np.float32)
    calib = mcstereo.Calibration.from_file(calib_file)
    for call in (lambda: calib.depth(disp),
                 lambda: calib.point_cloud(disp, np.zeros((500, 741, 3), np.uint8))):
        with pytest.raises(ValueError, match=SIZE_REFUSAL) as raised:
            call()
        assert "rescale=True" in str(raised.value)
    stderr = cli_fails("infer", "--weights", checkpoint, "--left", left, "--right", right,
                       "--iters", 1, "--output", tmp_path / "d.npy", "--calib", calib_file,
                       "--depth", tmp_path / "z.npy")
    assert SIZE_REFUSAL in stderr, stderr


def test_rescale_scales_a_calibration_to_the_maps_size(calib_file):
    disp = np.full((497, 741), 40.0, np.float32)
    z = mcstereo.Calibration.from_file(calib_file, rescale=True).depth(disp)
    # f, doffs scale by 741 / 2964 = 1/4; the baseline does not.
    expected = 3979.911 / 4 * 193.001 / (40.0 + 124.343 / 4)
    assert z[0, 0] == pytest.approx(expected, rel=1e-6)
    full = mcstereo.Calibration.from_file(calib_file).depth(np.full((1988, 2964), 40.0, np.float32))
    assert full[0, 0] == pytest.approx(3979.911 * 193.001 / (40.0 + 124.343), rel=1e-6)


@pytest.mark.parametrize("max_depth", [0.0, -5.0, float("nan"), float("inf")])
def test_a_max_depth_that_is_no_distance_is_refused_as_the_cli_refuses_it(
    max_depth, checkpoint, tmp_path
):
    calib = mcstereo.Calibration(focal=100.0, baseline=2.0, cx=0.0, cy=0.0)
    disp = np.full((4, 6), 10.0, np.float32)
    with pytest.raises(ValueError) as raised:
        calib.point_cloud(disp, np.zeros((4, 6, 3), np.uint8), max_depth=max_depth)
    words = f"the maximum depth must be finite and > 0, got {max_depth:g}".replace("nan", "NaN")
    assert str(raised.value) == words
    left = fixture_path(DATA, "middlebury/Motorcycle/im0.png")
    stderr = cli_fails("infer", "--weights", checkpoint, "--left", left, "--right", left,
                       "--output", tmp_path / "d.npy", "--focal", 100, "--baseline", 2,
                       "--ply", tmp_path / "p.ply", f"--max-depth={max_depth}")
    assert words in stderr, stderr


def test_metrics_count_non_finite_predictions_as_eval_does():
    gt = np.array([[10.0, 20.0, 30.0, np.inf]], np.float32)
    pred = np.array([[10.5, np.nan, np.inf, np.nan]], np.float32)
    m = mcstereo.metrics(pred, gt)
    # Two pixels with a valid ground truth have no finite prediction; the
    # pixel without a ground truth is not counted.
    assert (m["valid_pixels"], m["non_finite_predictions"]) == (1, 2)
    assert isinstance(m["valid_pixels"], int) and isinstance(m["non_finite_predictions"], int)
    assert m["epe"] == pytest.approx(0.5)


def cli_fails(*args):
    """Runs the mcstereo binary, which must fail; returns its stderr."""
    if not BINARY.exists():
        pytest.fail(f"the mcstereo binary {BINARY} is missing: build it or set MCSTEREO_BIN")
    done = subprocess.run([str(BINARY), *map(str, args)], capture_output=True, text=True)
    assert done.returncode == 1, done
    return done.stderr
