"""Calibration files written by OpenCV's own cv2.FileStorage, for tests/opencv_calib.rs.

    calib_files.py write DIR   writes the files into DIR, and DIR/values.json:
                               for each file, the values handed to FileStorage
    calib_files.py read FILE   prints FILE's top-level nodes as cv2.FileStorage
                               reads them (matrices as nested lists), as JSON

Test-only: needs opencv-python-headless (5.x) and numpy (.ci/opencv).
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np

SIZE = (640, 480)  # width, height, as OpenCV takes it


def rig(t, d1, d2):
    """A synthetic rig: different intrinsics per camera, a rotation of a few
    degrees, `t` with vertical and depth offsets, and OpenCV's rectification."""
    k1 = np.array([[700.25, 0.0, 320.5], [0.0, 702.125, 240.75], [0.0, 0.0, 1.0]])
    k2 = np.array([[690.5, 0.0, 310.25], [0.0, 691.0, 245.5], [0.0, 0.0, 1.0]])
    r, _ = cv2.Rodrigues(np.array([0.01, -0.03, 0.02]))
    t = np.array(t, dtype=np.float64)
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(
        k1, np.array(d1), k2, np.array(d2), SIZE, r, t.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
    )
    return {"M1": k1, "D1": np.array(d1), "M2": k2, "D2": np.array(d2), "R": r, "T": t,
            "R1": r1, "R2": r2, "P1": p1, "P2": p2, "Q": q}


PLUMB_BOB = ([-0.28, 0.07, 0.0002, -0.0001, 0.01], [-0.27, 0.075, -0.0003, 0.0002, -0.02])
RATIONAL = ([-0.2, 0.05, 0.001, -0.002, 0.01, 0.1, -0.02, 0.003],
            [-0.21, 0.04, -0.001, 0.002, 0.02, 0.12, -0.01, 0.004])


def write(path, values, renames=None, extra=(), vectors_2d=False):
    """`values` under their keys (or `renames`'), vectors as 1-D arrays
    (OpenCV 5 writes those as !!opencv-nd-matrix) or, with `vectors_2d`, as
    OpenCV 4 holds them (1xN, Nx1 !!opencv-matrix)."""
    renames = renames or {}
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in values.items():
        if vectors_2d and value.ndim == 1:
            value = value.reshape(1, -1) if key.startswith("D") else value.reshape(-1, 1)
        fs.write(renames.get(key, key), value)
    for key, value in extra:
        if key == "imageSize":
            fs.startWriteStruct(key, cv2.FILE_NODE_SEQ | cv2.FILE_NODE_FLOW)
            for side in value:
                fs.write("", side)
            fs.endWriteStruct()
        else:
            fs.write(key, value)
    fs.release()
    return {renames.get(k, k): v.tolist() for k, v in values.items()} | dict(extra)


def size_keys():
    return [("image_width", SIZE[0]), ("image_height", SIZE[1])]


def write_all(out):
    horizontal = rig([-0.12, 0.004, 0.003], *PLUMB_BOB)
    vertical = rig([0.003, -0.1, 0.002], *PLUMB_BOB)
    raw = {k: v for k, v in rig([-0.12, 0.004, 0.003], *RATIONAL).items() if k in "M1 D1 M2 D2 R T"}
    fisheye = {k: v for k, v in rig([-0.06, 0.0, 0.001], [0.1, -0.02, 0.003, -0.001],
                                    [0.09, -0.01, 0.002, -0.0005]).items() if k in "M1 D1 M2 D2 R T"}
    plumb4 = {k: v[:4] if k.startswith("D") else v for k, v in raw.items()}
    names = {"M1": "K1", "M2": "K2", "D1": "distCoeffs1", "D2": "distCoeffs2"}
    camera_matrix = {"M1": "cameraMatrix1", "M2": "cameraMatrix2"}
    values = {
        "opencv5.yml": write(out / "opencv5.yml", horizontal, extra=size_keys()),
        "opencv5.xml": write(out / "opencv5.xml", horizontal, extra=size_keys()),
        "vertical.yml": write(out / "vertical.yml", vertical, extra=size_keys()),
        "opencv4.yml": write(out / "opencv4.yml", horizontal, extra=size_keys(), vectors_2d=True),
        "variants.yml": write(out / "variants.yml", raw, names, [("imageSize", list(SIZE))]),
        "variants.xml": write(out / "variants.xml", raw, camera_matrix, [("imageSize", list(SIZE))]),
        "fisheye.yml": write(out / "fisheye.yml", fisheye, extra=[("distortion_model", "fisheye")]),
        "plumb4.xml": write(out / "plumb4.xml", plumb4),
    }
    opencv4_header(out / "opencv4.yml")
    (out / "values.json").write_text(json.dumps(values))


def opencv4_header(path):
    """OpenCV 3 and 4 start the file with `%YAML:1.0` where 5 writes
    `%YAML 1.2`; the rest of the layout is the same for 2-D matrices. That
    cv2 reads the file back is checked here."""
    text = path.read_text()
    assert text.startswith("%YAML 1.2\n"), text[:20]
    path.write_text("%YAML:1.0" + text[len("%YAML 1.2"):])
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened() and fs.getNode("M1").mat().shape == (3, 3)
    fs.release()


def read(path):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        sys.exit(f"cv2.FileStorage cannot open {path}")
    root = fs.root()
    out = {}
    for key in root.keys():
        node = fs.getNode(key)
        out[key] = node.mat().tolist() if node.isMap() else node.real() if node.isReal() or node.isInt() else node.string()
    fs.release()
    print(json.dumps(out))


if __name__ == "__main__":
    if sys.argv[1:2] == ["write"]:
        write_all(Path(sys.argv[2]))
    elif sys.argv[1:2] == ["read"]:
        read(Path(sys.argv[2]))
    else:
        sys.exit(__doc__)
