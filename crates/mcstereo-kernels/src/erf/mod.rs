//! The exact GELU of the ConvNeXt MLPs, `0.5 x (1 + erf(x / √2))`, vectorised,
//! in f64 (the feature encoder) and f32 (the context encoder).
//!
//! candle computes it per element with the `libm` crate's `erf` and `erff`,
//! scalar calls with branches. [`erf_near`] and [`erf_tail`] here follow the
//! same algorithm (fdlibm's `s_erf.c`/`s_erff.c` and `e_exp.c`/`e_expf.c`,
//! which `libm` ports), written once for both widths, with every branch
//! computed and the right one selected per lane, so a loop over them
//! vectorises. They give `libm`'s bits: the same IEEE operations in the same
//! order, no FMA (tested against `libm` over dense sweeps and at every branch
//! boundary).
//!
//! The tail (|x| >= 1.25) costs five vector divisions per value, slow in f64,
//! so [`gelu_pass`] sends only the values that need it through it: hardly any
//! with the released weights, about 29 % with `bench --random-weights` (unit
//! variance biases). On AVX2 the f64 pass stayed scalar until its range tests
//! became float comparisons ([`Fdlibm::below`]).

use std::ops::{Add, Div, Mul, Neg, Sub};

use super::isa;

/// A ratio of two polynomials, coefficients from the constant term up.
pub(crate) struct Ratio<T, const N: usize, const M: usize> {
    num: [T; N],
    den: [T; M],
}

/// Where erf's ranges end, as bounds for [`Fdlibm::below`]: |x| < 2^-28,
/// 0.84375, 1.25, 1 / 0.35 and 6.
pub(crate) struct ErfBounds {
    tiny: u32,
    small: u32,
    near_one: u32,
    tail_split: u32,
    one: u32,
}

/// exp's argument reduction: |x| >= 1.5 ln 2 (`far`), > 0.5 ln 2 (`near`),
/// and the bound above which it is not just `1 + x` (`tiny`).
pub(crate) struct ExpBounds {
    far: u32,
    near: u32,
    tiny: u32,
}

/// A float width with fdlibm's constants for it (f64 and f32).
pub(crate) trait Fdlibm:
    Copy
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    const FRAC_1_SQRT_2: Self;
    const ONE: Self;
    const TWO: Self;
    const HALF: Self;
    const EIGHTH: Self;
    const EIGHT: Self;
    const TAIL_SHIFT: Self;
    const ERX: Self;
    const EFX8: Self;
    const SMALL: Ratio<Self, 5, 6>;
    const NEAR_ONE: Ratio<Self, 7, 7>;
    const TAIL_A: Ratio<Self, 8, 9>;
    const TAIL_B: Ratio<Self, 7, 8>;
    const ERF: ErfBounds;
    const LN2_HI: Self;
    const LN2_LO: Self;
    const LOG2_E: Self;
    const EXP_P: &'static [Self];
    const EXP: ExpBounds;

    /// Whether the bits fdlibm compares with its bounds (sign cleared: the
    /// high word of an f64, the whole f32) are below `word`; false for NaN,
    /// whose bits are above every bound. It compares |self| with the least
    /// value of that word, as floats: taking the high word out of f64 lanes
    /// kept the f64 passes from vectorising on AVX2.
    fn below(self, word: u32) -> bool;
    /// The value with its low mantissa bits cleared (fdlibm's `z` in the tail).
    fn truncated(self) -> Self;
    /// 2^k for a k whose power is a normal number.
    fn pow2(k: i32) -> Self;
    fn to_i32(self) -> i32;
    fn from_i32(k: i32) -> Self;
    fn abs(self) -> Self;
    fn is_nan(self) -> bool;
    fn is_sign_negative(self) -> bool;
}

/// `c[0] + z * (c[1] + z * (... + z * c[n-1]))`, fdlibm's nesting.
#[inline(always)]
fn horner<T: Fdlibm>(z: T, c: &[T]) -> T {
    let (last, rest) = c.split_last().expect("at least one coefficient");
    rest.iter().rev().fold(*last, |acc, &ci| ci + z * acc)
}

impl<T: Fdlibm, const N: usize, const M: usize> Ratio<T, N, M> {
    #[inline(always)]
    fn at(&self, z: T) -> (T, T) {
        (horner(z, &self.num), horner(z, &self.den))
    }
}

/// erf(x), bit for bit as `libm::erf` (f64) or `libm::erff` (f32), where
/// `x` needs no tail (`|x| < 1.25`, [`needs_tail`] false); the lanes that need
/// it come out wrong, for the caller to overwrite with [`erf_tail`].
///
/// Each of libm's two ranges here ends in one division of two polynomials;
/// the lane's pair is selected first, so one vector division serves both (a
/// division is the slowest instruction here).
#[inline(always)]
fn erf_near<T: Fdlibm>(x: T) -> T {
    let b = T::ERF;
    let (num, den) = if x.below(b.small) {
        T::SMALL.at(x * x)
    } else {
        T::NEAR_ONE.at(x.abs() - T::ONE)
    };
    let ratio = num / den;
    if x.below(b.tiny) {
        T::EIGHTH * (T::EIGHT * x + T::EFX8 * x)
    } else if x.below(b.small) {
        x + x * ratio
    } else {
        let y = T::ONE - (T::ONE - T::ERX - ratio);
        if x.is_sign_negative() {
            -y
        } else {
            y
        }
    }
}

