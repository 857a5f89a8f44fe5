#!/usr/bin/env python3
"""The float32 error of Winograd F(m x m, 3x3) for m = 2, 3, 4 against a
float64 direct 3x3 convolution, next to a float32 direct convolution's: how
much a larger tile would add to the update blocks' rounding (the f32 Winograd
kernel is F(2x2, 3x3); kernels/winograd_f64.rs's note on why).

The transforms are built exactly (fractions) from the interpolation points by
the Toom-Cook construction, checked in 1-D against a direct correlation, then
run in float32 (transforms, products and sums) on random inputs N(0, 1) and
weights N(0, 1/(9 Cin)). NumPy's float32 einsum sums in its own order, so the
direct float32 row is the baseline to compare with, not mcstereo's kernel.

    python bench/winograd_error.py [--channels 384] [--outputs 64] [--size 24] [--seed 1]

Prints, per variant, the largest and the RMS error relative to the largest and
the RMS output.
"""
import argparse
from fractions import Fraction

import numpy as np

VARIANTS = [
    ("F(2x2, 3x3), points 0, 1, -1", 2, [0, 1, -1]),
    ("F(3x3, 3x3), points 0, 1, -1, 2", 3, [0, 1, -1, 2]),
    ("F(3x3, 3x3), points 0, 1, -1, 1/2", 3, [0, 1, -1, Fraction(1, 2)]),
    ("F(4x4, 3x3), points 0, 1, -1, 2, -2", 4, [0, 1, -1, 2, -2]),
    ("F(4x4, 3x3), points 0, 1, -1, 1/2, -1/2", 4, [0, 1, -1, Fraction(1, 2), Fraction(-1, 2)]),
]


def poly_times_root(poly, root):
    """The coefficients (lowest first) of poly(x) * (x - root)."""
    out = [Fraction(0)] * (len(poly) + 1)
    for i, c in enumerate(poly):
        out[i] -= root * c
        out[i + 1] += c
    return out


def transforms(m, r, points):
    """A^T (m x n), G (n x r) and B^T (n x n), n = m + r - 1, for the finite
    `points` and the point at infinity."""
    n = m + r - 1
    pts = [Fraction(p) for p in points]
    assert len(pts) == n - 1
    a_t = [[p**i for p in pts] + [Fraction(int(i == m - 1))] for i in range(m)]
    g = []
    for j, p in enumerate(pts):
        norm = Fraction(1)
        for q in pts[:j] + pts[j + 1:]:
            norm *= p - q
        g.append([p**k / norm for k in range(r)])
    g.append([Fraction(int(k == r - 1)) for k in range(r)])
    b_t = []
    for j in range(n):
        poly = [Fraction(1)]
        for q in pts[:j] + pts[j + 1:] if j < n - 1 else pts:
            poly = poly_times_root(poly, q)
        b_t.append(poly + [Fraction(0)] * (n - len(poly)))
    as_array = lambda rows: np.array([[float(x) for x in row] for row in rows])
    return as_array(a_t), as_array(g), as_array(b_t)


def check_1d(a_t, g, b_t, m, r):
    rng = np.random.default_rng(0)
    taps, d = rng.standard_normal(r), rng.standard_normal(m + r - 1)
    y = a_t @ ((g @ taps) * (b_t @ d))
    direct = np.array([taps @ d[i:i + r] for i in range(m)])
    err = np.abs(y - direct).max()
    assert err < 1e-12, f"the transforms do not compute a correlation (error {err})"


def conv_direct(x, w):
    """Valid 3x3 correlation of a padded (C, H, W) input, in x's dtype."""
    _, h, wd = x.shape
    out = np.zeros((w.shape[0], h - 2, wd - 2), dtype=x.dtype)
    for a in range(3):
        for b in range(3):
            out += np.einsum("kc,chw->khw", w[:, :, a, b], x[:, a:a + h - 2, b:b + wd - 2])
    return out


def conv_winograd(x, w, m, points, dtype):
    a_t, g, b_t = transforms(m, 3, points)
    check_1d(a_t, g, b_t, m, 3)
    n = m + 2
    _, h, wd = x.shape
    tiles_y, tiles_x = (h - 2) // m, (wd - 2) // m
    u = np.einsum("ij,kcjl,ml->kcim", g, w, g).astype(dtype)
    a_t, b_t, x = a_t.astype(dtype), b_t.astype(dtype), x.astype(dtype)
    out = np.zeros((w.shape[0], tiles_y * m, tiles_x * m), dtype=dtype)
    for ty in range(tiles_y):
        for tx in range(tiles_x):
            d = x[:, ty * m:ty * m + n, tx * m:tx * m + n]
            v = np.einsum("ij,cjl,ml->cim", b_t, d, b_t)
            prod = np.einsum("kcim,cim->kim", u, v)
            out[:, ty * m:(ty + 1) * m, tx * m:(tx + 1) * m] = np.einsum(
                "ij,kjl,ml->kim", a_t, prod, a_t)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--channels", type=int, default=384, help="Cin (gru08 convolves 384 after the fold)")
    ap.add_argument("--outputs", type=int, default=64, help="Cout")
    ap.add_argument("--size", type=int, default=24, help="output side; a multiple of 2, 3 and 4 keeps every tile whole")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    s = args.size
    x = np.pad(rng.standard_normal((args.channels, s, s)), ((0, 0), (1, 1), (1, 1)))
    w = rng.standard_normal((args.outputs, args.channels, 3, 3)) / np.sqrt(9 * args.channels)
    exact = conv_direct(x, w)
    peak, rms = np.abs(exact).max(), np.sqrt((exact**2).mean())

    def row(name, y):
        err = np.abs(y.astype(np.float64) - exact[:, :y.shape[1], :y.shape[2]])
        print(f"| {name} | {err.max() / peak:.2e} | {np.sqrt((err**2).mean()) / rms:.2e} |")

    print(f"Cin {args.channels}, Cout {args.outputs}, {s}x{s}, seed {args.seed}\n")
    print("| float32 convolution | max error / max output | RMS error / RMS output |")
    print("|---|---|---|")
    row("direct", conv_direct(x.astype(np.float32), w.astype(np.float32)))
    for name, m, points in VARIANTS:
        row(name, conv_winograd(x, w, m, points, np.float32))


if __name__ == "__main__":
    main()
