"""mcstereo.Rig: raw rigs rectified as `mcstereo rectify` and `infer --rectify` do."""

import math

import numpy as np
import pytest
from PIL import Image

import mcstereo
from conftest import cli, crop, fixture_path, PARITY

# The case-a crops are 256x128.
WIDTH, HEIGHT = 256, 128


def rotation(x, y, z):
    """A rotation of a few degrees (radians about x, then y, then z)."""
    cx, sx, cy, sy, cz, sz = math.cos(x), math.sin(x), math.cos(y), math.sin(y), math.cos(z), math.sin(z)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def matrix(key, values, rows, cols):
    data = ", ".join(repr(float(v)) for v in np.ravel(values))
    return f"{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {data} ]\n"


def opencv_rig(t):
    """A stereo_calib file (OpenCV 4's layout) of a rig for the crops."""
    k1 = [[250.0, 0, 127.5], [0, 251.0, 63.25], [0, 0, 1]]
    k2 = [[248.0, 0, 129.0], [0, 249.5, 64.0], [0, 0, 1]]
    d = [-0.05, 0.01, 0.0005, -0.0002, 0.0]
    return (f"%YAML:1.0\n---\nimage_width: {WIDTH}\nimage_height: {HEIGHT}\n"
            + matrix("M1", k1, 3, 3) + matrix("D1", d, 1, 5) + matrix("M2", k2, 3, 3) + matrix("D2", d, 1, 5)
            + matrix("R", rotation(0.004, -0.006, 0.003), 3, 3) + matrix("T", t, 3, 1))


HORIZONTAL = [-0.1, 0.002, 0.001]
VERTICAL = [0.002, -0.1, 0.001]


@pytest.fixture(scope="module")
def pair():
    return [fixture_path(PARITY, f"case-a/{side}.png") for side in ("left", "right")]


def write_rig(tmp_path, t, name="stereo.yml"):
    path = tmp_path / name
    path.write_text(opencv_rig(t))
    return path


def png(path):
    return np.asarray(Image.open(path).convert("RGB"))


@pytest.mark.parametrize("t", [HORIZONTAL, VERTICAL], ids=["horizontal", "vertical"])
def test_rectify_gives_what_mcstereo_rectify_writes(pair, tmp_path, t):
    calib = write_rig(tmp_path, t)
    cli("rectify", "--calib", calib, "--left", pair[0], "--right", pair[1],
        "--output-left", tmp_path / "l.png", "--output-right", tmp_path / "r.png")
    rig = mcstereo.Rig.from_file(calib)
    left, right = rig.rectify(crop("case-a", "left"), crop("case-a", "right"))
    assert left.dtype == np.uint8 and left.shape[2] == 3
    assert np.array_equal(left, png(tmp_path / "l.png"))
    assert np.array_equal(right, png(tmp_path / "r.png"))
    # BGR in, BGR out.
    bgr = rig.rectify(crop("case-a", "left")[..., ::-1], crop("case-a", "right")[..., ::-1], channels="bgr")
    assert np.array_equal(bgr[0][..., ::-1], left)


@pytest.mark.parametrize("t", [HORIZONTAL, VERTICAL], ids=["horizontal", "vertical"])
def test_infer_with_a_rig_is_the_cli_infer_rectify(model, checkpoint, pair, tmp_path, t):
    calib = write_rig(tmp_path, t)
    cli("infer", "--weights", checkpoint, "--left", pair[0], "--right", pair[1], "--iters", 1,
        "--calib", calib, "--rectify", "--output", tmp_path / "d.npy", "--depth", tmp_path / "z.npy")
    rig = mcstereo.Rig.from_file(calib)
    out = model.infer(crop("case-a", "left"), crop("case-a", "right"), iters=1, rig=rig)
    expected = np.load(tmp_path / "d.npy")
    assert out.disparity.shape == (HEIGHT, WIDTH), "in the rectified left camera's frame"
    assert np.array_equal(out.disparity, expected)
    assert np.array_equal(rig.calibration.depth(out.disparity), np.load(tmp_path / "z.npy"))
    if t is HORIZONTAL:
        # Not turned: the disparity of the rectified pair itself.
        plain = model.infer(*rig.rectify(crop("case-a", "left"), crop("case-a", "right")), iters=1)
        assert np.array_equal(plain.disparity, out.disparity)


def test_the_calibration_is_the_rectified_rig_written_by_the_cli(pair, tmp_path):
    calib = write_rig(tmp_path, HORIZONTAL)
    cli("rectify", "--calib", calib, "--left", pair[0], "--right", pair[1],
        "--output-left", tmp_path / "l.png", "--output-right", tmp_path / "r.png",
        "--write-calib", tmp_path / "rectified.yml")
    written = mcstereo.Calibration.from_file(tmp_path / "rectified.yml")
    c = mcstereo.Rig.from_file(calib).calibration
    assert (c.focal, c.cx, c.cy, c.doffs) == (written.focal, written.cx, written.cy, written.doffs)
    assert c.baseline == pytest.approx(written.baseline, rel=1e-12)
    assert c.baseline == pytest.approx(math.dist(HORIZONTAL, [0, 0, 0]), rel=1e-12), "|T|, in T's unit"


def test_bytes_and_file_objects_are_read(tmp_path):
    calib = write_rig(tmp_path, HORIZONTAL)
    from_path = mcstereo.Rig.from_file(calib).calibration
    from_bytes = mcstereo.Rig.from_file(calib.read_bytes()).calibration
    with open(calib, "rb") as f:
        from_file = mcstereo.Rig.from_file(f).calibration
    assert repr(from_path) == repr(from_bytes) == repr(from_file)


