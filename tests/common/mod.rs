//! Fixture access shared by the parity tests. A missing fixture fails the test
//! with a message: it is never skipped.
#![allow(dead_code)]

pub mod bin;
pub mod pickle;

use std::path::PathBuf;
use std::sync::OnceLock;

use candle_core::{DType, Device, Tensor};
use mcstereo::kernels::isa::{self, Isa};
use mcstereo::testing::max_abs_diff;
pub use mcstereo::testing::parity_dir;
use mcstereo::verify::Dump;
use mcstereo::MCStereo;

/// `<parity dir>/<case>/<name>`; a missing file fails the test, naming it.
pub fn fixture_path(case: &str, name: &str) -> PathBuf {
    mcstereo::testing::fixture(parity_dir(), &format!("{case}/{name}"))
        .unwrap_or_else(|e| panic!("{e}"))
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
                MCStereo::builder()
                    .load(&path)
                    .unwrap_or_else(|e| panic!("{e}"))
            });
            f(model)
        })
        .unwrap_or_else(|e| panic!("{e}"));
    }
}

/// The dump folder of a parity case, through `mcstereo::verify`.
pub fn dump(case: &str) -> Dump {
    Dump::open(&fixture_path(case, "")).unwrap_or_else(|e| panic!("{e}"))
}

/// (max, median, fraction within `tol`) of |actual - expected|; NaN anywhere
/// makes the max NaN, which fails every `<=`.
pub fn diff_stats(actual: &Tensor, expected: &Tensor, tol: f64) -> (f64, f64, f64) {
    let max = max_abs_diff(actual, expected).unwrap();
    let flat = |t: &Tensor| t.flatten_all().unwrap().to_dtype(DType::F64).unwrap();
    let mut d = (flat(actual) - flat(expected))
        .unwrap()
        .abs()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    d.sort_by(f64::total_cmp);
    let within = d.iter().filter(|&&x| x <= tol).count() as f64 / d.len() as f64;
    (max, d[d.len() / 2], within)
}
