use candle_core::{DType, Device, Result, Tensor};

use super::{Block, Conv3x3F64, Rows, Transforms};
use crate::f43::{patch_transform, tile_transform, PATCH, TILE};
use crate::isa::Tier;
use crate::test_util::max_abs_diff;
use crate::testing::{on_threads, random_tensor, thread_counts, Rng};

/// Against candle's f64 conv2d, at sizes that leave partial tiles and
/// blocks, `conv1`'s channels among them, with and without bias, on one
/// and two threads. The bound is on the largest error over the largest
/// output: 2.2e-14 at 256 channels, 32x64, when this was written.
#[test]
fn matches_a_direct_convolution() -> Result<()> {
    let dev = Device::Cpu;
    let cases = [
        (1, 3, 5, 1, 1),
        (1, 256, 256, 12, 20),
        (2, 8, 4, 9, 14),
        (1, 16, 24, 20, 33),
        (1, 5, 7, 4, 4),
    ];
    for threads in thread_counts([1, 2]) {
        for &(b, c_in, c_out, h, w) in &cases {
            let x = Tensor::randn(0f64, 1.0, (b, c_in, h, w), &dev)?;
            let weight = Tensor::randn(0f64, 1.0, (c_out, c_in, 3, 3), &dev)?;
            let bias = Tensor::randn(0f64, 1.0, c_out, &dev)?;
            for bias in [None, Some(&bias)] {
                let conv = Conv3x3F64::new(&weight, bias, Tier::available()[0])?;
                let ours = on_threads(threads, || conv.forward(&x))?;
                let mut want = x.conv2d(&weight, 1, 1, 1, 1)?;
                if let Some(bias) = bias {
                    want = want.broadcast_add(&bias.reshape((1, c_out, 1, 1))?)?;
                }
                let scale = want.abs()?.max_all()?.to_scalar::<f64>()?;
                let err = max_abs_diff(&ours, &want)? / scale;
                assert!(
                    err < 1e-13,
                    "{:?}: relative error {err:e}",
                    (b, c_in, c_out, h, w)
                );
            }
        }
    }
    Ok(())
}

/// The transforms of every tier, a group of tiles at a time, give the bits of
/// the scalar transforms below (tile by tile, pixel by pixel, as this kernel
/// ran before): at widths of whole and partial groups of tiles, heights of
/// partial tiles and blocks, a batch of two, on one and two threads.
#[test]
fn every_tier_gives_the_bits_of_the_scalar_transforms() -> Result<()> {
    let mut rng = Rng::new(42);
    let cases = [
        (2, 3, 5, 1, 1),
        (1, 7, 6, 9, 37),
        (2, 4, 3, 13, 64),
        (1, 5, 4, 17, 66),
        (1, 64, 48, 10, 130),
    ];
    for &(b, c_in, c_out, h, w) in &cases {
        let x = random_tensor(&mut rng, (b, c_in, h, w), 3.0, DType::F64);
        let weight = random_tensor(&mut rng, (c_out, c_in, 3, 3), 1.0, DType::F64);
        let bias = random_tensor(&mut rng, c_out, 1.0, DType::F64);
        for bias in [None, Some(&bias)] {
            for tier in Tier::available() {
                let conv = Conv3x3F64::new(&weight, bias, tier)?;
                let scalar = Transforms {
                    input: scalar_input,
                    output: scalar_output,
                };
                let want = bits(&conv.forward_with(&x, scalar)?)?;
                for threads in thread_counts([1, 2]) {
                    let got = bits(&on_threads(threads, || conv.forward(&x))?)?;
                    let case = (b, c_in, c_out, h, w, bias.is_some(), tier, threads);
                    assert!(got == want, "{case:?}: bits differ");
                }
            }
        }
    }
    Ok(())
}

fn bits(t: &Tensor) -> Result<Vec<u64>> {
    let values = t.flatten_all()?.to_vec1::<f64>()?;
    Ok(values.into_iter().map(f64::to_bits).collect())
}

/// (tile row, tile column) of each of the block's tiles, in the order of its
/// column in `v` and `m`.
fn tile_positions(block: &Block) -> impl Iterator<Item = (usize, usize)> {
    let cols = block.tile_cols();
    block
        .rows
        .clone()
        .flat_map(move |ty| (0..cols).map(move |tx| (ty, tx)))
}

/// `super::input_transform`, one tile and one value at a time.
fn scalar_input(input: &[f64], c_in: usize, block: &Block, v: &mut [f64]) {
    let (h, w) = (block.h, block.w);
    let tiles = block.tiles();
    for ci in 0..c_in {
        let plane = &input[ci * h * w..(ci + 1) * h * w];
        for (t, (ty, tx)) in tile_positions(block).enumerate() {
            let at = |i: usize, j: usize| {
                let y = (ty * TILE + i).wrapping_sub(1);
                let x = (tx * TILE + j).wrapping_sub(1);
                if y < h && x < w {
                    plane[y * w + x]
                } else {
                    0.0
                }
            };
            patch_transform(at, |p, value| v[(p * c_in + ci) * tiles + t] = value);
        }
    }
}

/// `super::output_transform`, one tile and one pixel at a time.
fn scalar_output(m: &[f64], bias: Option<&[f64]>, block: &Block, out: &mut [Rows]) {
    let (h, w) = (block.h, block.w);
    let (c_out, tiles) = (out.len(), block.tiles());
    for (co, rows) in out.iter_mut().enumerate() {
        let b = bias.map_or(0.0, |b| b[co]);
        for (t, (ty, tx)) in tile_positions(block).enumerate() {
            let at = |i: usize, j: usize| m[((i * PATCH + j) * c_out + co) * tiles + t];
            tile_transform(at, |i, j, value| {
                let (y, x) = (ty * TILE + i, tx * TILE + j);
                if y < h && x < w {
                    rows[(y - TILE * block.rows.start) * w + x].write(value + b);
                }
            });
        }
    }
}

#[test]
fn refuses_other_inputs() -> Result<()> {
    let dev = Device::Cpu;
    let tier = Tier::PORTABLE;
    let conv = Conv3x3F64::new(&Tensor::zeros((2, 3, 3, 3), DType::F64, &dev)?, None, tier)?;
    assert!(conv
        .forward(&Tensor::zeros((1, 3, 4, 4), DType::F32, &dev)?)
        .is_err());
    assert!(conv
        .forward(&Tensor::zeros((1, 4, 4, 4), DType::F64, &dev)?)
        .is_err());
    let wrong = Tensor::zeros((2, 3, 2, 2), DType::F64, &dev)?;
    assert!(Conv3x3F64::new(&wrong, None, tier).is_err());
    let empty = conv.forward(&Tensor::zeros((1, 3, 0, 4), DType::F64, &dev)?)?;
    assert_eq!(empty.dims(), [1, 2, 0, 4]);
    Ok(())
}
