//! Compares the CPU kernels, and a few candle ops the model relies on, with the
//! PyTorch ops the original model calls, through libtorch (`tch`).
//!
//! Run with a torch install, e.g.
//! `LIBTORCH_USE_PYTORCH=1 cargo test --release --features torch-tests --test torch_ops`.

use mcstereo::candle::{DType, Device, Tensor};
use mcstereo_kernels as kernels;
use mcstereo_kernels::isa::Tier;
use mcstereo_kernels::{Conv3x3, Tile};
use tch::{Kind, Tensor as TchTensor};

type Result<T> = anyhow::Result<T>;

/// Copies a candle f32 or f64 tensor into a libtorch tensor of the same shape
/// and dtype.
fn to_tch(t: &Tensor) -> Result<TchTensor> {
    let dims: Vec<i64> = t.dims().iter().map(|&d| d as i64).collect();
    let flat = t.flatten_all()?;
    let tch = match t.dtype() {
        DType::F64 => TchTensor::from_slice(&flat.to_vec1::<f64>()?),
        _ => TchTensor::from_slice(&flat.to_dtype(DType::F32)?.to_vec1::<f32>()?),
    };
    Ok(tch.view(dims.as_slice()))
}

/// Flattened values (widened to f64) and shape of a libtorch tensor.
fn from_tch(t: &TchTensor) -> Result<(Vec<f64>, Vec<usize>)> {
    let dims = t.size().iter().map(|&d| d as usize).collect();
    let flat = t.to_kind(Kind::Double).contiguous().view(-1);
    Ok((Vec::<f64>::try_from(&flat)?, dims))
}

fn assert_close(name: &str, got: &Tensor, want: &TchTensor, tol: f32) -> Result<()> {
    let (want, want_dims) = from_tch(want)?;
    assert_eq!(got.dims(), want_dims.as_slice(), "{name}: shape");
    let got: Vec<f64> = got
        .to_dtype(mcstereo::candle::DType::F64)?
        .flatten_all()?
        .to_vec1()?;
    // NaN-aware: a NaN on either side fails the comparison.
    let diff = mcstereo::testing::max_abs_diff_slices(&got, &want);
    assert!(diff <= tol as f64, "{name}: max abs diff {diff} > {tol}");
    Ok(())
}

fn randn(shape: &[usize]) -> Result<Tensor> {
    Ok(Tensor::randn(0f32, 1., shape, &Device::Cpu)?)
}

/// The original's lookup for one level: `grid_sample` on an (N,1,1,len) image
/// at x = disp / 2**level + dx, y = 0, normalised as its bilinear_sampler does.
/// Returns (B,H,W,K,1,2r+1).
fn torch_level_lookup(level: &TchTensor, disp: &TchTensor, lvl: u32, r: i64) -> TchTensor {
    let (b, k, h, w) = disp.size4().unwrap();
    let len = level.size()[3];
    let n = b * h * w;
    let img = level.reshape([n, 1, 1, len]);
    let dx = TchTensor::linspace(
        -r as f64,
        r as f64,
        2 * r + 1,
        (Kind::Float, tch::Device::Cpu),
    );
    let centre = disp.permute([0, 2, 3, 1]).reshape([n, k, 1, 1]) / 2i64.pow(lvl);
    let x = dx.view([1, 1, 2 * r + 1, 1]) + centre;
    let xg = &x * 2.0 / (len - 1) - 1.0;
    let grid = TchTensor::cat(&[xg, x.zeros_like()], -1);
    // bilinear, zeros padding, align_corners = true
    img.grid_sampler(&grid, 0, 0, true)
        .reshape([b, h, w, k, 1, 2 * r + 1])
}

