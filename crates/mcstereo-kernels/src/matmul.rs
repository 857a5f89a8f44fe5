//! `lhs.matmul(rhs)` for the 2-D products of the encoders, through the `gemm`
//! crate with the arguments candle's CPU matmul passes it, so the bits are
//! candle's. Two things differ:
//! - The output is not zeroed first. candle allocates it with `vec![0; m * n]`,
//!   a serial `memset` of up to 8 MiB per ConvNeXt MLP layer in f64, with the
//!   other cores idle meanwhile.
//!   gemm does not read the destination when told not to (`read_dst = false`
//!   sets its `alpha` to zero, and the kernels then only write).
//! - The GEMM splits over the threads of the pool it runs on, where candle asks
//!   for one share per logical CPU whatever the pool.

use candle_core::{Device, Result, Tensor, WithDType};
use gemm::Parallelism;

use super::{route, with_cpu_slices, Route, Takes};

/// `lhs.matmul(rhs)`; other shapes, layouts, devices and dtypes go to candle.
pub fn matmul(lhs: &Tensor, rhs: &Tensor) -> Result<Tensor> {
    let reference = || matmul_reference(lhs, rhs);
    let (Ok((m, k)), Ok((rhs_k, n))) = (lhs.dims2(), rhs.dims2()) else {
        return reference();
    };
    if k != rhs_k || m * n * k == 0 || !lhs.is_contiguous() || !rhs.is_contiguous() {
        return reference();
    }
    match route(&[lhs, rhs], Takes::F32OrF64) {
        Route::F32 => gemm_typed::<f32>(lhs, rhs, (m, k, n)),
        Route::F64 => gemm_typed::<f64>(lhs, rhs, (m, k, n)),
        Route::Reference => reference(),
    }
}

pub fn matmul_reference(lhs: &Tensor, rhs: &Tensor) -> Result<Tensor> {
    lhs.matmul(rhs)
}

fn gemm_typed<T: WithDType>(
    lhs: &Tensor,
    rhs: &Tensor,
    (m, k, n): (usize, usize, usize),
) -> Result<Tensor> {
    let threads = rayon::current_num_threads();
    let parallelism = if threads > 1 {
        Parallelism::Rayon(threads)
    } else {
        Parallelism::None
    };
    let mut dst = Vec::<T>::with_capacity(m * n);
    with_cpu_slices::<T, 2, _>([lhs, rhs], "matmul", |[a, b]| {
        // SAFETY: `dst` has room for m * n elements and is its own buffer.
        unsafe { gemm_into(a, b, dst.as_mut_ptr(), (m, k, n), parallelism) }
    })?;
    // SAFETY: gemm wrote all m * n elements (see above).
    unsafe { dst.set_len(m * n) };
    Tensor::from_vec(dst, (m, n), &Device::Cpu)
}

/// `dst = a · b` for row-major `a` (m x k) and `b` (k x n), through gemm with
/// the arguments candle's CPU matmul passes it, so the bits are candle's.
///
/// # Safety
/// `dst` must be valid for writes of m * n elements (row-major, stride n) and
/// overlap neither input. With `read_dst` false gemm writes every one of them
/// and reads none, so they need not be initialised.
pub(crate) unsafe fn gemm_into<T: WithDType>(
    a: &[T],
    b: &[T],
    dst: *mut T,
    (m, k, n): (usize, usize, usize),
    parallelism: Parallelism,
) {
    assert!(
        a.len() == m * k && b.len() == k * n,
        "gemm_into: input sizes"
    );
    // SAFETY: `a` and `b` hold m * k and k * n elements (asserted), row-major
    // with the strides given; the caller vouches for `dst`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            T::zero(),
            T::one(),
            false,
            false,
            false,
            parallelism,
        )
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Result, Tensor};

    use super::{matmul, matmul_reference};

    fn bits(t: &Tensor) -> Result<Vec<f64>> {
        t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()
    }

    /// The shapes of the ConvNeXt MLPs (128 -> 512 -> 128, 256 -> 1024 -> 256),
    /// odd sizes that leave partial micro-kernel tiles, a single row (gemm's
    /// matrix-vector path) and a strided lhs, on one and two threads.
    #[test]
    fn gives_candles_bits() -> Result<()> {
        let shapes = [
            (2048, 128, 512),
            (512, 1024, 256),
            (37, 19, 53),
            (1, 64, 40),
            (300, 7, 1),
        ];
        for threads in crate::testing::thread_counts([1, 2]) {
            for dtype in [DType::F32, DType::F64] {
                let randn = |dims| Tensor::randn(0f32, 1.0, dims, &Device::Cpu)?.to_dtype(dtype);
                let mut cases = shapes
                    .iter()
                    .map(|&(m, k, n)| Ok((randn((m, k))?, randn((k, n))?)))
                    .collect::<Result<Vec<_>>>()?;
                cases.push((randn((9, 30))?.t()?, randn((9, 4))?));
                for (a, b) in &cases {
                    let ours = crate::testing::on_threads(threads, || matmul(a, b))?;
                    let want = matmul_reference(a, b)?;
                    assert_eq!(ours.dims(), want.dims());
                    assert!(
                        bits(&ours)? == bits(&want)?,
                        "{dtype:?} {:?} x {:?}, {threads} threads",
                        a.dims(),
                        b.dims()
                    );
                }
            }
        }
        println!("matmul: {} matmuls", crate::isa::matmul_isa().name());
        Ok(())
    }
}