/// erf(x), bit for bit as libm, where `x` needs the tail (`|x| >= 1.25`, NaN
/// and infinities included, [`needs_tail`] true); other lanes come out wrong.
/// Five divisions and two exps: the reason the tail values are done apart.
#[inline(always)]
fn erf_tail<T: Fdlibm>(x: T) -> T {
    let b = T::ERF;
    let a = x.abs();
    let s = T::ONE / (a * a);
    let (num, den) = if x.below(b.tail_split) {
        T::TAIL_A.at(s)
    } else {
        T::TAIL_B.at(s)
    };
    let ratio = num / den;
    let z = a.truncated();
    let erfc = exp(-z * z - T::TAIL_SHIFT) * exp((z - a) * (z + a) + ratio) / a;
    // ±1 from 6 on, infinities included.
    let y = if x.below(b.one) {
        T::ONE - erfc
    } else {
        T::ONE
    };
    if x.is_nan() {
        x + x
    } else if x.is_sign_negative() {
        -y
    } else {
        y
    }
}

/// Whether erf(x) takes libm's tail (|x| >= 1.25, NaN and infinities included).
#[inline(always)]
fn needs_tail<T: Fdlibm>(x: T) -> bool {
    !x.below(T::ERF.near_one)
}

/// e^x as libm's `exp`/`expf` where the result is a normal number (erf's
/// arguments lie in -37..1; other inputs give a wrong value, never a trap,
/// which [`erf_tail`] does not select).
#[inline(always)]
fn exp<T: Fdlibm>(x: T) -> T {
    let b = T::EXP;
    let negative = x.is_sign_negative();
    let k = if !x.below(b.far) {
        let half = if negative { -T::HALF } else { T::HALF };
        (T::LOG2_E * x + half).to_i32()
    } else if !x.below(b.near + 1) {
        if negative {
            -1
        } else {
            1
        }
    } else {
        0
    };
    // With k = 0 these are libm's hi = x, lo = 0, unchanged x.
    let kf = T::from_i32(k);
    let hi = x - kf * T::LN2_HI;
    let lo = kf * T::LN2_LO;
    let r = hi - lo;
    let rr = r * r;
    let c = r - rr * horner(rr, T::EXP_P);
    let y = T::ONE + (r * c / (T::TWO - c) - lo + hi);
    // For a normal result this product is libm's scalbn(y, k).
    let e = y * T::pow2(k);
    if !x.below(b.tiny + 1) {
        e
    } else {
        T::ONE + x
    }
}

/// Values per block of [`gelu_pass`], whose tail values it gathers on the stack.
const BLOCK: usize = 256;

/// The tail pass runs on whole groups of this many values, a multiple of
/// every tier's vector (16 f32 lanes on AVX-512), so that it has no scalar
/// remainder: one scalar tail value costs about as much as a vector of them.
const TAIL_GROUP: usize = 16;

/// candle's `gelu_erf`, `(erf(x / √2) + 1) * 0.5 * x`, in place.
///
/// Per block, the values whose erf needs libm's tail are copied aside and
/// done in a second pass, so that the others skip the tail's four divisions
/// (most GELU inputs lie within ±1.25√2). Each value gets the formula of its
/// own range either way, so the bits are those of a single pass.
#[inline(always)]
fn gelu_pass<T: Fdlibm>(xs: &mut [T]) {
    let mut tail = [T::ONE; BLOCK];
    let mut at = [0u16; BLOCK];
    for block in xs.chunks_mut(BLOCK) {
        // A vectorised count first, so that blocks without a tail value skip
        // the scalar gather below: a gain where tail values are rare (the
        // usual case), a small loss where most blocks have one (see
        // docs/kernels.md, GELU). Counted in u32 lanes, twice as many per
        // vector as usize ones.
        let tails: u32 = block
            .iter()
            .map(|&x| u32::from(needs_tail(x * T::FRAC_1_SQRT_2)))
            .sum();
        if tails == 0 {
            gelu_values::<T, false>(block);
            continue;
        }
        let mut n = 0;
        for (i, &x) in block.iter().enumerate() {
            // Written every time and kept by advancing n: no branch to
            // mispredict. Visiting only the flagged values (eight flags per
            // word) mispredicted its loop exits: 1.45x slower at 29 % tails.
            tail[n] = x;
            at[n] = i as u16;
            n += usize::from(needs_tail(x * T::FRAC_1_SQRT_2));
        }
        gelu_values::<T, false>(block);
        // The values past n are stale; their results are never read.
        gelu_values::<T, true>(&mut tail[..n.next_multiple_of(TAIL_GROUP)]);
        for (&i, &y) in at[..n].iter().zip(&tail[..n]) {
            block[usize::from(i)] = y;
        }
    }
}

/// GELU of each value, with [`erf_tail`] if `TAIL`, else [`erf_near`]. A
/// const rather than a function argument: a function passed in is not inlined
/// into the tier's `#[target_feature]` body, and the loop stays scalar.
#[inline(always)]
fn gelu_values<T: Fdlibm, const TAIL: bool>(xs: &mut [T]) {
    for v in xs.iter_mut() {
        let x = *v;
        let s = x * T::FRAC_1_SQRT_2;
        let erf = if TAIL { erf_tail(s) } else { erf_near(s) };
        *v = (erf + T::ONE) * T::HALF * x;
    }
}

isa::tiered! {
    /// [`gelu_pass`] for `tier`: `gelu(xs)` replaces each value by its GELU.
    pub(crate) fn gelu_fn<T: Fdlibm>(xs: &mut [T]) => gelu_pass, Gelu
}

mod constants;
#[cfg(test)]
mod tests;
