//! What the checks of this crate share, public so that `mcstereo verify`, the
//! integration tests and crates built on this one measure the same way.
//!
//! - Fixture folders: [`parity_dir`] and [`data_dir`], with [`fixture`] failing
//!   loudly when a file is missing (a missing fixture is a failure, never a skip).
//! - Comparisons that cannot pass on NaN: [`max_abs_diff`] and [`rel_l2`] return
//!   NaN when either side holds one, and `NaN <= tol` is false.
//! - Deterministic inputs: [`Rng`] and [`crc32`] for generated test files,
//!   [`fuzz_iters`] for longer generated-input runs by hand.
//! - Scratch folders: [`TempDir`], the one helper of the unit and the
//!   integration tests.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use candle_core::{DType, Device, Shape, Tensor};

use crate::error::{Error, Result};

/// The dumps of the original model: `MCSTEREO_PARITY_DIR`, or `../shared/parity`
/// beside the crate.
pub fn parity_dir() -> PathBuf {
    dir_from_env("MCSTEREO_PARITY_DIR", "../shared/parity")
}

/// The datasets (Middlebury's Motorcycle): `MCSTEREO_DATA_DIR`, or
/// `../shared/data` beside the crate.
pub fn data_dir() -> PathBuf {
    dir_from_env("MCSTEREO_DATA_DIR", "../shared/data")
}

fn dir_from_env(var: &str, beside_crate: &str) -> PathBuf {
    match std::env::var_os(var) {
        Some(dir) => PathBuf::from(dir),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(beside_crate),
    }
}

/// `root/relative`, or an error naming the file and the variable that moves it.
pub fn fixture(root: PathBuf, relative: &str) -> Result<PathBuf> {
    let path = root.join(relative);
    if path.exists() {
        return Ok(path);
    }
    Err(Error::input(format!(
        "fixture {} is missing: set MCSTEREO_PARITY_DIR / MCSTEREO_DATA_DIR to the folders holding the fixtures",
        path.display()
    )))
}

/// The two tensors' values as f64, after checking that their shapes agree.
fn both_f64(actual: &Tensor, expected: &Tensor) -> Result<(Vec<f64>, Vec<f64>)> {
    if actual.dims() != expected.dims() {
        return Err(Error::input(format!(
            "shape {:?} compared with shape {:?}",
            actual.dims(),
            expected.dims()
        )));
    }
    let flat = |t: &Tensor| t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>();
    Ok((flat(actual)?, flat(expected)?))
}

/// The largest |actual - expected|; NaN when either holds a NaN. Infinities
/// that agree (Middlebury's "unknown") count as equal.
pub fn max_abs_diff(actual: &Tensor, expected: &Tensor) -> Result<f64> {
    let (a, b) = both_f64(actual, expected)?;
    Ok(max_abs_diff_slices(&a, &b))
}

/// [`max_abs_diff`] of two slices of equal length.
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

/// ||actual - expected|| / ||expected|| over all elements (NaN in, NaN out).
pub fn rel_l2(actual: &Tensor, expected: &Tensor) -> Result<f64> {
    let (a, b) = both_f64(actual, expected)?;
    Ok(rel_l2_slices(&a, &b))
}

/// [`rel_l2`] of two slices of equal length.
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

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;

    #[test]
    fn nan_fails_every_comparison() {
        let dev = Device::Cpu;
        let a = Tensor::new(&[1f32, f32::NAN, 3.0], &dev).unwrap();
        let b = Tensor::new(&[1f32, 2.0, 3.0], &dev).unwrap();
        assert!(max_abs_diff(&a, &b).unwrap().is_nan());
        assert!(max_abs_diff(&b, &a).unwrap().is_nan());
        assert!(rel_l2(&a, &b).unwrap().is_nan());
        let tolerance_check = max_abs_diff(&a, &b).unwrap() <= 1e9;
        assert!(!tolerance_check, "NaN must fail a tolerance check");
    }

    #[test]
    fn differences_by_hand() {
        let dev = Device::Cpu;
        let a = Tensor::new(&[1f32, 2.5, f32::INFINITY], &dev).unwrap();
        let b = Tensor::new(&[1f32, 2.0, f32::INFINITY], &dev).unwrap();
        assert_eq!(max_abs_diff(&a, &b).unwrap(), 0.5);
        let c = Tensor::new(&[3f32, 4.0], &dev).unwrap();
        let d = Tensor::new(&[0f32, 5.0], &dev).unwrap();
        // ||(3, -1)|| / ||(0, 5)|| = sqrt(10) / 5
        assert!((rel_l2(&c, &d).unwrap() - 10f64.sqrt() / 5.0).abs() < 1e-12);
        assert!(max_abs_diff(&a, &c).is_err(), "shapes differ");
    }

    #[test]
    fn crc32_check_value() {
        // The standard check value of CRC-32/ISO-HDLC.
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn missing_fixture_is_an_error_naming_it() {
        let e = fixture(PathBuf::from("/nonexistent"), "x.npy").unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.npy"), "{e}");
    }
}

/// A fresh, empty scratch folder, removed on drop unless the thread is
/// panicking (a failed test leaves its files for a look).
#[derive(Debug)]
pub struct TempDir(PathBuf);

impl TempDir {
    /// `mcstereo-TAG-PID-N` under the system temp dir.
    pub fn new(tag: &str) -> Self {
        Self::new_in(&std::env::temp_dir(), tag)
    }

    /// `mcstereo-TAG-PID-N` under `base`.
    pub fn new_in(base: &Path, tag: &str) -> Self {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir = base.join(format!("mcstereo-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        TempDir(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    /// Names in the folder, sorted, to check that no temp file was left behind.
    pub fn entries(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.0)
            .unwrap_or_else(|e| panic!("{}: {e}", self.0.display()))
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }
}

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Iterations of a generated-input loop: `default`, or `MCSTEREO_FUZZ_ITERS`
/// for a longer run by hand.
pub fn fuzz_iters(default: usize) -> usize {
    std::env::var("MCSTEREO_FUZZ_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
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
