//! Which SIMD instruction set the CPU kernels use.
//!
//! [`Isa`] names a tier, as a user asks for one. [`Tier`] is a tier this CPU
//! runs: only detection makes one ([`Tier::detect`]: the CPU's widest, capped
//! by the environment variable `MCSTEREO_ISA` — `avx512`, `avx2`, `neon`,
//! `simd128` or `portable` —, or [`Tier::try_new`] for a given one), so holding it proves
//! the CPU has the tier and no kernel checks again. The model makes it once
//! when it is built and passes it to every tiered kernel, as rav1e passes its
//! CPU feature level. A kernel picks its code for the tier through
//! [`dispatch!`], the one place that maps a tier to code; nothing reads a tier
//! from global or thread-local state per call, so work handed to rayon
//! workers runs on the tier of the model that handed it out, and one process
//! can hold models on different tiers (the per-tier tests do).

use std::fmt;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

/// The environment variable that caps the tier.
pub const ENV_VAR: &str = "MCSTEREO_ISA";

/// A SIMD tier, widest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Isa {
    /// x86_64 AVX-512F (16 f32 lanes).
    Avx512,
    /// x86_64 AVX2 with FMA (8 f32 lanes).
    Avx2,
    /// aarch64 Advanced SIMD (4 f32 lanes), part of the aarch64 baseline.
    Neon,
    /// wasm32 SIMD128 (4 f32 lanes). A WebAssembly engine cannot be asked
    /// which instructions it runs: one without SIMD128 refuses to load a
    /// module that has them (every browser since 2021 runs them), so on
    /// wasm32 a module that runs has the tier.
    Simd128,
    /// Plain Rust for the build target's baseline.
    Portable,
}

impl Isa {
    /// Every tier, widest first.
    pub const ALL: [Isa; 5] = [
        Isa::Avx512,
        Isa::Avx2,
        Isa::Neon,
        Isa::Simd128,
        Isa::Portable,
    ];

    /// The name `MCSTEREO_ISA` and `mcstereo bench --json` use.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
            Isa::Neon => "neon",
            Isa::Simd128 => "simd128",
            Isa::Portable => "portable",
        }
    }

    /// Reads a tier name as `MCSTEREO_ISA` spells it.
    pub fn parse(name: &str) -> Result<Isa, IsaError> {
        Isa::ALL
            .into_iter()
            .find(|isa| isa.name() == name.trim().to_ascii_lowercase())
            .ok_or_else(|| IsaError::Unknown(name.to_string()))
    }

    /// True when this CPU can run the tier.
    pub fn is_supported(self) -> bool {
        match self {
            Isa::Avx512 => has_avx512(),
            Isa::Avx2 => has_avx2_fma(),
            Isa::Neon => cfg!(target_arch = "aarch64"),
            Isa::Simd128 => cfg!(target_arch = "wasm32"),
            Isa::Portable => true,
        }
    }

    /// The tiers this CPU can run, widest first (always ends with `Portable`).
    pub fn available() -> Vec<Isa> {
        Isa::ALL.into_iter().filter(|i| i.is_supported()).collect()
    }

    /// The widest tier this CPU can run.
    pub fn best() -> Isa {
        Isa::available()[0]
    }

    /// The narrower of two tiers (each tier runs everywhere a wider one of its
    /// architecture does; tiers of different architectures meet at `Portable`).
    pub fn narrower(self, other: Isa) -> Isa {
        match (self, other) {
            (a, b) if a == b => a,
            (Isa::Avx512, Isa::Avx2) | (Isa::Avx2, Isa::Avx512) => Isa::Avx2,
            _ => Isa::Portable,
        }
    }
}

