//! The ConvGRU's element-wise gate math, fused into two passes.
//!
//! Unfused, one GRU step is ten candle ops (adds, sigmoids, tanh, products),
//! each a full pass over the hidden state, and candle's tanh runs on one thread.
//! Here each pass reads its inputs once, on all rayon threads, with the
//! branch-free `simd_math` sigmoid and tanh compiled once per tier ([`Gru`]
//! keeps the tier it was made for). Every tier gives the same bits; against the
//! candle references (libm's `expf` and `tanhf`) results differ by a few ulp.

use std::mem::MaybeUninit;

use super::isa::{self, Tier};
use super::simd_math::{sigmoid, tanh};
use super::{filled, route, with_cpu_slices, Route, Takes};
use candle_core::{bail, Result, Tensor};
use rayon::prelude::*;

/// Elements per rayon task: big enough to amortise scheduling.
const CHUNK: usize = 16 * 1024;

/// The GRU passes on one tier, chosen at construction.
#[derive(Clone, Copy, Debug)]
pub struct Gru {
    tier: Tier,
}

impl Gru {
    /// The passes compiled for `tier`, kept for every call.
    pub fn for_tier(tier: Tier) -> Self {
        Self { tier }
    }

    /// The tier these passes run on.
    pub fn tier(&self) -> Tier {
        self.tier
    }

    /// `(z, r * h)` stacked along channels, (B, 2C, H, W), where
    /// `z = sigmoid(zr[:, :C] + cz)` and `r = sigmoid(zr[:, C:] + cr)`.
    pub fn gates(&self, zr: &Tensor, cz: &Tensor, cr: &Tensor, h: &Tensor) -> Result<Tensor> {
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
        // Not zeroed first: the passes write every element (below).
        let mut out = Vec::with_capacity(2 * n);
        let pass = gates_for(self.tier);
        with_cpu_slices([&zr, &cz, &cr, &h], "gru_gates", |s: [&[f32]; 4]| {
            let (zr, cz, cr, h) = (s[0], s[1], s[2], s[3]);
            let (z_out, rh_out) = out.spare_capacity_mut()[..2 * n].split_at_mut(n);
            z_out
                .par_chunks_mut(CHUNK)
                .zip(rh_out.par_chunks_mut(CHUNK))
                .enumerate()
                .for_each(|(i, (z, rh))| {
                    let (o, len) = (i * CHUNK, z.len());
                    let inputs = [
                        &zr[o..][..len],
                        &zr[n + o..][..len],
                        &cz[o..][..len],
                        &cr[o..][..len],
                        &h[o..][..len],
                    ];
                    // SAFETY: picked for `self.tier`, which this CPU runs.
                    unsafe { pass(inputs, z, rh) };
                });
        })?;
        // SAFETY: the capacity is 2n; the chunks cover both halves, and the
        // pass writes each element of its `z` and `rh` chunks.
        unsafe { out.set_len(2 * n) };
        Tensor::from_vec(out, (b, c2, hh, w), zr.device())
    }

    /// The new hidden state `(1 - z) h + z tanh(q + cq)`.
    pub fn blend(&self, q: &Tensor, cq: &Tensor, z: &Tensor, h: &Tensor) -> Result<Tensor> {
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
        let pass = blend_for(self.tier);
        let out = with_cpu_slices([&q, &cq, &z, &h], "gru_blend", |s: [&[f32]; 4]| {
            filled(h.elem_count(), CHUNK, |at, dst| {
                let inputs = s.map(|x| &x[at..][..dst.len()]);
                // SAFETY: picked for `self.tier`, which this CPU runs.
                unsafe { pass(inputs, dst) };
            })
        })?;
        Tensor::from_vec(out, h.shape(), h.device())
    }
}

isa::tiered! {
    /// `([zr_z, zr_r, cz, cr, h], z, rh)`, all of one length.
    fn gates_for(inputs: [&[f32]; 5], z: &mut [MaybeUninit<f32>], rh: &mut [MaybeUninit<f32>]) => gates_pass, Gru
}

isa::tiered! {
    /// `([q, cq, z, h], out)`, all of one length.
    fn blend_for(inputs: [&[f32]; 4], out: &mut [f32]) => blend_pass, Gru
}

#[inline(always)]
fn gates_pass(
    [zz, zr, cz, cr, h]: [&[f32]; 5],
    z: &mut [MaybeUninit<f32>],
    rh: &mut [MaybeUninit<f32>],
) {
    let n = z.len();
    let (zz, zr, cz, cr, h, rh) = (
        &zz[..n],
        &zr[..n],
        &cz[..n],
        &cr[..n],
        &h[..n],
        &mut rh[..n],
    );
    for j in 0..n {
        z[j].write(sigmoid(zz[j] + cz[j]));
        rh[j].write(sigmoid(zr[j] + cr[j]) * h[j]);
    }
}

