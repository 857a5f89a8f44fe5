"""Depth, point clouds, disparity files and metrics against the CLI."""

import json

import numpy as np
import pytest
from PIL import Image

import mcstereo
from conftest import DATA, cli, fixture_path

# Middlebury 2014 Motorcycle at quarter size, roughly.
FOCAL, BASELINE, CX, CY, DOFFS = 995.0, 193.0, 300.0, 250.0, 31.0


@pytest.fixture(scope="module")
def motorcycle():
    return [fixture_path(DATA, f"middlebury/Motorcycle/{n}") for n in ("im0.png", "im1.png")]


def read_ply(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    vertex = np.dtype([("xyz", "<f4", 3), ("rgb", "u1", 3)])
    points = np.frombuffer(data[end:], vertex)
    return points["xyz"], points["rgb"]


def test_depth_and_point_cloud_match_the_cli(model, checkpoint, motorcycle, tmp_path):
    left, right = motorcycle
    cli("infer", "--weights", checkpoint, "--left", left, "--right", right, "--iters", 1,
        "--output", tmp_path / "d.npy", "--depth", tmp_path / "z.npy",
        "--ply", tmp_path / "p.ply", "--max-depth", 5000,
        "--focal", FOCAL, "--baseline", BASELINE, "--cx", CX, "--cy", CY, "--doffs", DOFFS)
    from PIL import Image

    image = np.asarray(Image.open(left).convert("RGB"))
    disp = mcstereo.read_disparity(tmp_path / "d.npy")
    calib = mcstereo.Calibration(focal=FOCAL, baseline=BASELINE, cx=CX, cy=CY, doffs=DOFFS)
    assert np.array_equal(calib.depth(disp), np.load(tmp_path / "z.npy"))
    xyz, rgb = calib.point_cloud(disp, image, max_depth=5000)
    cli_xyz, cli_rgb = read_ply(tmp_path / "p.ply")
    assert xyz.dtype == np.float32 and rgb.dtype == np.uint8 and xyz.shape[1] == 3
    assert np.array_equal(xyz, cli_xyz) and np.array_equal(rgb, cli_rgb)


def test_depth_is_inf_where_the_disparity_is_invalid():
    calib = mcstereo.Calibration(focal=100.0, baseline=2.0, cx=0.0, cy=0.0)
    z = calib.depth(np.array([[10.0, np.inf], [np.nan, 50.0]], np.float32))
    assert z[0, 0] == pytest.approx(20.0) and z[1, 1] == pytest.approx(4.0)
    assert not np.isfinite(z[0, 1]) and not np.isfinite(z[1, 0])


def test_calibration_values_are_checked():
    with pytest.raises(ValueError, match="baseline"):
        mcstereo.Calibration(focal=100.0, baseline=0.0, cx=0.0, cy=0.0)
    with pytest.raises(FileNotFoundError):
        mcstereo.Calibration.from_file("/no/such/calib.txt")


@pytest.mark.parametrize("ext", ["npy", "pfm", "png"])
def test_disparity_files_round_trip(tmp_path, ext):
    disp = np.array([[0.5, 1.25, 7.0], [64.0, 100.5, 3.0]], np.float32)
    path = tmp_path / f"d.{ext}"
    mcstereo.write_disparity(path, disp)
    assert np.array_equal(mcstereo.read_disparity(path), disp)


def test_an_unknown_extension_names_the_file(tmp_path):
    with pytest.raises(mcstereo.Error, match="d.tif"):
        mcstereo.write_disparity(tmp_path / "d.tif", np.ones((2, 2), np.float32))


def test_metrics_follow_their_definitions():
    gt = np.array([[10.0, 20.0, np.inf, 40.0]], np.float32)
    pred = np.array([[10.5, 22.5, 0.0, 44.1]], np.float32)
    m = mcstereo.metrics(pred, gt)
    errors = np.array([0.5, 2.5, 4.1])
    assert m["valid_pixels"] == 3
    assert m["epe"] == pytest.approx(errors.mean(), rel=1e-6)
    for n in (1, 2, 3, 4):
        assert m[f"bad{n}"] == pytest.approx(100 * (errors > n).mean())
    # D1: more than 3 px and more than 5 % of the ground truth.
    assert m["d1_all"] == pytest.approx(100 / 3)
    masked = mcstereo.metrics(pred, gt, valid=np.array([[True, False, True, False]]))
    assert masked["valid_pixels"] == 1 and masked["epe"] == pytest.approx(0.5)


def test_metrics_match_mcstereo_eval(model, checkpoint, motorcycle, tmp_path):
    cli("eval", "--dataset", "middlebury", "--root", DATA / "middlebury", "--weights", checkpoint,
        "--iters", 1, "--json-out", tmp_path / "eval.jsonl")
    lines = [json.loads(line) for line in (tmp_path / "eval.jsonl").read_text().splitlines()]
    [pair] = [line for line in lines if line.get("name") == "Motorcycle"]
    left, right = (np.asarray(Image.open(p).convert("RGB")) for p in motorcycle)
    gt = mcstereo.read_disparity(fixture_path(DATA, "middlebury/Motorcycle/disp0GT.pfm"))
    got = mcstereo.metrics(model.disparity(left, right, iters=1), gt)
    assert got.keys() == pair["metrics"].keys() | {"non_finite_predictions"}
    for key, value in pair["metrics"].items():
        assert got[key] == value, key
    assert got["non_finite_predictions"] == pair["counts"]["non_finite_predictions"]