impl fmt::Display for Isa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A SIMD tier this CPU runs. Only detection makes one ([`Tier::detect`],
/// [`Tier::try_new`]), so holding a `Tier` proves the CPU has it: the
/// kernels that take one run its code without checking again.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Tier(Isa);

impl Tier {
    /// Plain Rust for the build target's baseline, which every CPU runs.
    pub const PORTABLE: Tier = Tier(Isa::Portable);

    /// The tier for this process: the widest this CPU runs, capped by
    /// `MCSTEREO_ISA` when set (the environment is read once per process).
    pub fn detect() -> Result<Tier, IsaError> {
        static DETECTED: OnceLock<Result<Tier, IsaError>> = OnceLock::new();
        DETECTED
            .get_or_init(|| from_setting(std::env::var(ENV_VAR).ok().as_deref()))
            .clone()
    }

    /// `isa`, if this CPU runs it.
    pub fn try_new(isa: Isa) -> Option<Tier> {
        isa.is_supported().then_some(Tier(isa))
    }

    /// Every tier this CPU runs, widest first (always ends with [`Tier::PORTABLE`]).
    pub fn available() -> Vec<Tier> {
        Isa::ALL.into_iter().filter_map(Tier::try_new).collect()
    }

    /// The tier's name.
    pub fn isa(self) -> Isa {
        self.0
    }

    /// The narrower of two tiers, which this CPU runs as well.
    pub fn narrower(self, other: Tier) -> Tier {
        Tier(self.0.narrower(other.0))
    }
}

impl fmt::Display for Tier {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

#[cfg(target_arch = "x86_64")]
fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}

#[cfg(not(target_arch = "x86_64"))]
fn has_avx512() -> bool {
    false
}

#[cfg(target_arch = "x86_64")]
fn has_avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

#[cfg(not(target_arch = "x86_64"))]
fn has_avx2_fma() -> bool {
    false
}

/// Why a tier cannot be used.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum IsaError {
    /// `MCSTEREO_ISA` holds no tier name.
    Unknown(String),
    /// `MCSTEREO_ISA` names a tier this CPU lacks.
    Unsupported(Isa),
    /// A tier asked for in code ([`resolve`]) that this CPU lacks.
    Unavailable(Isa),
}

impl fmt::Display for IsaError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = Isa::available().iter().map(|i| i.name()).collect();
        match self {
            IsaError::Unknown(v) => write!(
                f,
                "{ENV_VAR}={v:?} is not a tier: use one of avx512, avx2, neon, simd128, portable (this CPU: {})",
                names.join(", ")
            ),
            IsaError::Unsupported(isa) => write!(
                f,
                "{ENV_VAR}={isa}: this CPU cannot run it (available: {})",
                names.join(", ")
            ),
            IsaError::Unavailable(isa) => write!(
                f,
                "the {isa} tier: this CPU cannot run it (available: {})",
                names.join(", ")
            ),
        }
    }
}

impl std::error::Error for IsaError {}

impl From<IsaError> for candle_core::Error {
    fn from(e: IsaError) -> Self {
        candle_core::Error::Msg(e.to_string())
    }
}

/// The tier the matmuls (candle's, through the `gemm` crate) run on. `gemm`
/// picks it from the CPU by itself, so `MCSTEREO_ISA` does not cap it; its
/// AVX-512 kernels are there only with the `gemm-avx512` feature (default);
/// its SIMD128 ones are switched on for every wasm32 build (Cargo.toml).
pub fn matmul_isa() -> Isa {
    if cfg!(feature = "gemm-avx512") && has_avx512() {
        Isa::Avx512
    } else if has_avx2_fma() {
        Isa::Avx2
    } else if cfg!(target_arch = "aarch64") {
        Isa::Neon
    } else if cfg!(target_arch = "wasm32") {
        Isa::Simd128
    } else {
        Isa::Portable
    }
}

/// The tier a model is built on. `None`: [`Tier::detect`] (the `MCSTEREO_ISA`
/// cap, else the CPU's widest). `Some(t)`: an error naming `t` if this CPU
/// lacks it, otherwise the narrower of `t` and the `MCSTEREO_ISA` cap (a bad
/// cap is an error either way).
pub fn resolve(requested: Option<Isa>) -> Result<Tier, IsaError> {
    let cap = Tier::detect()?;
    match requested {
        None => Ok(cap),
        Some(isa) => Ok(Tier::try_new(isa)
            .ok_or(IsaError::Unavailable(isa))?
            .narrower(cap)),
    }
}

