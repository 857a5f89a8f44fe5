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

use candle_core::{DType, Tensor};

use crate::error::{Error, Result};

// The kernels' tests share these; written once, there.
pub use mcstereo_kernels::testing::{
    crc32, max_abs_diff_slices, random_tensor, rel_l2_slices, values, Rng,
};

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

/// ||actual - expected|| / ||expected|| over all elements (NaN in, NaN out).
pub fn rel_l2(actual: &Tensor, expected: &Tensor) -> Result<f64> {
    let (a, b) = both_f64(actual, expected)?;
    Ok(rel_l2_slices(&a, &b))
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
