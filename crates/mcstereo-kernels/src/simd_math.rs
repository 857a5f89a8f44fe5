//! `exp`, `sigmoid` and `tanh` for f32 without branches or library calls, so
//! that a loop over them vectorises for whatever tier its `#[target_feature]`
//! wrapper compiles it for (libm's `expf` and `tanhf` are scalar calls, which
//! keep the GRU's gate loops scalar).
//!
//! Each is a fixed sequence of IEEE additions, multiplications and one
//! division (Rust never fuses them), so every tier and the scalar tail of
//! every loop give the same bits. The polynomials are Cephes' (`expf.c`,
//! `tanhf.c`, S. L. Moshier); their error against f64 is checked in the tests
//! below: exp and tanh within 2 ulp, sigmoid within 2.5.

/// 1.5 * 2^23: adding it rounds a float of magnitude < 2^22 to an integer
/// (ties to even) and leaves that integer in the low mantissa bits.
const ROUND: f32 = 12_582_912.0;
/// ln 2 split so that `n * LN2_HI` is exact for |n| < 2^15.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;

/// e^x. Inputs are clamped to [-87, 88], where 2^n stays a normal float:
/// below, the result is e^-87 (1.6e-38) instead of a subnormal or 0; above,
/// e^88 (1.7e38) instead of up to f32::MAX or inf. NaN stays NaN.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let xc = x.clamp(-87.0, 88.0);
    let t = xc * std::f32::consts::LOG2_E + ROUND;
    let n = t - ROUND;
    let bits = (t.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let e = p * (r * r) + r + 1.0;
    let scale = f32::from_bits(((bits + 127) << 23) as u32);
    let y = e * scale;
    if x.is_nan() {
        x
    } else {
        y
    }
}

/// 1 / (1 + e^-x).
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// tanh x: an odd polynomial below |x| = 0.625, `1 - 2 / (e^2|x| + 1)` above
/// (exactly ±1 from |x| = 10 on; f32 tanh rounds to ±1 from 9.01).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let a = x.abs();
    let z = x * x;
    let p = -5.704_988_7e-3;
    let p = p * z + 2.063_909e-2;
    let p = p * z - 5.373_971_6e-2;
    let p = p * z + 1.333_144_2e-1;
    let p = p * z - 3.333_328e-1;
    // |p z| < 1 here, so `small` has the sign of x, except that 0 + -0 is +0.
    let small = p * z * x + x;
    let large = 1.0 - 2.0 / (exp(2.0 * a.min(10.0)) + 1.0);
    if x.is_nan() {
        x
    } else if a < 0.625 {
        small.copysign(x)
    } else {
        large.copysign(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place between two finite f32 of the same sign.
    fn ulps(a: f32, b: f64) -> f64 {
        let b32 = b as f32;
        let ulp = (f32::from_bits(b32.abs().to_bits() + 1) - b32.abs()) as f64;
        ((a as f64) - b).abs() / ulp
    }

    /// Every 97th f32 bit pattern in [lo, hi], plus both ends.
    fn samples(lo: f32, hi: f32) -> Vec<f32> {
        let mut v = vec![lo, hi];
        let end = lo.abs().max(hi.abs()).to_bits();
        for sign in [1.0f32, -1.0] {
            let mut bits = 0u32;
            while bits <= end {
                let x = sign * f32::from_bits(bits);
                if (lo..=hi).contains(&x) {
                    v.push(x);
                }
                bits += 97;
            }
        }
        v
    }

    fn worst(f: fn(f32) -> f32, g: fn(f64) -> f64, xs: &[f32]) -> (f64, f32) {
        xs.iter()
            .map(|&x| (ulps(f(x), g(x as f64)), x))
            .fold((0.0, 0.0), |m, p| if p.0 > m.0 { p } else { m })
    }

    #[test]
    fn exp_within_2_ulp_on_its_range() {
        let (e, at) = worst(exp, f64::exp, &samples(-87.0, 88.0));
        println!("exp: worst {e:.2} ulp at {at:e}");
        assert!(e <= 2.0, "exp: {e} ulp at {at:e}");
    }

    /// exp's 1 ulp plus half an ulp for each of the sum and the quotient (the same
    /// formula as PyTorch's and candle's sigmoid).
    #[test]
    fn sigmoid_within_2_5_ulp() {
        let reference = |x: f64| 1.0 / (1.0 + (-x).exp());
        let (e, at) = worst(sigmoid, reference, &samples(-80.0, 30.0));
        println!("sigmoid: worst {e:.2} ulp at {at:e}");
        assert!(e <= 2.5, "sigmoid: {e} ulp at {at:e}");
    }

    #[test]
    fn tanh_within_2_ulp() {
        let (e, at) = worst(tanh, f64::tanh, &samples(-30.0, 30.0));
        println!("tanh: worst {e:.2} ulp at {at:e}");
        assert!(e <= 2.0, "tanh: {e} ulp at {at:e}");
    }

    #[test]
    fn limits_and_nan() {
        assert_eq!(tanh(0.0).to_bits(), 0f32.to_bits());
        assert_eq!(tanh(-0.0).to_bits(), (-0f32).to_bits());
        assert_eq!(tanh(1e4), 1.0);
        assert_eq!(tanh(f32::NEG_INFINITY), -1.0);
        assert_eq!(sigmoid(f32::INFINITY), 1.0);
        assert!(sigmoid(f32::NEG_INFINITY) < 1e-37);
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(-1e4) > 0.0 && exp(-1e4) < 2e-38);
        for f in [exp, sigmoid, tanh] {
            assert!(f(f32::NAN).is_nan());
        }
    }
}
