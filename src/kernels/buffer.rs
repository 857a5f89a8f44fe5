//! Output buffers for the kernels and the element-wise ops.

use std::mem::MaybeUninit;

use candle_core::WithDType;
use rayon::prelude::*;

/// Elements zeroed per rayon task.
const CHUNK: usize = 64 * 1024;

/// `vec![T::zero(); n]`, zeroed on the rayon pool.
///
/// glibc's `calloc` clears a block it recycles from its heap on the calling
/// thread, so every output buffer of an iteration began with a serial
/// `memset`: about 2.5 % of a 2-thread run's samples (`perf record` at
/// 128x256), each one a stretch where the other core waits.
pub(crate) fn zeroed<T: WithDType>(n: usize) -> Vec<T> {
    if n <= CHUNK {
        return vec![T::zero(); n];
    }
    let mut v = Vec::with_capacity(n);
    v.spare_capacity_mut()[..n]
        .par_chunks_mut(CHUNK)
        .for_each(|c| c.fill(MaybeUninit::new(T::zero())));
    // SAFETY: the capacity is at least `n`, and the loop above wrote each of
    // the first `n` elements.
    unsafe { v.set_len(n) };
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zeroed_is_all_zero_at_every_size() {
        for n in [0, 1, CHUNK, CHUNK + 1, 3 * CHUNK + 7] {
            // Dirty the heap first so a recycled block would show stale values.
            drop(vec![7f32; n]);
            let v = zeroed::<f32>(n);
            assert_eq!(v.len(), n);
            assert!(
                v.iter().all(|&x| x == 0.0 && x.is_sign_positive()),
                "n = {n}"
            );
        }
        assert!(zeroed::<f64>(2 * CHUNK + 3).iter().all(|&x| x == 0.0));
    }
}