#[test]
fn window_gather_matches_grid_sample() -> Result<()> {
    for &(b, k, h, w, d0, r) in &[
        (2usize, 4usize, 5usize, 7usize, 48usize, 4i64),
        (1, 2, 3, 9, 13, 2),
    ] {
        let d1 = d0 / 2;
        let l0 = randn(&[b, h, w, d0])?;
        let l1 = randn(&[b, h, w, d1])?;
        let disp = Tensor::rand(-6f32, d0 as f32 + 6., (b, k, h, w), &Device::Cpu)?;
        // Integer hypotheses hit the floor() edge cases.
        let disp = Tensor::cat(
            &[disp.narrow(1, 0, 1)?.round()?, disp.narrow(1, 1, k - 1)?],
            1,
        )?;
        let got = kernels::window_gather(&l0, &l1, &disp, r as usize)?;
        let (t0, t1, td) = (to_tch(&l0)?, to_tch(&l1)?, to_tch(&disp)?);
        let c_out = (k * 2 * (2 * r as usize + 1)) as i64;
        let want = TchTensor::cat(
            &[
                torch_level_lookup(&t0, &td, 0, r),
                torch_level_lookup(&t1, &td, 1, r),
            ],
            4,
        )
        .reshape([b as i64, h as i64, w as i64, c_out])
        .permute([0, 3, 1, 2]);
        // Bit-exact against torch CPU builds that fuse the final multiply-add (AVX2).
        assert_close("window_gather", &got, &want, 1e-6)?;
    }
    Ok(())
}

#[test]
fn topk_matches_torch_topk() -> Result<()> {
    for &(b, c, h, w, k) in &[(2usize, 48usize, 5usize, 7usize, 4usize), (1, 9, 3, 11, 9)] {
        let x = randn(&[b, c, h, w])?;
        let got: Vec<u32> = kernels::topk_channels(&x, k)?.flatten_all()?.to_vec1()?;
        let (_, idx) = to_tch(&x)?.topk(k as i64, 1, true, true);
        let want = Vec::<i64>::try_from(&idx.contiguous().view(-1))?;
        let want: Vec<u32> = want.into_iter().map(|i| i as u32).collect();
        assert_eq!(got, want);
    }
    Ok(())
}

#[test]
fn convex_upsample_matches_unfold_formula() -> Result<()> {
    for &(b, h, w, f) in &[(2usize, 5usize, 7usize, 4usize), (1, 3, 4, 2)] {
        let disp = randn(&[b, 1, h, w])?;
        let mask = (randn(&[b, 9 * f * f, h, w])? * 2.0)?;
        let got = kernels::convex_upsample(&disp, &mask, f)?;
        let (b, h, w, f) = (b as i64, h as i64, w as i64, f as i64);
        let m = to_tch(&mask)?
            .view([b, 1, 9, f, f, h, w].as_slice())
            .softmax(2, Kind::Float);
        let up = (to_tch(&disp)? * f as f64).im2col([3, 3], [1, 1], [1, 1], [1, 1]);
        let up = up.view([b, 1, 9, 1, 1, h, w].as_slice());
        let want = (m * up)
            .sum_dim_intlist([2i64].as_slice(), false, Kind::Float)
            .permute([0, 1, 4, 2, 5, 3])
            .reshape([b, 1, f * h, f * w]);
        assert_close("convex_upsample", &got, &want, 1e-5)?;
    }
    Ok(())
}

#[test]
fn instance_norm_matches_torch() -> Result<()> {
    for shape in [[2usize, 3, 5, 7], [1, 16, 9, 11]] {
        let x = randn(&shape)?.affine(2.0, 0.5)?;
        let got = kernels::instance_norm(&x, 1e-5)?;
        let none: Option<&TchTensor> = None;
        let want = to_tch(&x)?.instance_norm(none, none, none, none, true, 0.1, 1e-5, false);
        assert_close("instance_norm", &got, &want, 1e-5)?;
    }
    Ok(())
}

