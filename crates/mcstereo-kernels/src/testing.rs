//! What the tests of this crate and of the crates above share: seeded
//! inputs ([`Rng`], [`random_tensor`]), [`crc32`] for golden digests, and
//! comparisons that cannot pass on NaN. Not part of the API.

use candle_core::{DType, Device, Shape, Tensor};

/// The largest |a - b| of two slices of equal length; NaN when either holds
/// a NaN. Infinities that agree count as equal.
pub fn max_abs_diff_slices(a: &[f64], b: &[f64]) -> f64 {
    let mut max = 0f64;
    for (&x, &y) in a.iter().zip(b) {
        if x.is_nan() || y.is_nan() {
            return f64::NAN;
        }
        if x != y {
            // `f64::max` would drop a NaN; none can reach here.
            max = max.max((x - y).abs());
        }
    }
    max
}

/// ||actual - expected|| / ||expected|| of two slices of equal length (NaN
/// in, NaN out).
pub fn rel_l2_slices(actual: &[f64], expected: &[f64]) -> f64 {
    let num: f64 = actual
        .iter()
        .zip(expected)
        .map(|(x, y)| (x - y) * (x - y))
        .sum();
    let den: f64 = expected.iter().map(|y| y * y).sum();
    (num / den.max(f64::MIN_POSITIVE)).sqrt()
}

/// SplitMix64: tiny and deterministic, for generated test inputs.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (0 for n = 0); the tiny modulo bias does not matter here.
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }

    /// Uniform in `[-scale, scale)`.
    pub fn uniform(&mut self, scale: f32) -> f32 {
        let unit = (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        (2.0 * unit - 1.0) * scale
    }

    /// `n` values uniform in `[-scale, scale)`.
    pub fn uniform_vec(&mut self, n: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|_| self.uniform(scale)).collect()
    }

    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next_u64() as u8).collect()
    }

    /// A copy of `base` with a few bytes changed, inserted, removed or cut off.
    pub fn mutate(&mut self, base: &[u8]) -> Vec<u8> {
        let mut out = base.to_vec();
        for _ in 0..1 + self.below(4) {
            match self.below(5) {
                0 if !out.is_empty() => {
                    let i = self.below(out.len());
                    out[i] = self.next_u64() as u8;
                }
                1 => {
                    let i = self.below(out.len() + 1);
                    out.insert(i, self.next_u64() as u8);
                }
                2 if !out.is_empty() => {
                    let i = self.below(out.len());
                    out.remove(i);
                }
                3 => {
                    let keep = self.below(out.len() + 1);
                    out.truncate(keep);
                }
                _ if !out.is_empty() => {
                    let i = self.below(out.len());
                    out[i] ^= 1 << self.below(8);
                }
                _ => {}
            }
        }
        out
    }
}

/// Of the thread counts a test compares, those this target runs: all of them,
/// or only 1 on wasm32, which spawns no threads (no atomics); the tests that
/// are about several threads are ignored there, saying so.
pub fn thread_counts<const N: usize>(counts: [usize; N]) -> Vec<usize> {
    let threads = !cfg!(target_family = "wasm");
    counts.into_iter().filter(|&t| threads || t == 1).collect()
}

/// `f` on a rayon pool of `threads` threads (one of [`thread_counts`]); on
/// wasm32, on the calling thread, as rayon's global pool runs there.
pub fn on_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    if cfg!(target_family = "wasm") {
        assert_eq!(threads, 1, "wasm32 runs no threads");
        return f();
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap_or_else(|e| panic!("a pool of {threads} threads: {e}"))
        .install(f)
}

/// CRC-32 (IEEE, reflected 0xEDB88320), as PNG chunks and zip entries use it.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            let mask = (crc & 1).wrapping_neg();
            crc = (crc >> 1) ^ (0xEDB8_8320 & mask);
        }
    }
    !crc
}

/// Every value of `t` as f64, in row-major order.
pub fn values(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1())
        .unwrap_or_else(|e| panic!("{e}"))
}

/// A CPU tensor of `shape` and `dtype` with values from `rng.uniform(scale)`.
pub fn random_tensor(rng: &mut Rng, shape: impl Into<Shape>, scale: f32, dtype: DType) -> Tensor {
    let shape = shape.into();
    let values = rng.uniform_vec(shape.elem_count(), scale);
    Tensor::from_vec(values, shape, &Device::Cpu)
        .and_then(|t| t.to_dtype(dtype))
        .unwrap_or_else(|e| panic!("{e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_check_value() {
        // The standard check value of CRC-32/ISO-HDLC.
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn nan_fails_the_slice_comparisons() {
        assert!(max_abs_diff_slices(&[1.0, f64::NAN], &[1.0, 2.0]).is_nan());
        assert!(rel_l2_slices(&[1.0, f64::NAN], &[1.0, 2.0]).is_nan());
        assert_eq!(
            max_abs_diff_slices(&[f64::INFINITY, 2.5], &[f64::INFINITY, 2.0]),
            0.5
        );
    }
}
