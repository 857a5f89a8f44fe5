//! Which SIMD instruction set the CPU kernels use.
//!
//! Detected once from the CPU and capped by the environment variable
//! `MCSTEREO_ISA` (`avx512`, `avx2`, `neon` or `portable`). Kernels read the
//! tier once per construction or call ([`current`]) and pick a table of
//! functions compiled for it; nothing inside a kernel checks the CPU again.
//! [`with_isa`] forces a tier on the calling thread, so tests can run every
//! kernel once per tier the CPU has.

use std::cell::Cell;
use std::fmt;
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
    /// Plain Rust for the build target's baseline.
    Portable,
}

impl Isa {
    /// Every tier, widest first.
    pub const ALL: [Isa; 4] = [Isa::Avx512, Isa::Avx2, Isa::Neon, Isa::Portable];

    /// The name `MCSTEREO_ISA` and `mcstereo bench --json` use.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
            Isa::Neon => "neon",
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
}

impl fmt::Display for Isa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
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
    /// The tier exists but this CPU lacks it.
    Unsupported(Isa),
}

impl fmt::Display for IsaError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = Isa::available().iter().map(|i| i.name()).collect();
        match self {
            IsaError::Unknown(v) => write!(
                f,
                "{ENV_VAR}={v:?} is not a tier: use one of avx512, avx2, neon, portable (this CPU: {})",
                names.join(", ")
            ),
            IsaError::Unsupported(isa) => write!(
                f,
                "{ENV_VAR}={isa}: this CPU cannot run it (available: {})",
                names.join(", ")
            ),
        }
    }
}

impl std::error::Error for IsaError {}

/// The tier for this process: the widest the CPU has, or `MCSTEREO_ISA` when
/// set. Read once; the model calls it at construction to report a bad value.
pub fn selected() -> Result<Isa, IsaError> {
    static SELECTED: OnceLock<Result<Isa, IsaError>> = OnceLock::new();
    SELECTED
        .get_or_init(|| from_setting(std::env::var(ENV_VAR).ok().as_deref()))
        .clone()
}

/// The tier the matmuls (candle's, through the `gemm` crate) run on. `gemm`
/// picks it from the CPU by itself, so `MCSTEREO_ISA` does not cap it; its
/// AVX-512 kernels are there only with the `gemm-avx512` feature (default).
pub fn matmul_isa() -> Isa {
    if cfg!(feature = "gemm-avx512") && has_avx512() {
        Isa::Avx512
    } else if has_avx2_fma() {
        Isa::Avx2
    } else if cfg!(target_arch = "aarch64") {
        Isa::Neon
    } else {
        Isa::Portable
    }
}

/// The tier an `MCSTEREO_ISA` value asks for (`None`: the widest available).
pub fn from_setting(value: Option<&str>) -> Result<Isa, IsaError> {
    let Some(value) = value.filter(|v| !v.trim().is_empty()) else {
        return Ok(Isa::best());
    };
    let isa = Isa::parse(value)?;
    if isa.is_supported() {
        Ok(isa)
    } else {
        Err(IsaError::Unsupported(isa))
    }
}

thread_local! {
    static FORCED: Cell<Option<Isa>> = const { Cell::new(None) };
}

/// The tier kernels use on this thread: the one [`with_isa`] forces, else
/// [`selected`]. A bad `MCSTEREO_ISA` falls back to `Portable` here (every CPU
/// runs it); `MCStereo::new` reports the bad value as an error.
pub fn current() -> Isa {
    FORCED
        .with(Cell::get)
        .unwrap_or_else(|| selected().unwrap_or(Isa::Portable))
}

/// Runs `f` with kernels on this thread using `isa` (kernels read the tier
/// on the calling thread, before they hand work to rayon). Errors when the CPU
/// lacks `isa`.
pub fn with_isa<R>(isa: Isa, f: impl FnOnce() -> R) -> Result<R, IsaError> {
    if !isa.is_supported() {
        return Err(IsaError::Unsupported(isa));
    }
    // Restores the previous tier even when `f` panics (a failing test).
    struct Restore(Option<Isa>);
    impl Drop for Restore {
        fn drop(&mut self) {
            FORCED.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(FORCED.with(|c| c.replace(Some(isa))));
    Ok(f())
}

/// `fn $pick<T>(isa) -> unsafe fn(args)`: the generic function `$body`
/// compiled once per x86_64 tier (`#[target_feature]`) and once for the
/// build target's baseline, which serves NEON (the aarch64 baseline), the
/// portable tier and any tier of another architecture. Only the vector width
/// the compiler may use changes between the builds, not the arithmetic, so a
/// body without FMA or reductions gives every tier the same bits.
///
/// The returned function is `unsafe`: call it only on a CPU that runs `isa`
/// (every tier [`current`] returns is one).
macro_rules! tiered {
    ($(#[$doc:meta])* $vis:vis fn $pick:ident<$t:ident: $bound:path>($($arg:ident: $ty:ty),* $(,)?) => $body:path) => {
        $(#[$doc])*
        $vis fn $pick<$t: $bound>(isa: $crate::kernels::isa::Isa) -> unsafe fn($($ty),*) {
            /// # Safety
            /// The CPU must have AVX-512F.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f")]
            unsafe fn avx512<$t: $bound>($($arg: $ty),*) {
                $body($($arg),*)
            }
            /// # Safety
            /// The CPU must have AVX2 and FMA.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2<$t: $bound>($($arg: $ty),*) {
                $body($($arg),*)
            }
            /// # Safety
            /// None: the baseline build, `unsafe` only to share the type of the tiers.
            unsafe fn baseline<$t: $bound>($($arg: $ty),*) {
                $body($($arg),*)
            }
            match isa {
                #[cfg(target_arch = "x86_64")]
                $crate::kernels::isa::Isa::Avx512 => avx512::<$t>,
                #[cfg(target_arch = "x86_64")]
                $crate::kernels::isa::Isa::Avx2 => avx2::<$t>,
                _ => baseline::<$t>,
            }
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
        assert_eq!(from_setting(None), Ok(Isa::best()));
        assert_eq!(from_setting(Some("")), Ok(Isa::best()));
        assert_eq!(from_setting(Some("portable")), Ok(Isa::Portable));
        let err = from_setting(Some("fast")).unwrap_err();
        assert!(err.to_string().contains("MCSTEREO_ISA=\"fast\""), "{err}");
        for isa in Isa::ALL {
            let got = from_setting(Some(isa.name()));
            if isa.is_supported() {
                assert_eq!(got, Ok(isa));
            } else {
                assert_eq!(got, Err(IsaError::Unsupported(isa)));
            }
        }
    }

    #[test]
    fn with_isa_forces_and_restores() {
        let before = current();
        for isa in Isa::available() {
            assert_eq!(with_isa(isa, current), Ok(isa));
        }
        assert_eq!(current(), before);
        assert_eq!(*Isa::available().last().unwrap(), Isa::Portable);
        for isa in Isa::ALL.into_iter().filter(|i| !i.is_supported()) {
            assert_eq!(with_isa(isa, || ()), Err(IsaError::Unsupported(isa)));
        }
    }
}
