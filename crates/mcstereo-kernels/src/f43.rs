//! The 1-D transforms of Winograd F(4, 3) with Lavin and Gray's interpolation
//! points 0, ±1, ±2, ∞, shared by the f64 (`winograd_f64`) and the f32
//! (`winograd`) F(4x4, 3x3) convolutions:
//!
//! ```text
//!   B^T = [4  0 -5  0  1  0]   G = [ 1/4     0     0 ]   A^T = [1  1  1  1  1  0]
//!         [0 -4 -4  1  1  0]       [-1/6  -1/6  -1/6 ]         [0  1 -1  2 -2  0]
//!         [0  4 -4 -1  1  0]       [-1/6   1/6  -1/6 ]         [0  1  1  4  4  0]
//!         [0 -2 -1  2  1  0]       [ 1/24  1/12  1/6 ]         [0  1 -1  8 -8  1]
//!         [0  2 -1 -2  1  0]       [ 1/24 -1/12  1/6 ]
//!         [0  4  0 -5  0  1]       [ 0     0     1   ]
//! ```
//!
//! The input and output transforms are generic over [`Arith`], so that both
//! kernels run them on a whole vector of tiles at once ([`Lanes`]) with the
//! same operations, in the same order, as on one value: Rust never contracts a
//! multiply and an add into an FMA, so every tier gets the same bits.

// The transposes index two arrays with one subscript.
#![allow(clippy::needless_range_loop)]

use std::mem::MaybeUninit;
use std::ops::{Add, Mul, Sub};

/// Output tile side.
pub(crate) const TILE: usize = 4;
/// Input patch side (TILE + 2), and the transformed domain's side.
pub(crate) const PATCH: usize = 6;
/// Positions of the transformed domain.
pub(crate) const POSITIONS: usize = PATCH * PATCH;

/// The arithmetic the transforms need: a float, or a vector of them.
pub(crate) trait Arith:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self>
{
    /// The constant `c` (every coefficient is exact in f32).
    fn splat(c: f32) -> Self;
}

impl Arith for f64 {
    #[inline(always)]
    fn splat(c: f32) -> Self {
        c as f64
    }
}

impl Arith for f32 {
    #[inline(always)]
    fn splat(c: f32) -> Self {
        c
    }
}

/// `B^T d` of six values.
#[inline(always)]
fn input_1d<T: Arith>(d: [T; PATCH]) -> [T; PATCH] {
    let c = T::splat;
    [
        c(4.0) * d[0] - c(5.0) * d[2] + d[4],
        c(-4.0) * d[1] - c(4.0) * d[2] + d[3] + d[4],
        c(4.0) * d[1] - c(4.0) * d[2] - d[3] + d[4],
        c(-2.0) * d[1] - d[2] + c(2.0) * d[3] + d[4],
        c(2.0) * d[1] - d[2] - c(2.0) * d[3] + d[4],
        c(4.0) * d[1] - c(5.0) * d[3] + d[5],
    ]
}

/// `A^T m` of six values.
#[inline(always)]
fn output_1d<T: Arith>(m: [T; PATCH]) -> [T; TILE] {
    let c = T::splat;
    [
        m[0] + m[1] + m[2] + m[3] + m[4],
        m[1] - m[2] + c(2.0) * (m[3] - m[4]),
        m[1] + m[2] + c(4.0) * (m[3] + m[4]),
        m[1] - m[2] + c(8.0) * (m[3] - m[4]) + m[5],
    ]
}

/// A 1-D transform of six values to `N`. A trait, not an `impl Fn` argument:
/// a function item passed as `impl Fn` was called through a `Fn::call` shim,
/// too large to inline and compiled without the caller's `#[target_feature]`
/// (128-bit SSE in the AVX-512 transforms).
trait OneD<const N: usize> {
    fn apply<T: Arith>(x: [T; PATCH]) -> [T; N];
}

/// `B^T d`.
struct InputOneD;

impl OneD<PATCH> for InputOneD {
    #[inline(always)]
    fn apply<T: Arith>(x: [T; PATCH]) -> [T; PATCH] {
        input_1d(x)
    }
}

/// `A^T m`.
struct OutputOneD;

impl OneD<TILE> for OutputOneD {
    #[inline(always)]
    fn apply<T: Arith>(x: [T; PATCH]) -> [T; TILE] {
        output_1d(x)
    }
}