#[test]
fn depthwise_conv_matches_torch_grouped_conv() -> Result<()> {
    for &(b, c, h, w, k) in &[
        (2usize, 4usize, 9usize, 22usize, 7usize),
        (1, 5, 13, 53, 7),
        (2, 3, 4, 5, 3),
    ] {
        let x = randn(&[b, c, h, w])?;
        let wt = (randn(&[c, 1, k, k])? * 0.3)?;
        let bias = randn(&[c])?;
        let got = kernels::depthwise_conv2d(&x, &wt, &bias, Tier::available()[0])?;
        let p = (k / 2) as i64;
        let want = to_tch(&x)?.conv2d(
            &to_tch(&wt)?,
            Some(to_tch(&bias)?),
            [1, 1],
            [p, p],
            [1, 1],
            c as i64,
        );
        assert_close("depthwise_conv2d", &got, &want, 1e-5)?;
    }
    Ok(())
}

#[test]
fn padded_avg_pool_matches_torch() -> Result<()> {
    // The model's avg_pool2d(3, stride 2, padding 1), count_include_pad = True.
    for shape in [[2usize, 3, 7, 9], [1, 4, 8, 10], [2, 2, 5, 6]] {
        let x = randn(&shape)?;
        let got = x
            .pad_with_zeros(2, 1, 1)?
            .pad_with_zeros(3, 1, 1)?
            .avg_pool2d_with_stride(3, 2)?;
        let want = to_tch(&x)?.avg_pool2d([3, 3], [2, 2], [1, 1], false, true, None);
        assert_close("avg_pool2d", &got, &want, 1e-6)?;
    }
    Ok(())
}

#[test]
fn upsample_bilinear_align_corners_matches_torch() -> Result<()> {
    for &((h, w), (oh, ow)) in &[((5usize, 9usize), (10usize, 17usize)), ((3, 5), (5, 9))] {
        let x = randn(&[2, 3, h, w])?;
        let got = x.upsample_bilinear2d(oh, ow, true)?;
        let want = to_tch(&x)?.upsample_bilinear2d([oh as i64, ow as i64], true, None, None);
        assert_close("upsample_bilinear2d", &got, &want, 1e-5)?;
    }
    Ok(())
}

/// ||got - want|| / ||want||, for outputs whose size grows with the inputs.
fn assert_rel_close(name: &str, got: &Tensor, want: &TchTensor, tol: f64) -> Result<()> {
    let (want, dims) = from_tch(want)?;
    let want = Tensor::from_vec(want, dims, &Device::Cpu)?;
    let err = mcstereo::testing::rel_l2(&got.to_dtype(DType::F64)?, &want)?;
    println!("{name}: relative L2 {err:.3e}");
    assert!(err <= tol, "{name}: relative L2 {err:.3e} > {tol:.0e}");
    Ok(())
}

#[test]
fn winograd_conv3x3_matches_torch_conv2d_on_every_tier() -> Result<()> {
    for &(b, c_in, c_out, h, w) in &[
        (1usize, 64usize, 48usize, 24usize, 40usize),
        (2, 5, 7, 9, 13),
    ] {
        let x = randn(&[b, c_in, h, w])?;
        let weight = (randn(&[c_out, c_in, 3, 3])? * 0.1)?;
        let bias = randn(&[c_out])?;
        let want = to_tch(&x)?.conv2d(
            &to_tch(&weight)?,
            Some(to_tch(&bias)?),
            [1, 1],
            [1, 1],
            [1, 1],
            1,
        );
        for tier in Tier::available() {
            // Winograd rounds differently from a direct convolution: measured
            // 3.1e-7 relative here on every tier with F(2x2, 3x3), 6.7e-7 on the
            // model's layers; F(4x4, 3x3) about 5x as much (examples/conv3x3.rs).
            for (tile, bound) in [(Tile::F2x2, 2e-6), (Tile::F4x4, 1e-5)] {
                let conv = Conv3x3::new(&weight, Some(&bias), tier, tile)?;
                assert_rel_close(
                    &format!("winograd {tier} {tile:?} {c_in}->{c_out}"),
                    &conv.forward(&x)?,
                    &want,
                    bound,
                )?;
            }
        }
    }
    Ok(())
}

