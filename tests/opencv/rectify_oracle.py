"""OpenCV's rectification of synthetic rigs, the oracle of tests/rectify_opencv.rs.

    python rectify_oracle.py OUT_DIR

For each rig (every distortion model, rotations of a few degrees, vertical and
depth offsets in T, different intrinsics per camera, alpha 0 and 1, a vertical
rig, a KITTI-sized one) it writes into OUT_DIR/NAME/:
  rig.json              the rig, OpenCV's R1 R2 P1 P2, and the quarter turns
                        (numpy.rot90's k) that show the pair with the first
                        camera on the left and the epipolar lines on rows
  left_x.npy ...        cv2.initUndistortRectifyMap's CV_32FC1 maps, turned
  left.png, right.png   the raw textured images
  left_rect.png ...     cv2.remap (INTER_LINEAR, BORDER_CONSTANT 0), turned
  left_rays.npy         for each raw left pixel, its rectified left pixel
                        (cv2.undistortPoints to convergence), unturned
and OUT_DIR/refused.json: a rig whose alpha-0 valid region OpenCV finds empty.
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np

ROTATION = np.array([0.02, -0.03, 0.015])
CONVERGED = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)


def camera(fx, fy, cx, cy):
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


RADTAN = ([-0.21, 0.05, 0.001, -0.0015, 0.008], [-0.18, 0.035, -0.0008, 0.0012, 0.0])
RATIONAL = (
    [-0.2, 0.05, 0.001, -0.002, 0.01, 0.1, 0.02, 0.003],
    [-0.1, 0.02, 0.0015, 0.0005, 0.0, 0.05, 0.01, 0.0],
)
FISHEYE = ([0.05, -0.01, 0.002, -0.001], [0.03, 0.01, -0.003, 0.0005])

# name, model, size (w, h), T, alpha
RIGS = [
    ("radtan_a0", "radtan", (320, 240), [-0.12, 0.004, 0.01], 0.0),
    ("radtan_a1", "radtan", (320, 240), [-0.12, 0.004, 0.01], 1.0),
    ("rational_a0", "rational", (320, 240), [-0.1, -0.003, 0.008], 0.0),
    ("rational_a1", "rational", (320, 240), [-0.1, -0.003, 0.008], 1.0),
    ("fisheye_a0", "fisheye", (320, 240), [-0.11, 0.003, -0.006], 0.0),
    ("fisheye_a1", "fisheye", (320, 240), [-0.11, 0.003, -0.006], 1.0),
    ("vertical_a0", "radtan", (320, 240), [0.004, -0.1, 0.005], 0.0),
    ("vertical_a1", "radtan", (320, 240), [0.004, -0.1, 0.005], 1.0),
    ("kitti_a0", "radtan", (1242, 375), [-0.54, 0.006, 0.003], 0.0),
]


def intrinsics(model, w, h):
    if model == "fisheye":
        return camera(0.62 * w, 0.64 * w, 0.51 * w, 0.49 * h), camera(0.65 * w, 0.645 * w, 0.495 * w, 0.52 * h)
    return camera(0.94 * w, 0.95 * w, 0.515 * w, 0.49 * h), camera(0.97 * w, 0.96 * w, 0.49 * w, 0.52 * h)


def texture(w, h, seed):
    """Smooth blobs with sharp-edged squares over them, 3 channels."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (h // 8 + 2, w // 8 + 2, 3)).astype(np.uint8)
    image = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    for _ in range(w * h // 2000):
        x, y = rng.integers(0, w - 8), rng.integers(0, h - 8)
        image[y : y + 6, x : x + 6] = rng.integers(0, 256, 3)
    return image


def rectify(model, k1, d1, k2, d2, size, r, t, alpha):
    if model == "fisheye":
        out = cv2.fisheye.stereoRectify(
            k1, d1, k2, d2, size, r, t, flags=cv2.CALIB_ZERO_DISPARITY, balance=alpha
        )
        return out[:4]
    out = cv2.stereoRectify(k1, d1, k2, d2, size, r, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
    return out[:4]


def maps(model, k, d, r, p, size):
    module = cv2.fisheye if model == "fisheye" else cv2
    return module.initUndistortRectifyMap(k, d, r, p, size, cv2.CV_32FC1)


def rays(model, k, d, r, p, size):
    w, h = size
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    points = np.stack([xs, ys], axis=-1).reshape(-1, 1, 2)
    if model == "fisheye":
        out = cv2.fisheye.undistortPoints(points, k, d, R=r, P=p, criteria=CONVERGED)
    else:
        out = cv2.undistortPoints(points, k, d, R=r, P=p, criteria=CONVERGED)
    return out.reshape(h, w, 2).astype(np.float32)


def turns(p2):
    """numpy.rot90's k that puts the second camera on the right."""
    along_x, along_y = p2[0, 3], p2[1, 3]
    if abs(along_x) >= abs(along_y):
        return 0 if along_x < 0 else 2
    return 1 if along_y < 0 else -1


def write_rig(out, name, model, size, t, alpha):
    folder = out / name
    folder.mkdir(parents=True)
    w, h = size
    k1, k2 = intrinsics(model, w, h)
    d1, d2 = (np.array(d) for d in {"radtan": RADTAN, "rational": RATIONAL, "fisheye": FISHEYE}[model])
    r = cv2.Rodrigues(ROTATION)[0]
    t = np.array(t, dtype=np.float64).reshape(3, 1)
    r1, r2, p1, p2 = rectify(model, k1, d1, k2, d2, size, r, t, alpha)
    k = turns(p2)
    for side, (cam, dist, rr, pp, seed) in {"left": (k1, d1, r1, p1, 1), "right": (k2, d2, r2, p2, 2)}.items():
        mx, my = maps(model, cam, dist, rr, pp, size)
        raw = texture(w, h, seed)
        rect = cv2.remap(raw, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        np.save(folder / f"{side}_x.npy", np.ascontiguousarray(np.rot90(mx, k)))
        np.save(folder / f"{side}_y.npy", np.ascontiguousarray(np.rot90(my, k)))
        cv2.imwrite(str(folder / f"{side}.png"), raw)
        cv2.imwrite(str(folder / f"{side}_rect.png"), np.ascontiguousarray(np.rot90(rect, k)))
    np.save(folder / "left_rays.npy", rays(model, k1, d1, r1, p1, size))
    rig = {
        "opencv": cv2.__version__,
        "model": model,
        "width": w,
        "height": h,
        "alpha": alpha,
        "K1": k1.tolist(),
        "D1": d1.tolist(),
        "K2": k2.tolist(),
        "D2": d2.tolist(),
        "R": r.tolist(),
        "T": t.ravel().tolist(),
        "R1": r1.tolist(),
        "R2": r2.tolist(),
        "P1": p1.tolist(),
        "P2": p2.tolist(),
        "rot90": k,
    }
    (folder / "rig.json").write_text(json.dumps(rig))


def write_refused(out):
    """Cameras turned 80 degrees apart: nothing of either is left at alpha 0."""
    w, h = 320, 240
    k1, k2 = intrinsics("radtan", w, h)
    d = np.zeros(5)
    r = cv2.Rodrigues(np.array([0.0, np.radians(80.0), 0.0]))[0]
    t = np.array([[-0.12], [0.0], [0.0]])
    out_cv = cv2.stereoRectify(k1, d, k2, d, (w, h), r, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0.0)
    roi1, roi2 = out_cv[5], out_cv[6]
    assert roi1[2] * roi1[3] == 0 or roi2[2] * roi2[3] == 0, (roi1, roi2)
    rig = {"width": w, "height": h, "K1": k1.tolist(), "K2": k2.tolist(), "R": r.tolist(),
           "T": t.ravel().tolist(), "roi1": list(roi1), "roi2": list(roi2)}
    (out / "refused.json").write_text(json.dumps(rig))


def main():
    out = Path(sys.argv[1])
    for rig in RIGS:
        write_rig(out, *rig)
    write_refused(out)
    print(f"opencv {cv2.__version__}: {len(RIGS)} rigs in {out}")


if __name__ == "__main__":
    main()