/// The 1-D transform `D` (six values to `N`) applied to each column of the
/// 6x6 `x(row, col)`, then to each row of the result: `put(i, j, value)` for
/// each of the N x N values. Loops and callbacks rather than returned arrays,
/// because a returned array of vectors was copied with `memmove`.
#[inline(always)]
fn separable<T: Arith, const N: usize, D: OneD<N>>(
    x: impl Fn(usize, usize) -> T,
    mut put: impl FnMut(usize, usize, T),
) {
    // Uninitialised, not zeroed: for the AVX2 output transform the compiler kept
    // the zeroing of a fresh array, a `memset` per call.
    let mut rows = MaybeUninit::<[[T; PATCH]; N]>::uninit();
    let values = rows.as_mut_ptr().cast::<T>();
    for j in 0..PATCH {
        let column = D::apply([x(0, j), x(1, j), x(2, j), x(3, j), x(4, j), x(5, j)]);
        for i in 0..N {
            // SAFETY: value (i, j) of the N x PATCH array.
            unsafe { values.add(i * PATCH + j).write(column[i]) };
        }
    }
    // SAFETY: all N x PATCH values were written above.
    let rows = unsafe { rows.assume_init() };
    for (i, row) in rows.iter().enumerate() {
        for (j, value) in D::apply(*row).into_iter().enumerate() {
            put(i, j, value);
        }
    }
}

/// `B^T d B` of a 6x6 patch whose value at (row, col) is `d(row, col)`:
/// `put(position, value)` for each of the 36 positions, row-major.
#[inline(always)]
pub(crate) fn patch_transform<T: Arith>(
    d: impl Fn(usize, usize) -> T,
    mut put: impl FnMut(usize, T),
) {
    separable::<T, PATCH, InputOneD>(d, |i, j, value| put(i * PATCH + j, value));
}

/// `A^T m A` of the 6x6 products whose value at position (i, j) is `m(i, j)`:
/// `put(row, col, value)` for each pixel of the 4x4 output tile.
#[inline(always)]
pub(crate) fn tile_transform<T: Arith>(
    m: impl Fn(usize, usize) -> T,
    put: impl FnMut(usize, usize, T),
) {
    separable::<T, TILE, OutputOneD>(m, put);
}

/// `G g G^T` of a 3x3 filter (row-major), row-major 6x6, in f64.
pub(crate) fn filter_transform(g: [f64; 9]) -> [f64; POSITIONS] {
    let g_col = |col: [f64; 3]| -> [f64; PATCH] {
        let [a, b, c] = col;
        [
            a / 4.0,
            -(a + b + c) / 6.0,
            -(a - b + c) / 6.0,
            a / 24.0 + b / 12.0 + c / 6.0,
            a / 24.0 - b / 12.0 + c / 6.0,
            c,
        ]
    };
    // G g: each column of g, transformed; then (G g) G^T: each row of that.
    let columns: [[f64; PATCH]; 3] = std::array::from_fn(|j| g_col([g[j], g[3 + j], g[6 + j]]));
    let mut u = [0.0; POSITIONS];
    for i in 0..PATCH {
        let row = g_col([columns[0][i], columns[1][i], columns[2][i]]);
        u[i * PATCH..(i + 1) * PATCH].copy_from_slice(&row);
    }
    u
}

/// `N` floats side by side, one per tile: the transforms' arithmetic lane by
/// lane (f32 for `winograd`, f64 for `winograd_f64`).
#[derive(Clone, Copy)]
pub(crate) struct Lanes<const N: usize, T = f32>(pub [T; N]);

impl<const N: usize, T: Arith> Lanes<N, T> {
    /// The first `N` values of `from`.
    #[inline(always)]
    pub(crate) fn load(from: &[T]) -> Self {
        let mut lanes = [T::splat(0.0); N];
        lanes.copy_from_slice(&from[..N]);
        Lanes(lanes)
    }

    /// Writes the lanes to the first `N` values of `to`.
    #[inline(always)]
    pub(crate) fn store(self, to: &mut [T]) {
        to[..N].copy_from_slice(&self.0);
    }

    #[inline(always)]
    fn zip(mut self, other: Self, f: impl Fn(T, T) -> T) -> Self {
        for (a, b) in self.0.iter_mut().zip(other.0) {
            *a = f(*a, b);
        }
        self
    }
}

impl<const N: usize, T: Arith> Add for Lanes<N, T> {
    type Output = Self;
    #[inline(always)]
    fn add(self, other: Self) -> Self {
        self.zip(other, |a, b| a + b)
    }
}

impl<const N: usize, T: Arith> Sub for Lanes<N, T> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, other: Self) -> Self {
        self.zip(other, |a, b| a - b)
    }
}

impl<const N: usize, T: Arith> Mul for Lanes<N, T> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, other: Self) -> Self {
        self.zip(other, |a, b| a * b)
    }
}

impl<const N: usize, T: Arith> Arith for Lanes<N, T> {
    #[inline(always)]
    fn splat(c: f32) -> Self {
        Lanes([T::splat(c); N])
    }
}