#[inline(always)]
fn blend_pass([q, cq, z, h]: [&[f32]; 4], out: &mut [f32]) {
    let n = out.len();
    let (q, cq, z, h) = (&q[..n], &cq[..n], &z[..n], &h[..n]);
    for j in 0..n {
        out[j] = (1.0 - z[j]) * h[j] + z[j] * tanh(q[j] + cq[j]);
    }
}

pub fn gru_gates_reference(zr: &Tensor, cz: &Tensor, cr: &Tensor, h: &Tensor) -> Result<Tensor> {
    let c = h.dim(1)?;
    let z = candle_nn::ops::sigmoid(&(zr.narrow(1, 0, c)? + cz)?)?;
    let r = candle_nn::ops::sigmoid(&(zr.narrow(1, c, c)? + cr)?)?;
    Tensor::cat(&[z, (r * h)?], 1)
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

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    /// Every element within `ulps` f32 ulp of `scale` (per element) of the reference.
    fn assert_close(a: &Tensor, b: &Tensor, scale: &[f32], ulps: f32, what: &str) {
        for ((x, y), s) in values(a).iter().zip(values(b)).zip(scale) {
            let tol = ulps * f32::EPSILON * s.abs().max(f32::MIN_POSITIVE);
            assert!(
                (x - y).abs() <= tol,
                "{what}: {x} against {y} (tolerance {tol:e})"
            );
        }
    }

    /// Every tier, each checked against the candle reference (libm's expf and tanhf)
    /// and against the first tier bit for bit.
    fn for_each_tier(mut f: impl FnMut(Gru) -> Tensor) {
        let mut first: Option<(Tier, Vec<f32>)> = None;
        for tier in Tier::available() {
            println!("gru: tier {tier}");
            let out = values(&f(Gru::for_tier(tier)));
            match &first {
                None => first = Some((tier, out)),
                Some((i0, v0)) => assert!(&out == v0, "{tier} and {i0} differ"),
            }
        }
    }

    #[test]
    fn gates_match_reference_on_every_tier() {
        for (c, h, w) in [(1, 1, 1), (3, 5, 7), (128, 32, 65)] {
            let (zr, cz, cr, hid) = (
                randn(2 * c, h, w),
                randn(c, h, w),
                randn(c, h, w),
                randn(c, h, w),
            );
            let reference = gru_gates_reference(&zr, &cz, &cr, &hid).unwrap();
            let scale = values(&reference);
            for_each_tier(|gru| {
                let out = gru.gates(&zr, &cz, &cr, &hid).unwrap();
                // Our sigmoid and libm's are each within 2 ulp; the product adds one rounding.
                assert_close(&out, &reference, &scale, 4.0, "gates");
                out
            });
        }
    }

    #[test]
    fn blend_matches_reference_on_every_tier() {
        for (c, h, w) in [(1, 1, 1), (3, 5, 7), (128, 32, 65)] {
            let (q, cq, hid) = (randn(c, h, w), randn(c, h, w), randn(c, h, w));
            let z = candle_nn::ops::sigmoid(&randn(c, h, w)).unwrap();
            let reference = gru_blend_reference(&q, &cq, &z, &hid).unwrap();
            // Errors scale with the terms, |h| + 1, not with their possibly cancelling sum.
            let scale: Vec<f32> = values(&hid).iter().map(|v| v.abs() + 1.0).collect();
            for_each_tier(|gru| {
                let out = gru.blend(&q, &cq, &z, &hid).unwrap();
                assert_close(&out, &reference, &scale, 4.0, "blend");
                out
            });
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
        let gru = Gru::for_tier(Tier::PORTABLE);
        // z = 0 keeps h; z = 1 takes tanh(q + cq).
        let kept = gru
            .blend(&one(0.3), &one(0.2), &one(0.0), &one(-1.5))
            .unwrap();
        assert_eq!(values(&kept), vec![-1.5]);
        let taken = values(
            &gru.blend(&one(0.3), &one(0.2), &one(1.0), &one(-1.5))
                .unwrap(),
        )[0];
        let exact = 0.5f64.tanh();
        assert!((taken as f64 - exact).abs() <= 2.0 * f32::EPSILON as f64 * exact);
    }

    #[test]
    fn tier_is_kept() {
        for tier in Tier::available() {
            assert_eq!(Gru::for_tier(tier).tier(), tier);
        }
    }

    #[test]
    fn mismatched_shapes_are_errors() {
        let gru = Gru::for_tier(Tier::PORTABLE);
        assert!(gru
            .blend(
                &randn(2, 3, 3),
                &randn(2, 3, 3),
                &randn(2, 3, 3),
                &randn(3, 3, 3)
            )
            .is_err());
        assert!(gru
            .gates(
                &randn(3, 3, 3),
                &randn(2, 3, 3),
                &randn(2, 3, 3),
                &randn(2, 3, 3)
            )
            .is_err());
    }
}
