//! Each op bit for bit against its candle reference, in both float types, on
//! a contiguous and a strided input.

use candle_core::{DType, Tensor};

use super::*;
use crate::testing::{random_tensor, values, Rng};

/// The same values as `x` (rank 2 or more) in a strided layout.
fn strided(x: &Tensor) -> Tensor {
    let s = x.t().unwrap().contiguous().unwrap().t().unwrap();
    assert!(!s.is_contiguous());
    s
}

fn same(got: Tensor, want: Tensor, what: &str) {
    assert_eq!(got.dims(), want.dims(), "{what}");
    assert_eq!(got.dtype(), want.dtype(), "{what}");
    assert_eq!(values(&got), values(&want), "{what}");
}

const DTYPES: [DType; 2] = [DType::F32, DType::F64];

#[test]
fn unary_ops_are_candles() {
    let mut rng = Rng::new(11);
    for dtype in DTYPES {
        let x = random_tensor(&mut rng, &[2, 3, 5, 7], 3.0, dtype);
        for input in [x.clone(), strided(&x)] {
            same(relu(&input).unwrap(), x.relu().unwrap(), "relu");
            same(tanh(&input).unwrap(), x.tanh().unwrap(), "tanh");
            for tier in Tier::available() {
                let got = gelu_erf(&input, tier).unwrap();
                same(got, x.gelu_erf().unwrap(), &format!("gelu_erf {tier}"));
            }
        }
    }
}

#[test]
fn add_and_add_relu_are_candles() {
    let mut rng = Rng::new(12);
    for dtype in DTYPES {
        let (a, b) = (
            random_tensor(&mut rng, &[2, 4, 3, 9], 3.0, dtype),
            random_tensor(&mut rng, &[2, 4, 3, 9], 3.0, dtype),
        );
        let want = (&a + &b).unwrap();
        for (x, y) in [
            (a.clone(), b.clone()),
            (strided(&a), b.clone()),
            (a.clone(), strided(&b)),
        ] {
            same(add(&x, &y).unwrap(), want.clone(), "add");
            same(add_relu(&x, &y).unwrap(), want.relu().unwrap(), "add_relu");
        }
        // Other shapes go to candle's `a + b`, which refuses them.
        let row = random_tensor(&mut rng, &[9], 3.0, dtype);
        assert!(add(&a, &row).is_err() && add_relu(&a, &row).is_err());
    }
}

#[test]
fn in_place_ops_are_candles() {
    let mut rng = Rng::new(13);
    for dtype in DTYPES {
        let x = random_tensor(&mut rng, &[70, 9], 3.0, dtype);
        let bias = random_tensor(&mut rng, &[9], 3.0, dtype);
        for input in [x.copy().unwrap(), strided(&x)] {
            for tier in Tier::available() {
                for gelu in [false, true] {
                    let sum = x.broadcast_add(&bias).unwrap();
                    let want = if gelu { sum.gelu_erf().unwrap() } else { sum };
                    let got = bias_add(input.copy().unwrap(), &bias, gelu, tier).unwrap();
                    same(got, want, &format!("{dtype:?} bias_add gelu {gelu} {tier}"));
                }
            }
            let want = candle_nn::ops::leaky_relu(&x, 0.01).unwrap();
            same(
                leaky_relu(input.copy().unwrap(), 0.01).unwrap(),
                want,
                "leaky_relu",
            );
        }
    }
}

#[test]
fn channel_affine_and_bias_are_candles() {
    let mut rng = Rng::new(14);
    for dtype in DTYPES {
        let x = random_tensor(&mut rng, &[2, 5, 4, 6], 3.0, dtype);
        let (scale, shift) = (
            random_tensor(&mut rng, &[5], 3.0, dtype),
            random_tensor(&mut rng, &[5], 3.0, dtype),
        );
        for input in [x.clone(), strided(&x)] {
            for relu in [false, true] {
                same(
                    channel_affine(&input, &scale, &shift, relu).unwrap(),
                    channel_affine_reference(&x, &scale, &shift, relu).unwrap(),
                    &format!("{dtype:?} channel_affine relu {relu}"),
                );
            }
            same(
                channel_bias(&input, &scale).unwrap(),
                channel_bias_reference(&x, &scale).unwrap(),
                &format!("{dtype:?} channel_bias"),
            );
        }
    }
}

#[test]
fn layer_scale_residual_is_candles() {
    let mut rng = Rng::new(15);
    // 6 channels take tasks of 2 planes, 24 of 8, and 48 of 8 (f64) or 16 (f32);
    // 20x30 pixels make three tiles, the last one short.
    let shapes = [(2, 6, 3, 5), (2, 24, 4, 7), (1, 48, 2, 3), (2, 16, 20, 30)];
    for (dtype, (b, c, h, w)) in DTYPES.into_iter().flat_map(|d| shapes.map(|s| (d, s))) {
        let x = random_tensor(&mut rng, &[b, c, h, w], 3.0, dtype);
        let y = random_tensor(&mut rng, &[b * h * w, c], 3.0, dtype);
        let (bias, gamma) = (
            random_tensor(&mut rng, &[c], 3.0, dtype),
            random_tensor(&mut rng, &[c], 3.0, dtype),
        );
        let want = layer_scale_residual_reference(&y, &bias, &gamma, &x).unwrap();
        for (yi, xi) in [(y.clone(), x.clone()), (strided(&y), strided(&x))] {
            let got = layer_scale_residual(&yi, &bias, &gamma, &xi).unwrap();
            same(
                got,
                want.clone(),
                &format!("{dtype:?} layer_scale_residual"),
            );
        }
    }
}

#[test]
fn plane_offsets_is_candles() {
    let mut rng = Rng::new(16);
    for dtype in DTYPES {
        let x = random_tensor(&mut rng, &[2, 3, 4, 5], 3.0, dtype);
        let offsets = random_tensor(&mut rng, &[7], 3.0, dtype);
        let want = plane_offsets_reference(&x, &offsets).unwrap();
        assert_eq!(want.dims(), [2, 3, 7, 4, 5]);
        for input in [x.clone(), strided(&x)] {
            same(
                plane_offsets(&input, &offsets).unwrap(),
                want.clone(),
                "plane_offsets",
            );
        }
    }
}
