//! Fixture access shared by the parity tests. A missing fixture fails the test
//! with a message: it is never skipped.
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::OnceLock;

use candle_core::{DType, Device, Tensor};
use mcstereo::kernels::isa::{self, Isa};
use mcstereo::{Config, MCStereo};

/// `MCSTEREO_PARITY_DIR`, or `../shared/parity` beside the crate.
pub fn parity_dir() -> PathBuf {
    match std::env::var_os("MCSTEREO_PARITY_DIR") {
        Some(dir) => PathBuf::from(dir),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/parity"),
    }
}

pub fn fixture_path(case: &str, name: &str) -> PathBuf {
    let path = parity_dir().join(case).join(name);
    assert!(
        path.is_file(),
        "parity fixture {} is missing: set MCSTEREO_PARITY_DIR to the folder holding case-a/ and case-b/",
        path.display()
    );
    path
}

/// Reads `<case>/<name>.npy` (float32 or int64) as a tensor on the CPU.
pub fn load(case: &str, name: &str) -> Tensor {
    let path = fixture_path(case, &format!("{name}.npy"));
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let tensor = match npy.dtype() {
        npyz::DType::Plain(t) if t.type_char() == npyz::TypeChar::Int => {
            let data: Vec<i64> = npy.into_vec().expect("int64 data");
            Tensor::from_vec(data, shape, &Device::Cpu)
        }
        _ => {
            let data: Vec<f32> = npy.into_vec().expect("float32 data");
            Tensor::from_vec(data, shape, &Device::Cpu)
        }
    };
    tensor.unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Runs `f` once per kernel tier this CPU has, with the tier forced on this
/// thread and the model built from `case-a/checkpoint.pth` on that tier (loaded
/// once per tier and test binary); prints the tier.
pub fn for_each_tier(mut f: impl FnMut(&'static MCStereo)) {
    static MODELS: [OnceLock<MCStereo>; Isa::ALL.len()] = [const { OnceLock::new() }; 4];
    for isa in Isa::available() {
        println!("== kernel tier {isa}");
        let slot = Isa::ALL.iter().position(|&i| i == isa).expect("a tier");
        isa::with_isa(isa, || {
            let model = MODELS[slot].get_or_init(|| {
                let path = fixture_path("case-a", "checkpoint.pth");
                MCStereo::load(&path, &Config::default(), &Device::Cpu)
                    .unwrap_or_else(|e| panic!("{e}"))
            });
            f(model)
        })
        .unwrap_or_else(|e| panic!("{e}"));
    }
}

/// ||a - b|| / ||b|| over all elements.
pub fn rel_l2(actual: &Tensor, expected: &Tensor) -> f64 {
    assert_eq!(actual.dims(), expected.dims(), "shape mismatch");
    let a = actual.to_dtype(DType::F64).unwrap();
    let b = expected.to_dtype(DType::F64).unwrap();
    let sum_sq = |t: &Tensor| {
        t.sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap()
    };
    let (num, den) = (sum_sq(&(&a - &b).unwrap()), sum_sq(&b));
    (num / den.max(f64::MIN_POSITIVE)).sqrt()
}

/// Asserts relative L2 error within `tol` and prints it.
pub fn assert_close(what: &str, actual: &Tensor, expected: &Tensor, tol: f64) {
    let err = rel_l2(actual, expected);
    println!("{what}: relative L2 error {err:.3e}");
    assert!(
        err <= tol,
        "{what}: relative L2 error {err:.3e} > {tol:.0e}"
    );
}

/// Absolute differences, flattened.
pub fn abs_diffs(actual: &Tensor, expected: &Tensor) -> Vec<f32> {
    assert_eq!(actual.dims(), expected.dims(), "shape mismatch");
    let a = actual.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = expected.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    a.iter().zip(&b).map(|(x, y)| (x - y).abs()).collect()
}

/// (max, median, fraction within `tol`) of |actual - expected|.
pub fn diff_stats(actual: &Tensor, expected: &Tensor, tol: f32) -> (f32, f32, f64) {
    let mut d = abs_diffs(actual, expected);
    d.sort_by(f32::total_cmp);
    let within = d.iter().filter(|&&x| x <= tol).count() as f64 / d.len() as f64;
    (d[d.len() - 1], d[d.len() / 2], within)
}