#[test]
fn gru_gates_and_blend_match_torch() -> Result<()> {
    let (c, h, w) = (6usize, 7usize, 11usize);
    let (zr, cz, cr, hidden) = (
        randn(&[1, 2 * c, h, w])?,
        randn(&[1, c, h, w])?,
        randn(&[1, c, h, w])?,
        randn(&[1, c, h, w])?,
    );
    let (tzr, tcz, tcr, th) = (to_tch(&zr)?, to_tch(&cz)?, to_tch(&cr)?, to_tch(&hidden)?);
    let z = (tzr.narrow(1, 0, c as i64) + &tcz).sigmoid();
    let r = (tzr.narrow(1, c as i64, c as i64) + &tcr).sigmoid();
    let want_gates = TchTensor::cat(&[&z, &(&r * &th)], 1);
    let (q, cq, zc) = (
        randn(&[1, c, h, w])?,
        randn(&[1, c, h, w])?,
        randn(&[1, c, h, w])?.tanh()?,
    );
    let tz = to_tch(&zc)?;
    let want_blend = (1.0 - &tz) * &th + &tz * (to_tch(&q)? + to_tch(&cq)?).tanh();
    for tier in Tier::available() {
        println!("gru: tier {tier}");
        let gru = kernels::Gru::for_tier(tier);
        let gates = gru.gates(&zr, &cz, &cr, &hidden)?;
        assert_close("gru_gates", &gates, &want_gates, 1e-6)?;
        let blend = gru.blend(&q, &cq, &zc, &hidden)?;
        assert_close("gru_blend", &blend, &want_blend, 1e-6)?;
    }
    Ok(())
}

/// The original's volume: for each d, `(left[..., d:] * right[..., :W-d]).mean(1)`,
/// zero where x < d.
fn torch_volume(left: &TchTensor, right: &TchTensor, depth: i64) -> TchTensor {
    let (b, _, h, w) = left.size4().unwrap();
    let out = TchTensor::zeros([b, depth, h, w], (left.kind(), tch::Device::Cpu));
    for d in 0..depth.min(w) {
        let prod =
            (left.narrow(3, d, w - d) * right.narrow(3, 0, w - d)).mean_dim(1, false, left.kind());
        out.narrow(1, d, 1)
            .narrow(3, d, w - d)
            .copy_(&prod.unsqueeze(1));
    }
    out
}

#[test]
fn correlation_volume_matches_torch_in_f32_and_f64() -> Result<()> {
    for dtype in [DType::F32, DType::F64] {
        let (left, right) = (
            randn(&[1, 16, 5, 30])?.to_dtype(dtype)?,
            randn(&[1, 16, 5, 30])?.to_dtype(dtype)?,
        );
        let want = torch_volume(&to_tch(&left)?, &to_tch(&right)?, 12);
        let tol = if dtype == DType::F64 { 1e-12 } else { 1e-5 };
        assert_close(
            &format!("correlation volume {dtype:?}"),
            &kernels::correlation_volume(&left, &right, 12, Tier::available()[0])?,
            &want,
            tol,
        )?;
    }
    Ok(())
}

#[test]
fn transposed_conv_matches_torch_in_f32_and_f64() -> Result<()> {
    for dtype in [DType::F32, DType::F64] {
        let x = randn(&[1, 8, 6, 10])?.to_dtype(dtype)?;
        let weight = (randn(&[8, 5, 4, 4])? * 0.2)?.to_dtype(dtype)?;
        let want = to_tch(&x)?.conv_transpose2d(
            &to_tch(&weight)?,
            None::<TchTensor>,
            [2, 2],
            [1, 1],
            [0, 0],
            1,
            [1, 1],
        );
        let tol = if dtype == DType::F64 { 1e-12 } else { 1e-5 };
        assert_close(
            &format!("conv_transpose2d {dtype:?}"),
            &kernels::conv_transpose2d_s2(&x, &weight)?,
            &want,
            tol,
        )?;
    }
    Ok(())
}