def test_bad_rigs_are_refused_naming_the_file(tmp_path):
    bad = write_rig(tmp_path, [0.0, 0.0, 0.0], "zero.yml")
    with pytest.raises(mcstereo.Error, match=r"zero\.yml: key 'T': the baseline is zero"):
        mcstereo.Rig.from_file(bad)
    with pytest.raises(mcstereo.Error, match=r"<bytes>: key 'M1'"):
        mcstereo.Rig.from_file(opencv_rig(HORIZONTAL).replace("250.0", "-250.0", 1).encode())
    with pytest.raises(FileNotFoundError):
        mcstereo.Rig.from_file(tmp_path / "missing.yml")
    ros = tmp_path / "left.yaml"
    ros.write_text("image_width: 256\nimage_height: 128\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
                   "  data: [250, 0, 127.5, 0, 250, 63.5, 0, 0, 1]\n")
    with pytest.raises(mcstereo.Error, match="left.yaml.*holds one camera"):
        mcstereo.Rig.from_file(ros)
    rig = mcstereo.Rig.from_file(write_rig(tmp_path, HORIZONTAL))
    with pytest.raises(ValueError, match="is for 256x128 images"):
        rig.rectify(np.zeros((64, 128, 3), np.uint8), np.zeros((64, 128, 3), np.uint8))
    half = mcstereo.Rig.from_file(write_rig(tmp_path, HORIZONTAL), rescale=True)
    left, _ = half.rectify(np.zeros((64, 128, 3), np.uint8), np.zeros((64, 128, 3), np.uint8))
    assert left.shape == (64, 128, 3)
    with pytest.raises(ValueError, match="alpha must be in"):
        mcstereo.Rig.from_file(write_rig(tmp_path, HORIZONTAL), alpha=2.0)


def test_repr_is_python_syntax(tmp_path):
    rig = mcstereo.Rig.from_file(write_rig(tmp_path, HORIZONTAL))
    assert repr(rig) == f"Rig(source='{tmp_path / 'stereo.yml'}', image_size='256x128', given_rectification=False)"


def test_the_stubs_type_the_rig(tmp_path):
    from test_types import mypy

    source = (
        "import numpy as np\nimport numpy.typing as npt\nimport mcstereo\n"
        "model = mcstereo.MCStereo.from_pretrained('m.pth')\n"
        "rig = mcstereo.Rig.from_file('left.yaml', right='right.yaml', alpha=0.5)\n"
        "left = right = np.zeros((4, 4, 3), np.uint8)\n"
        "l, r = rig.rectify(left, right, channels='bgr')\n"
        "out = model.infer(l, r, iters=1, rig=rig)\n"
        "z: npt.NDArray[np.float32] = rig.calibration.depth(out.disparity)\n"
    )
    done = mypy(tmp_path, source)
    assert done.returncode == 0, done.stdout + done.stderr
    done = mypy(tmp_path, source + "rig.rectify('im0.png', right)\n")
    assert done.returncode == 1 and "example.py:10: error" in done.stdout, done.stdout


def ros_yaml(name, k, r, p):
    """One camera's file as ROS camera_calibration writes it."""
    def block(key, values, rows, cols):
        data = ", ".join(repr(float(v)) for v in np.ravel(values))
        return f"{key}:\n  rows: {rows}\n  cols: {cols}\n  data: [{data}]\n"
    return (f"image_width: {WIDTH}\nimage_height: {HEIGHT}\ncamera_name: narrow_stereo/{name}\n"
            + block("camera_matrix", k, 3, 3) + "distortion_model: plumb_bob\n"
            + block("distortion_coefficients", [-0.05, 0.01, 0.0005, -0.0002, 0.0], 1, 5)
            + block("rectification_matrix", r, 3, 3) + block("projection_matrix", p, 3, 4))


def test_a_ros_pair_rectifies_as_the_cli_does(pair, tmp_path):
    k = [[250.0, 0, 127.5], [0, 251.0, 63.25], [0, 0, 1]]
    p1 = [[245.0, 0, 128.0, 0], [0, 245.0, 64.0, 0], [0, 0, 1, 0]]
    p2 = [[245.0, 0, 128.0, -24.5], [0, 245.0, 64.0, 0], [0, 0, 1, 0]]
    left, right = tmp_path / "left.yaml", tmp_path / "right.yaml"
    left.write_text(ros_yaml("left", k, rotation(0.003, -0.004, 0.001), p1))
    right.write_text(ros_yaml("right", k, rotation(0.002, 0.003, -0.001), p2))
    cli("rectify", "--calib", left, "--calib-right", right, "--left", pair[0], "--right", pair[1],
        "--output-left", tmp_path / "l.png", "--output-right", tmp_path / "r.png")
    rig = mcstereo.Rig.from_file(left, right=right)
    l, r = rig.rectify(crop("case-a", "left"), crop("case-a", "right"))
    assert np.array_equal(l, png(tmp_path / "l.png")) and np.array_equal(r, png(tmp_path / "r.png"))
    c = rig.calibration
    assert (c.focal, c.cx, c.cy) == (245.0, 128.0, 64.0)
    assert c.baseline == pytest.approx(0.1, rel=1e-12), "-P2[0][3] / f, in metres"
    with pytest.raises(ValueError, match="its own rectification"):
        mcstereo.Rig.from_file(left, right=right, alpha=0.5)
