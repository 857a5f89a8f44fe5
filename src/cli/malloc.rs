//! One glibc malloc arena for the whole process.
//!
//! glibc gives each thread that allocates its own arena, and every arena keeps
//! the memory freed into it. With the three encoders running at once on 2
//! threads this kept the peak RSS of `bench --height 384 --width 1248 --iters
//! 1 --threads 2` at 830-882 MiB (5 runs); with one arena it was 739-750 MiB
//! (3 runs, `MALLOC_ARENA_MAX=1`), against PyTorch's 1670 MiB. The model
//! allocates per tensor, not per element, so the shared arena's lock is rarely
//! contended. Library users get the same with `MALLOC_ARENA_MAX=1` in the
//! environment (see docs/performance.md, "Memory").

/// Asks glibc for a single arena; must run before any other thread starts.
/// A no-op where the C library is not glibc, and when `MALLOC_ARENA_MAX` is
/// set (the user's choice stands).
pub fn single_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if std::env::var_os("MALLOC_ARENA_MAX").is_none() {
        // glibc's malloc.h: `#define M_ARENA_MAX -8`.
        const M_ARENA_MAX: std::ffi::c_int = -8;
        extern "C" {
            fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
        }
        // SAFETY: mallopt only sets a malloc tunable; no other thread exists yet.
        // A refusal (return value 0) leaves glibc's default, which is harmless.
        unsafe { mallopt(M_ARENA_MAX, 1) };
    }
}