/// The tier an `MCSTEREO_ISA` value asks for (`None`: the widest available).
fn from_setting(value: Option<&str>) -> Result<Tier, IsaError> {
    let Some(value) = value.filter(|v| !v.trim().is_empty()) else {
        return Ok(Tier(Isa::best()));
    };
    let isa = Isa::parse(value)?;
    Tier::try_new(isa).ok_or(IsaError::Unsupported(isa))
}

/// The kernels that have code per tier, for [`record`].
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    Winograd,
    DepthwiseConv,
    Gelu,
    Correlation,
    Gru,
}

impl Kernel {
    #[doc(hidden)]
    pub const ALL: [Kernel; 5] = [
        Kernel::Winograd,
        Kernel::DepthwiseConv,
        Kernel::Gelu,
        Kernel::Correlation,
        Kernel::Gru,
    ];
}

/// Calls per (kernel, tier) since the last [`take_tally`].
static CALLS: [[AtomicUsize; Isa::ALL.len()]; Kernel::ALL.len()] =
    [const { [const { AtomicUsize::new(0) }; Isa::ALL.len()] }; Kernel::ALL.len()];

/// Counts one call of `kernel` on `tier`: a test hook, so that the per-tier
/// tests can prove every kernel ran on the tier they asked for. One relaxed
/// increment per kernel call (not per element).
pub(crate) fn record(kernel: Kernel, tier: Tier) {
    let t = Isa::ALL.iter().position(|&i| i == tier.isa()).unwrap_or(0);
    CALLS[kernel as usize][t].fetch_add(1, Ordering::Relaxed);
}

/// The calls counted since the last call, per kernel and tier (only those
/// with calls), and resets the counts. Process-wide: a test that reads it must
/// keep other model runs of its process out meanwhile.
#[doc(hidden)]
pub fn take_tally() -> Vec<(Kernel, Isa, usize)> {
    let mut out = Vec::new();
    for kernel in Kernel::ALL {
        for (t, isa) in Isa::ALL.into_iter().enumerate() {
            let n = CALLS[kernel as usize][t].swap(0, Ordering::Relaxed);
            if n > 0 {
                out.push((kernel, isa, n));
            }
        }
    }
    out
}

/// The one dispatch of the crate: of one expression per ISA, the one for the
/// ISA of `$tier` (a [`Tier`]). An arm is compiled only on its architecture;
/// the portable one also serves what no other arm takes (no `Tier` of another
/// architecture can be made). Each kernel picks once per call, or once when
/// it is made, and then runs the micro-kernels of that tier.
macro_rules! dispatch {
    ($tier:expr => {
        avx512: $avx512:expr,
        avx2: $avx2:expr,
        neon: $neon:expr,
        simd128: $simd128:expr,
        portable: $portable:expr $(,)?
    }) => {
        match $crate::isa::Tier::isa($tier) {
            #[cfg(target_arch = "x86_64")]
            $crate::isa::Isa::Avx512 => $avx512,
            #[cfg(target_arch = "x86_64")]
            $crate::isa::Isa::Avx2 => $avx2,
            #[cfg(target_arch = "aarch64")]
            $crate::isa::Isa::Neon => $neon,
            #[cfg(target_arch = "wasm32")]
            $crate::isa::Isa::Simd128 => $simd128,
            _ => $portable,
        }
    };
}
pub(crate) use dispatch;

