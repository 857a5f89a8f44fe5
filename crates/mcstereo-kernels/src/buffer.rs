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
/// `memset`, a stretch where the other cores wait (see docs/kernels.md,
/// the serial stretches).
pub(crate) fn zeroed<T: WithDType>(n: usize) -> Vec<T> {
    filled(n, CHUNK, |_, _| {})
}

/// A buffer of `n` elements whose chunks of `chunk` elements `fill(offset,
/// chunk)` writes in parallel. Each chunk is zeroed just before its fill, while
/// it is in cache, rather than in a pass of its own over the whole buffer.
pub(crate) fn filled<T: WithDType>(
    n: usize,
    chunk: usize,
    fill: impl Fn(usize, &mut [T]) + Sync,
) -> Vec<T> {
    let mut v = Vec::with_capacity(n);
    fill_uninit(&mut v.spare_capacity_mut()[..n], chunk, fill);
    // SAFETY: the capacity is at least `n`, and `fill_uninit` wrote each of
    // the first `n` elements.
    unsafe { v.set_len(n) };
    v
}

/// [`filled`] for a part of a buffer: writes every element of `dst`.
pub(crate) fn fill_uninit<T: WithDType>(
    dst: &mut [MaybeUninit<T>],
    chunk: usize,
    fill: impl Fn(usize, &mut [T]) + Sync,
) {
    let zeroed_then_filled = |at, c: &mut [MaybeUninit<T>]| {
        c.fill(MaybeUninit::new(T::zero()));
        // SAFETY: every element of `c` was written on the line above, and
        // `MaybeUninit<T>` has the layout of `T`.
        let c = unsafe { &mut *(c as *mut [MaybeUninit<T>] as *mut [T]) };
        fill(at, c);
    };
    write_chunks(dst, chunk, zeroed_then_filled);
}

/// [`filled`] without the zeros, for the ops that plainly write each element
/// of each chunk themselves: the zeroing was a `memset` per output.
///
/// # Safety
/// `fill(offset, chunk)` must write every element of `chunk`.
pub(crate) unsafe fn written<T: Send>(
    n: usize,
    chunk: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<T>]) + Sync,
) -> Vec<T> {
    let mut v = Vec::with_capacity(n);
    write_chunks(&mut v.spare_capacity_mut()[..n], chunk, fill);
    // SAFETY: the capacity is at least `n`, and the caller vouches that
    // `fill` wrote each of the first `n` elements.
    unsafe { v.set_len(n) };
    v
}

/// `fill(offset, chunk)` for the chunks of `chunk` elements of `dst`, in parallel.
fn write_chunks<T: Send>(
    dst: &mut [MaybeUninit<T>],
    chunk: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<T>]) + Sync,
) {
    let chunk = chunk.max(1);
    dst.par_chunks_mut(chunk)
        .enumerate()
        .for_each(|(i, c)| fill(i * chunk, c));
}

/// A pointer into an output buffer, handed to the rayon workers that write
/// disjoint parts of it. Whoever writes through it upholds that: no element is
/// written by two workers or read while they run.
#[derive(Clone, Copy)]
pub(crate) struct SendPtr<T>(pub *mut T);
// SAFETY: the workers get disjoint regions of one buffer (see above).
unsafe impl<T: Send> Send for SendPtr<T> {}
// SAFETY: as for Send; the workers never write the same element.
unsafe impl<T: Send> Sync for SendPtr<T> {}

impl<T> SendPtr<T> {
    /// The pointer. A closure that calls this captures the whole `SendPtr`
    /// (closures capture the fields they name, and a bare `*mut T` is not `Sync`).
    pub(crate) fn ptr(self) -> *mut T {
        self.0
    }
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

    #[test]
    fn filled_hands_each_chunk_its_offset() {
        for (n, chunk) in [(0, 4), (10, 4), (12, 4), (7, 100), (5, 0)] {
            let v = filled::<f32>(n, chunk, |at, c| {
                for (i, x) in c.iter_mut().enumerate() {
                    *x = (at + i) as f32;
                }
            });
            let want: Vec<f32> = (0..n).map(|i| i as f32).collect();
            assert_eq!(v, want, "n = {n}, chunk = {chunk}");
        }
    }

    #[test]
    fn written_hands_each_chunk_its_offset() {
        for (n, chunk) in [(0, 4), (10, 4), (12, 4), (7, 100), (5, 0)] {
            // SAFETY: the loop writes each element of each chunk.
            let v = unsafe {
                written::<u64>(n, chunk, |at, c| {
                    for (i, x) in c.iter_mut().enumerate() {
                        x.write((at + i) as u64);
                    }
                })
            };
            let want: Vec<u64> = (0..n as u64).collect();
            assert_eq!(v, want, "n = {n}, chunk = {chunk}");
        }
    }
}
