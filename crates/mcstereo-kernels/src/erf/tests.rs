use candle_core::cpu::erf::{erf_f32, erf_f64};
use candle_core::{Device, Tensor};

use super::*;
use crate::isa::Tier;

/// The whole function, each range as [`gelu_pass`] picks it.
fn erf<T: Fdlibm>(x: T) -> T {
    if needs_tail(x) {
        erf_tail(x)
    } else {
        erf_near(x)
    }
}

fn check64(x: f64) {
    let (got, want) = (erf(x), erf_f64(x));
    let same = got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan());
    assert!(same, "erf({x:e}) = {got:e}, libm {want:e}");
}

fn check32(x: f32) {
    let (got, want) = (erf(x), erf_f32(x));
    let same = got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan());
    assert!(same, "erff({x:e}) = {got:e}, libm {want:e}");
}

/// A few ulp either side of each bound of `b` (as magnitudes), both signs.
fn near_bounds(b: &ErfBounds, e: &ExpBounds) -> Vec<u32> {
    let bounds = [
        b.tiny,
        b.small,
        b.near_one,
        b.tail_split,
        b.one,
        e.far,
        e.near,
        e.tiny,
    ];
    let mut words = Vec::new();
    for bound in bounds {
        words.extend(bound.saturating_sub(4)..bound + 4);
    }
    words
}

/// Each bound of the algorithm (erf's ranges and its exp's), a few ulp
/// either side, both signs, and the specials.
#[test]
fn gives_libms_bits_at_every_branch_boundary() {
    let specials64 = [
        0.0,
        f64::MIN_POSITIVE,
        5e-324,
        1e300,
        f64::INFINITY,
        f64::NAN,
    ];
    for high in near_bounds(&f64::ERF, &f64::EXP) {
        for x in [
            f64::from_bits(u64::from(high) << 32),
            f64::from_bits((u64::from(high) << 32) | 0xffff),
        ] {
            check64(x);
            check64(-x);
        }
    }
    let specials32 = [0.0, f32::MIN_POSITIVE, 1e-45, 1e30, f32::INFINITY, f32::NAN];
    for word in near_bounds(&f32::ERF, &f32::EXP) {
        check32(f32::from_bits(word));
        check32(-f32::from_bits(word));
    }
    for (x, y) in specials64.into_iter().zip(specials32) {
        check64(x);
        check64(-x);
        check32(y);
        check32(-y);
    }
}

/// f64: every 2^-20 over -7..7 (14.7 million points: all the branches,
/// and what GELU sees), and random bit patterns of every magnitude.
#[test]
fn f64_gives_libms_bits_over_a_dense_sweep() {
    let step = 1.0 / f64::from(1 << 20);
    let n = (14.0 / step) as i64;
    for i in 0..=n {
        check64(-7.0 + i as f64 * step);
    }
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for _ in 0..1_000_000 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        check64(f64::from_bits(state));
    }
}

/// f32: every 97th bit pattern, both signs (44 million floats).
#[test]
fn f32_gives_libms_bits_over_every_97th_float() {
    for bits in (0..u32::MAX).step_by(97) {
        check32(f32::from_bits(bits));
    }
}

/// Each tier's passes give candle's `gelu_erf` bits, on values in a scattered
/// order (so that blocks mix values with and without erf's tail) and the
/// specials.
#[test]
fn every_tier_gives_candles_gelu_bits() {
    let n = 8000;
    let mut xs: Vec<f64> = (0..n)
        .map(|i| ((i * 2957) % n) as f64 * 2.7e-3 - 10.8)
        .collect();
    xs.extend([f64::INFINITY, f64::NEG_INFINITY, f64::NAN, 0.0, -0.0]);
    let xs32: Vec<f32> = xs.iter().map(|&x| x as f32).collect();
    let gelu = |t: Tensor| t.gelu_erf().unwrap();
    let want = gelu(Tensor::new(xs.as_slice(), &Device::Cpu).unwrap());
    let want32 = gelu(Tensor::new(xs32.as_slice(), &Device::Cpu).unwrap());
    let (want, want32) = (
        want.to_vec1::<f64>().unwrap(),
        want32.to_vec1::<f32>().unwrap(),
    );
    for tier in Tier::available() {
        println!("tier {tier}");
        let (mut got, mut got32) = (xs.clone(), xs32.clone());
        // SAFETY: picked for `tier`, which this CPU runs.
        unsafe {
            gelu_fn::<f64>(tier)(&mut got);
            gelu_fn::<f32>(tier)(&mut got32);
        }
        assert!(same_bits(&got, &want, f64::to_bits), "f64 {tier}");
        assert!(same_bits(&got32, &want32, f32::to_bits), "f32 {tier}");
    }
}

/// Whether `got` and `want` hold the same values bit for bit, any NaN matching any NaN.
fn same_bits<T: Fdlibm, B: PartialEq>(got: &[T], want: &[T], bits: fn(T) -> B) -> bool {
    got.len() == want.len()
        && got
            .iter()
            .zip(want)
            .all(|(&a, &b)| bits(a) == bits(b) || (a.is_nan() && b.is_nan()))
}
