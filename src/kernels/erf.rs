//! The exact GELU of the float64 feature encoder, `0.5 x (1 + erf(x / √2))`,
//! vectorised.
//!
//! candle computes it per element with the `libm` crate's `erf`, a scalar
//! call with branches. [`erf`] here follows the same algorithm (fdlibm's
//! `s_erf.c` and `e_exp.c`, which `libm` ports) with every branch computed and
//! the right one selected per lane, so a loop over it vectorises, and it gives
//! `libm`'s bits: the same IEEE operations in the same order, no FMA (tested
//! against `libm` over a dense sweep and at every branch boundary).
//!
//! The gain is modest, as the vector version pays for every branch and five
//! divisions per value: in `perf record` of `bench --random-weights --height
//! 256 --width 512 --iters 1 --threads 1 --repeats 2` (2 kHz), libm's `erf` and
//! `exp` took 2951 samples (14.4 % of the run), this pass 2307 (12.1 %).

use super::isa;

/// erf(x), bit for bit as `libm::erf`.
///
/// Each of libm's three ranges below 6 ends in one division of two
/// polynomials; the lane's pair is selected first, so one vector division
/// serves all three (a division is the slowest instruction here).
#[inline(always)]
pub(crate) fn erf(x: f64) -> f64 {
    let high = (x.to_bits() >> 32) as u32;
    let ix = high & 0x7fff_ffff;
    let a = x.abs();
    let (num, den) = if ix < 0x3feb_0000 {
        small_ratio(x * x)
    } else if ix < 0x3ff4_0000 {
        near_one_ratio(a - 1.0)
    } else {
        tail_ratio(1.0 / (a * a), ix)
    };
    let ratio = num / den;
    let erfc = if ix < 0x3ff4_0000 {
        1.0 - 0.8450629115104675 - ratio
    } else {
        let z = f64::from_bits(a.to_bits() & 0xffff_ffff_0000_0000);
        exp(-z * z - 0.5625) * exp((z - a) * (z + a) + ratio) / a
    };
    let y = if ix < 0x4018_0000 { 1.0 - erfc } else { 1.0 };
    let signed = if high >> 31 != 0 { -y } else { y };
    if ix < 0x3e30_0000 {
        0.125 * (8.0 * x + 1.0270333367641007 * x)
    } else if ix < 0x3feb_0000 {
        x + x * ratio
    } else if x.is_nan() {
        x + x
    } else {
        // ±1 from 6 on, infinities included.
        signed
    }
}

/// The two polynomials of |x| < 0.84375, in `z` = x².
#[inline(always)]
fn small_ratio(z: f64) -> (f64, f64) {
    let r = 0.12837916709551256
        + z * (-0.3250421072470015
            + z * (-0.02848174957559851
                + z * (-0.005770270296489442 + z * -2.3763016656650163e-05)));
    let s = 1.0
        + z * (0.39791722395915535
            + z * (0.0650222499887673
                + z * (0.005081306281875766
                    + z * (0.00013249473800432164 + z * -3.960228278775368e-06))));
    (r, s)
}

/// The two polynomials of 0.84375 <= |x| < 1.25, in `s` = |x| - 1.
#[inline(always)]
fn near_one_ratio(s: f64) -> (f64, f64) {
    let p = -0.0023621185607526594
        + s * (0.41485611868374833
            + s * (-0.3722078760357013
                + s * (0.31834661990116175
                    + s * (-0.11089469428239668
                        + s * (0.035478304325618236 + s * -0.002166375594868791)))));
    let q = 1.0
        + s * (0.10642088040084423
            + s * (0.540397917702171
                + s * (0.07182865441419627
                    + s * (0.12617121980876164
                        + s * (0.01363708391202905 + s * 0.011984499846799107)))));
    (p, q)
}

/// The two polynomials of 1.25 <= |x| < 6, in `s` = 1 / x² (`ix`: the high
/// word of |x|, which picks one of two pairs at 1 / 0.35).
#[inline(always)]
fn tail_ratio(s: f64, ix: u32) -> (f64, f64) {
    if ix < 0x4006_db6d {
        (tail_ra(s), tail_sa(s))
    } else {
        (tail_rb(s), tail_sb(s))
    }
}

#[inline(always)]
fn tail_ra(s: f64) -> f64 {
    -0.009864944034847148
        + s * (-0.6938585727071818
            + s * (-10.558626225323291
                + s * (-62.375332450326006
                    + s * (-162.39666946257347
                        + s * (-184.60509290671104
                            + s * (-81.2874355063066 + s * -9.814329344169145))))))
}

#[inline(always)]
fn tail_sa(s: f64) -> f64 {
    1.0 + s
        * (19.651271667439257
            + s * (137.65775414351904
                + s * (434.56587747522923
                    + s * (645.3872717332679
                        + s * (429.00814002756783
                            + s * (108.63500554177944
                                + s * (6.570249770319282 + s * -0.0604244152148581)))))))
}

#[inline(always)]
fn tail_rb(s: f64) -> f64 {
    -0.0098649429247001
        + s * (-0.799283237680523
            + s * (-17.757954917754752
                + s * (-160.63638485582192
                    + s * (-637.5664433683896
                        + s * (-1025.0951316110772 + s * -483.5191916086514)))))
}