/// `fn $pick(tier) -> unsafe fn(args)` (optionally generic): the function
/// `$body` compiled once per x86_64 tier and for SIMD128 on wasm32
/// (`#[target_feature]`), and once for the build target's baseline, which
/// serves NEON (the aarch64 baseline) and the portable tier, picked by
/// [`dispatch!`]. Only the vector width the
/// compiler may use changes between the builds, not the arithmetic, so a
/// body without FMA or reductions gives every tier the same bits.
///
/// The pick counts the call for `$kernel` ([`record`]). The returned pointer
/// is `unsafe` because a `#[target_feature]` function's is; calling it is
/// sound because it was picked for a [`Tier`], which proves the CPU runs it.
macro_rules! tiered {
    ($(#[$doc:meta])* $vis:vis fn $pick:ident$(<$t:ident: $bound:path>)?($($arg:ident: $ty:ty),* $(,)?) => $body:path, $kernel:ident) => {
        $(#[$doc])*
        $vis fn $pick$(<$t: $bound>)?(tier: $crate::isa::Tier) -> unsafe fn($($ty),*) {
            $crate::isa::record($crate::isa::Kernel::$kernel, tier);
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f")]
            fn avx512$(<$t: $bound>)?($($arg: $ty),*) {
                $body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            fn avx2$(<$t: $bound>)?($($arg: $ty),*) {
                $body($($arg),*)
            }
            #[cfg(target_arch = "wasm32")]
            #[target_feature(enable = "simd128")]
            fn simd128$(<$t: $bound>)?($($arg: $ty),*) {
                $body($($arg),*)
            }
            fn baseline$(<$t: $bound>)?($($arg: $ty),*) {
                $body($($arg),*)
            }
            $crate::isa::dispatch!(tier => {
                avx512: avx512$(::<$t>)?,
                avx2: avx2$(::<$t>)?,
                neon: baseline$(::<$t>)?,
                simd128: simd128$(::<$t>)?,
                portable: baseline$(::<$t>)?,
            })
        }
    };
}
pub(crate) use tiered;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for isa in Isa::ALL {
            assert_eq!(Isa::parse(isa.name()), Ok(isa));
        }
        assert_eq!(Isa::parse(" AVX2 "), Ok(Isa::Avx2));
        assert!(matches!(Isa::parse("sse9"), Err(IsaError::Unknown(_))));
    }

    #[test]
    fn settings_are_checked_against_the_cpu() {
        let best = Tier::available()[0];
        assert_eq!(from_setting(None), Ok(best));
        assert_eq!(from_setting(Some("")), Ok(best));
        assert_eq!(from_setting(Some("portable")), Ok(Tier::PORTABLE));
        let err = from_setting(Some("fast")).unwrap_err();
        assert!(err.to_string().contains("MCSTEREO_ISA=\"fast\""), "{err}");
        for isa in Isa::ALL {
            let got = from_setting(Some(isa.name()));
            if isa.is_supported() {
                assert_eq!(got.map(Tier::isa), Ok(isa));
            } else {
                assert_eq!(got, Err(IsaError::Unsupported(isa)));
            }
        }
    }

    #[test]
    fn only_the_tiers_of_this_cpu_are_made() {
        for isa in Isa::ALL {
            assert_eq!(
                Tier::try_new(isa).map(Tier::isa),
                isa.is_supported().then_some(isa)
            );
        }
        let available: Vec<Isa> = Tier::available().into_iter().map(Tier::isa).collect();
        assert_eq!(available, Isa::available());
        assert_eq!(Tier::try_new(Isa::Portable), Some(Tier::PORTABLE));
    }

    #[test]
    fn resolve_checks_the_cpu_and_applies_the_cap() {
        let cap = Tier::detect().unwrap();
        assert_eq!(resolve(None), Ok(cap));
        for isa in Isa::ALL {
            let got = resolve(Some(isa));
            if isa.is_supported() {
                assert_eq!(got.map(Tier::isa), Ok(isa.narrower(cap.isa())));
            } else {
                let err = got.unwrap_err();
                assert_eq!(err, IsaError::Unavailable(isa));
                assert!(err.to_string().contains(isa.name()), "{err}");
            }
        }
        assert_eq!(resolve(Some(Isa::Portable)), Ok(Tier::PORTABLE));
    }

    #[test]
    fn narrower_is_the_common_tier() {
        assert_eq!(Isa::Avx512.narrower(Isa::Avx2), Isa::Avx2);
        assert_eq!(Isa::Avx2.narrower(Isa::Avx512), Isa::Avx2);
        assert_eq!(Isa::Neon.narrower(Isa::Neon), Isa::Neon);
        assert_eq!(Isa::Neon.narrower(Isa::Avx2), Isa::Portable);
        assert_eq!(Isa::Simd128.narrower(Isa::Neon), Isa::Portable);
        for isa in Isa::ALL {
            assert_eq!(isa.narrower(Isa::Portable), Isa::Portable);
        }
        assert_eq!(*Isa::available().last().unwrap(), Isa::Portable);
    }
}
