//! The ConvGRU's element-wise gate math, fused into two passes.
//!
//! Unfused, one GRU step is ten candle ops (adds, sigmoids, tanh, products),
//! each a full pass over the hidden state, and candle's tanh runs on one thread.
//! Here each pass reads its inputs once, on all rayon threads, with the same
//! per-element formulas as the references, so results are identical.

use super::{route, with_cpu_slices, Route, Takes};
use candle_core::{bail, Result, Tensor};
use rayon::prelude::*;

/// Elements per rayon task: big enough to amortise scheduling.
const CHUNK: usize = 16 * 1024;

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `(z, r * h)` stacked along channels, (B, 2C, H, W), where
/// `z = sigmoid(zr[:, :C] + cz)` and `r = sigmoid(zr[:, C:] + cr)`.
pub fn gru_gates(zr: &Tensor, cz: &Tensor, cr: &Tensor, h: &Tensor) -> Result<Tensor> {
    let (b, c2, hh, w) = zr.dims4()?;
    if c2 != 2 * h.dim(1)?
        || h.dims() != cz.dims()
        || h.dims() != cr.dims()
        || h.dims4()? != (b, c2 / 2, hh, w)
    {
        bail!(
            "gru_gates: zr {:?} must have twice the channels of h {:?}, cz, cr",
            zr.dims(),
            h.dims()
        );
    }
    if route(&[zr, cz, cr, h], Takes::F32) != Route::F32 || b != 1 {
        return gru_gates_reference(zr, cz, cr, h);
    }
    let (zr, cz, cr, h) = (
        zr.contiguous()?,
        cz.contiguous()?,
        cr.contiguous()?,
        h.contiguous()?,
    );
    let n = h.elem_count();
    let mut out = vec![0f32; 2 * n];
    with_cpu_slices([&zr, &cz, &cr, &h], "gru_gates", |s: [&[f32]; 4]| {
        let (zr, cz, cr, h) = (s[0], s[1], s[2], s[3]);
        let (z_out, rh_out) = out.split_at_mut(n);
        z_out
            .par_chunks_mut(CHUNK)
            .zip(rh_out.par_chunks_mut(CHUNK))
            .enumerate()
            .for_each(|(i, (z, rh))| {
                let o = i * CHUNK;
                for j in 0..z.len() {
                    z[j] = sigmoid(zr[o + j] + cz[o + j]);
                    rh[j] = sigmoid(zr[n + o + j] + cr[o + j]) * h[o + j];
                }
            });
    })?;
    Tensor::from_vec(out, (b, c2, hh, w), zr.device())
}

pub fn gru_gates_reference(zr: &Tensor, cz: &Tensor, cr: &Tensor, h: &Tensor) -> Result<Tensor> {
    let c = h.dim(1)?;
    let z = candle_nn::ops::sigmoid(&(zr.narrow(1, 0, c)? + cz)?)?;
    let r = candle_nn::ops::sigmoid(&(zr.narrow(1, c, c)? + cr)?)?;
    Tensor::cat(&[z, (r * h)?], 1)
}

/// The new hidden state `(1 - z) h + z tanh(q + cq)`.
pub fn gru_blend(q: &Tensor, cq: &Tensor, z: &Tensor, h: &Tensor) -> Result<Tensor> {
    if q.dims() != cq.dims() || q.dims() != z.dims() || q.dims() != h.dims() {
        bail!(
            "gru_blend: shapes differ: q {:?}, cq {:?}, z {:?}, h {:?}",
            q.dims(),
            cq.dims(),
            z.dims(),
            h.dims()
        );
    }
    if route(&[q, cq, z, h], Takes::F32) != Route::F32 {
        return gru_blend_reference(q, cq, z, h);
    }
    let (q, cq, z, h) = (
        q.contiguous()?,
        cq.contiguous()?,
        z.contiguous()?,
        h.contiguous()?,
    );
    let mut out = vec![0f32; h.elem_count()];
    with_cpu_slices([&q, &cq, &z, &h], "gru_blend", |s: [&[f32]; 4]| {
        let (q, cq, z, h) = (s[0], s[1], s[2], s[3]);
        out.par_chunks_mut(CHUNK).enumerate().for_each(|(i, dst)| {
            let o = i * CHUNK;
            for (j, d) in dst.iter_mut().enumerate() {
                let (zj, hj) = (z[o + j], h[o + j]);
                *d = (1.0 - zj) * hj + zj * (q[o + j] + cq[o + j]).tanh();
            }
        });
    })?;
    Tensor::from_vec(out, h.shape(), h.device())
}

pub fn gru_blend_reference(q: &Tensor, cq: &Tensor, z: &Tensor, h: &Tensor) -> Result<Tensor> {
    let q = (q + cq)?.tanh()?;
    (z.affine(-1.0, 1.0)? * h)? + (z * q)?
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn randn(c: usize, h: usize, w: usize) -> Tensor {
        Tensor::randn(0f32, 2., (1, c, h, w), &Device::Cpu).unwrap()
    }

    fn assert_identical(a: &Tensor, b: &Tensor) {
        let (a, b) = (
            a.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            b.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        );
        assert_eq!(a, b, "kernel and reference must agree bit for bit");
    }

    #[test]
    fn gates_match_reference() {
        for (c, h, w) in [(1, 1, 1), (3, 5, 7), (128, 32, 65)] {
            let (zr, cz, cr, hid) = (
                randn(2 * c, h, w),
                randn(c, h, w),
                randn(c, h, w),
                randn(c, h, w),
            );
            assert_identical(
                &gru_gates(&zr, &cz, &cr, &hid).unwrap(),
                &gru_gates_reference(&zr, &cz, &cr, &hid).unwrap(),
            );
        }
    }

    #[test]
    fn blend_matches_reference() {
        for (c, h, w) in [(1, 1, 1), (3, 5, 7), (128, 32, 65)] {
            let (q, cq, hid) = (randn(c, h, w), randn(c, h, w), randn(c, h, w));
            let z = candle_nn::ops::sigmoid(&randn(c, h, w)).unwrap();
            assert_identical(
                &gru_blend(&q, &cq, &z, &hid).unwrap(),
                &gru_blend_reference(&q, &cq, &z, &hid).unwrap(),
            );
        }
    }

    #[test]
    fn blend_is_the_gru_convex_combination() {
        let one = |v: f32| {
            Tensor::new(&[v], &Device::Cpu)
                .unwrap()
                .reshape((1, 1, 1, 1))
                .unwrap()
        };
        // z = 0 keeps h; z = 1 takes tanh(q + cq).
        let kept = gru_blend(&one(0.3), &one(0.2), &one(0.0), &one(-1.5)).unwrap();
        assert_eq!(
            kept.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            vec![-1.5]
        );
        let taken = gru_blend(&one(0.3), &one(0.2), &one(1.0), &one(-1.5)).unwrap();
        assert_eq!(
            taken.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            vec![0.5f32.tanh()]
        );
    }

    #[test]
    fn mismatched_shapes_are_errors() {
        assert!(gru_blend(
            &randn(2, 3, 3),
            &randn(2, 3, 3),
            &randn(2, 3, 3),
            &randn(3, 3, 3)
        )
        .is_err());
        assert!(gru_gates(
            &randn(3, 3, 3),
            &randn(2, 3, 3),
            &randn(2, 3, 3),
            &randn(2, 3, 3)
        )
        .is_err());
    }
}
