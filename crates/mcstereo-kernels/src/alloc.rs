//! What the model asks malloc about its heap, behind a safe API.
//!
//! These are calls into the C library, so they are `unsafe`; they live here
//! because this is the crate that holds the project's unsafe code, which keeps
//! the model's crate under `#![deny(unsafe_code)]`. Both are glibc's: elsewhere
//! they answer that they cannot.

/// Hands the free memory of malloc's heap back to the system; whether it
/// could (glibc).
pub fn release_free_heap() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn malloc_trim(pad: usize) -> std::ffi::c_int;
        }
        // SAFETY: malloc_trim only returns free memory of malloc's arenas to
        // the kernel; it is thread-safe and touches no memory in use.
        unsafe { malloc_trim(0) };
        true
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    false
}

/// Bytes free in malloc's arenas (glibc's `mallinfo2().fordblks`), 0 where
/// that cannot be asked. Looked up at run time: glibc before 2.33 (the
/// manylinux baselines of Python wheels) lacks `mallinfo2`, and the old
/// `mallinfo` wraps past 2 GiB.
pub fn malloc_free_bytes() -> usize {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::ffi::{c_char, c_void};
        /// glibc's `struct mallinfo2`.
        #[repr(C)]
        struct MallInfo2 {
            arena: usize,
            ordblks: usize,
            smblks: usize,
            hblks: usize,
            hblkhd: usize,
            usmblks: usize,
            fsmblks: usize,
            uordblks: usize,
            fordblks: usize,
            keepcost: usize,
        }
        extern "C" {
            fn dlsym(handle: *mut c_void, symbol: *const c_char) -> *mut c_void;
        }
        // RTLD_DEFAULT: search the symbols the process has loaded.
        let rtld_default = std::ptr::null_mut();
        // SAFETY: dlsym only looks a name up; the name is NUL-terminated.
        let symbol = unsafe { dlsym(rtld_default, c"mallinfo2".as_ptr()) };
        if symbol.is_null() {
            return 0;
        }
        // SAFETY: glibc's mallinfo2 has this signature; it only reads
        // malloc's statistics under its locks.
        let mallinfo2: extern "C" fn() -> MallInfo2 = unsafe { std::mem::transmute(symbol) };
        mallinfo2().fordblks
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    0
}

// Only glibc answers; elsewhere both functions are constants.
#[cfg(all(test, target_os = "linux", target_env = "gnu"))]
mod tests {
    use super::*;

    #[test]
    fn glibc_answers() {
        // A freed block large enough to stay on the heap shows as free bytes.
        drop(vec![1u8; 64 << 10]);
        assert!(malloc_free_bytes() > 0);
        assert!(release_free_heap());
    }
}
