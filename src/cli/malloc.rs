//! glibc malloc settings for the whole process: one arena, and large blocks
//! kept on the heap for reuse.
//!
//! glibc gives each thread that allocates its own arena, and every arena keeps
//! the memory freed into it, so the peak RSS of a multi-threaded run grows
//! with the threads. The model allocates per tensor, not per element, so the
//! shared arena's lock is rarely contended.
//!
//! glibc also maps each large block (its threshold grows to at most 32 MiB)
//! afresh and hands it back on free, and trims the heap's free top, so the
//! layers' outputs of 10-60 MiB would cost page faults on every pass, each a
//! 4 KiB page the kernel zeroes. With every block on the heap and no trimming
//! they are reused: docs/performance.md, "Memory", has the faults, time and
//! peak RSS with and without.
//!
//! Library users get the same with `MALLOC_ARENA_MAX=1` and
//! `GLIBC_TUNABLES=glibc.malloc.mmap_threshold=1073741824:glibc.malloc.trim_threshold=4294967296`
//! in the environment.

/// Sets the malloc tunables above; must run before any other thread starts. A
/// no-op where the C library is not glibc; each setting is left alone when the
/// user's environment sets it (`MALLOC_ARENA_MAX`, `GLIBC_TUNABLES`,
/// `MALLOC_MMAP_THRESHOLD_`, `MALLOC_TRIM_THRESHOLD_`).
pub fn tune() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // glibc's malloc.h.
        const M_TRIM_THRESHOLD: std::ffi::c_int = -1;
        const M_MMAP_THRESHOLD: std::ffi::c_int = -3;
        const M_ARENA_MAX: std::ffi::c_int = -8;
        extern "C" {
            fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
        }
        // The binary's one unsafe call: a process-wide malloc setting, which
        // only the program (not a library) may make.
        #[allow(unsafe_code)]
        // SAFETY: mallopt only sets a malloc tunable; no other thread exists
        // yet. A refusal (return value 0) leaves glibc's default.
        let set = |param, value| unsafe { mallopt(param, value) } == 1;
        let unset = |name: &str| std::env::var_os(name).is_none();
        let tunables = unset("GLIBC_TUNABLES");
        if tunables && unset("MALLOC_ARENA_MAX") {
            set(M_ARENA_MAX, 1);
        }
        // The trim threshold only after the mmap threshold took: setting it
        // alone also freezes the mmap threshold at its initial 128 KiB, and
        // every block above that is mapped afresh, which costs more than
        // glibc's defaults (docs/performance.md, "Memory").
        let both = tunables && unset("MALLOC_MMAP_THRESHOLD_") && unset("MALLOC_TRIM_THRESHOLD_");
        if both && set(M_MMAP_THRESHOLD, 1 << 30) {
            set(M_TRIM_THRESHOLD, i32::MAX);
        }
    }
}