#[inline(always)]
fn tail_sb(s: f64) -> f64 {
    1.0 + s
        * (30.33806074348246
            + s * (325.7925129965739
                + s * (1536.729586084437
                    + s * (3199.8582195085955
                        + s * (2553.0504064331644
                            + s * (474.52854120695537 + s * -22.44095244658582))))))
}

/// e^x as `libm::exp` for |x| < 708 (erf's arguments lie in -37..1; other
/// inputs give a wrong value, never a trap, which [`erf`] does not select).
#[inline(always)]
fn exp(x: f64) -> f64 {
    const LN2_HI: f64 = 0.6931471803691238;
    const LN2_LO: f64 = 1.9082149292705877e-10;
    let ix = ((x.to_bits() >> 32) as u32) & 0x7fff_ffff;
    let negative = x.is_sign_negative();
    let k: i32 = if ix >= 0x3ff0_a2b2 {
        let half = if negative { -0.5 } else { 0.5 };
        (std::f64::consts::LOG2_E * x + half) as i32
    } else if ix > 0x3fd6_2e42 {
        if negative {
            -1
        } else {
            1
        }
    } else {
        0
    };
    // With k = 0 these are libm's hi = x, lo = 0, unchanged x.
    let kf = f64::from(k);
    let hi = x - kf * LN2_HI;
    let lo = kf * LN2_LO;
    let r = hi - lo;
    let rr = r * r;
    let c = r - rr
        * (0.16666666666666602
            + rr * (-0.0027777777777015593
                + rr * (6.613756321437934e-05
                    + rr * (-1.6533902205465252e-06 + rr * 4.1381367970572385e-08))));
    let y = 1.0 + (r * c / (2.0 - c) - lo + hi);
    // 2^k; for the k of |x| < 708 the product is libm's scalbn(y, k).
    let scale = f64::from_bits((k.wrapping_add(1023) as u64) << 52);
    if ix > 0x3e30_0000 {
        y * scale
    } else {
        1.0 + x
    }
}

/// candle's `gelu_erf` for f64, `(erf(x / √2) + 1) * 0.5 * x`, in place.
#[inline(always)]
fn gelu_pass(xs: &mut [f64]) {
    for v in xs.iter_mut() {
        let x = *v;
        *v = (erf(x * std::f64::consts::FRAC_1_SQRT_2) + 1.0) * 0.5 * x;
    }
}

isa::tiered! {
    /// [`gelu_pass`] for `isa`: `gelu(xs)` replaces each value by its GELU.
    pub(crate) fn gelu_f64_fn(xs: &mut [f64]) => gelu_pass
}

#[cfg(test)]
mod tests {
    use candle_core::cpu::erf::erf_f64 as libm_erf;

    use super::*;
    use crate::kernels::isa::Isa;

    fn check(x: f64) {
        let (got, want) = (erf(x), libm_erf(x));
        assert!(
            got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()),
            "erf({x:e}) = {got:e}, libm {want:e}"
        );
    }

    /// Each branch boundary of the algorithm (high words 0x3e300000,
    /// 0x3feb0000, 0x3ff40000, 0x4006db6d, 0x40180000, 0x7ff00000, and those
    /// of its exp), a few ulp either side, both signs, and the specials.
    #[test]
    fn gives_libms_bits_at_every_branch_boundary() {
        let highs = [
            0x3e30_0000u64,
            0x3fd6_2e42,
            0x3feb_0000,
            0x3ff0_a2b2,
            0x3ff4_0000,
            0x4006_db6d,
            0x4018_0000,
            0x7ff0_0000,
        ];
        for high in highs {
            let edge = high << 32;
            for bits in edge.saturating_sub(4)..edge + 4 {
                for sign in [0, 1u64 << 63] {
                    check(f64::from_bits(bits | sign));
                }
            }
        }
        for x in [0.0, -0.0, f64::MIN_POSITIVE, 5e-324, 1e300, f64::NAN] {
            check(x);
            check(-x);
        }
        check(f64::INFINITY);
        check(f64::NEG_INFINITY);
    }

    /// Every 2^-20 over -7..7 (14.7 million points: all the branches, and
    /// what GELU sees), and random bit patterns of every magnitude.
    #[test]
    fn gives_libms_bits_over_a_dense_sweep() {
        let step = 1.0 / f64::from(1 << 20);
        let n = (14.0 / step) as i64;
        for i in 0..=n {
            check(-7.0 + i as f64 * step);
        }
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..1_000_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            check(f64::from_bits(state));
        }
    }

    /// Each tier's pass gives candle's `gelu_erf` bits.
    #[test]
    fn every_tier_gives_candles_gelu_bits() {
        let xs: Vec<f64> = (-4000..4000).map(|i| f64::from(i) * 2.7e-3).collect();
        let want = candle_core::Tensor::new(xs.as_slice(), &candle_core::Device::Cpu)
            .and_then(|t| t.gelu_erf())
            .and_then(|t| t.to_vec1::<f64>())
            .unwrap();
        for tier in Isa::available() {
            println!("tier {tier}");
            let mut got = xs.clone();
            // SAFETY: `available` lists only tiers this CPU runs.
            unsafe { gelu_f64_fn(tier)(&mut got) };
            let same = got
                .iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "tier {tier}");
        }
    }
}
