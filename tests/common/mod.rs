//! Fixture access shared by the parity tests. A missing fixture fails the test
//! with a message: it is never skipped.
#![allow(dead_code)]

pub mod bin;
pub mod pickle;
pub mod seeded;

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard, OnceLock};

use mcstereo::candle::{DType, Device, Tensor};
use mcstereo::testing::max_abs_diff;
pub use mcstereo::testing::parity_dir;
use mcstereo::verify::Dump;
use mcstereo::MCStereo;
use mcstereo_kernels::isa::{self, Isa, Kernel, Tier};

/// `<parity dir>/<case>/<name>`; a missing file fails the test, naming it.
pub fn fixture_path(case: &str, name: &str) -> PathBuf {
    mcstereo::testing::fixture(parity_dir(), &format!("{case}/{name}"))
        .unwrap_or_else(|e| panic!("{e}"))
}

/// A scratch folder for one test (see [`bin::scratch`]) holding case-b's
/// pair as left.png / right.png.
pub fn case_b_pair(tag: &str) -> mcstereo::testing::TempDir {
    let dir = bin::scratch(tag);
    for side in ["left", "right"] {
        let src = fixture_path("case-b", &format!("{side}.png"));
        std::fs::copy(src, dir.join(format!("{side}.png"))).unwrap();
    }
    dir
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

/// Keeps the model runs of one test binary apart, so that the kernel call
/// counts [`for_each_tier`] reads ([`isa::take_tally`], process-wide) come from
/// its own run only. Every test of a binary that uses `for_each_tier` and runs
/// a model must hold it.
pub fn exclusive() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    // A test that failed while holding it leaves it poisoned; the others go on.
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The model of `case-a/checkpoint.pth` on `isa`, built once per tier and test
/// binary.
pub fn model_on(isa: Isa) -> &'static MCStereo {
    static MODELS: [OnceLock<MCStereo>; Isa::ALL.len()] =
        [const { OnceLock::new() }; Isa::ALL.len()];
    let slot = Isa::ALL.iter().position(|&i| i == isa).expect("a tier");
    MODELS[slot].get_or_init(|| {
        let path = fixture_path("case-a", "checkpoint.pth");
        MCStereo::builder()
            .isa(isa)
            .device(&test_device())
            .load(path)
            .unwrap_or_else(|e| panic!("{e}"))
    })
}

/// The device of the models under test: `MCSTEREO_DEVICE` (`cpu`, `cuda` or
/// `cuda:N`; default `cpu`). A value that names no device fails the test.
pub fn test_device() -> Device {
    static DEVICE: OnceLock<Device> = OnceLock::new();
    DEVICE
        .get_or_init(|| {
            match std::env::var("MCSTEREO_DEVICE").as_deref() {
                Err(_) | Ok("cpu") => Ok(Device::Cpu),
                Ok("cuda") => Device::new_cuda(0),
                Ok(other) => match other.strip_prefix("cuda:").map(str::parse) {
                    Some(Ok(n)) => Device::new_cuda(n),
                    _ => panic!("MCSTEREO_DEVICE={other:?}: use cpu, cuda or cuda:N"),
                },
            }
            .unwrap_or_else(|e| panic!("MCSTEREO_DEVICE: {e}"))
        })
        .clone()
}

/// Runs `f` once per kernel tier this CPU has, up to the `MCSTEREO_ISA` cap
/// when it is set (a model is never built wider than the cap), on a model built
/// for that tier, and prints the tier. Then checks that every tiered kernel ran
/// during `f`, and only on that tier: a kernel that ignored the model's tier
/// fails here.
pub fn for_each_tier(mut f: impl FnMut(&'static MCStereo)) {
    let _alone = exclusive();
    if !test_device().is_cpu() {
        // The CPU kernels and their tiers do not run on another device.
        println!("== device {:?}, no kernel tiers", test_device());
        return f(model_on(Isa::Portable));
    }
    let cap = Tier::detect().unwrap_or_else(|e| panic!("{e}")).isa();
    for isa in Isa::available()
        .into_iter()
        .filter(|&i| i.narrower(cap) == i)
    {
        println!("== kernel tier {isa}");
        let model = model_on(isa);
        assert_eq!(model.isa(), isa);
        isa::take_tally();
        f(model);
        assert_ran_on(isa, &isa::take_tally());
    }
}

/// Every kernel of `Kernel::ALL` has calls in `tally`, all of them on `isa`.
pub fn assert_ran_on(isa: Isa, tally: &[(Kernel, Isa, usize)]) {
    let elsewhere: Vec<_> = tally.iter().filter(|(_, at, _)| *at != isa).collect();
    assert!(
        elsewhere.is_empty(),
        "asked for tier {isa}, but kernels ran elsewhere (kernel, tier, calls): {elsewhere:?}"
    );
    for kernel in Kernel::ALL {
        let calls: usize = tally
            .iter()
            .filter(|(k, _, _)| *k == kernel)
            .map(|(_, _, n)| n)
            .sum();
        assert!(calls > 0, "{kernel:?} never ran on tier {isa}: {tally:?}");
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
    let flat = |t: &Tensor| {
        let t = t.to_device(&Device::Cpu).unwrap();
        t.flatten_all().unwrap().to_dtype(DType::F64).unwrap()
    };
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
