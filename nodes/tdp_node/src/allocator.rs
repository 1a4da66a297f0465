//! Process-wide allocator settings for processes that move camera frames.
//!
//! A 1280x720 rgb8 frame is 2.76 MB. glibc serves allocations above its mmap threshold
//! (128 KiB, raised on the fly up to 32 MiB) with a fresh `mmap` and trims freed memory
//! at the top of the heap back to the kernel above its trim threshold, so each frame
//! buffer (DDS fragment reassembly, CDR decoding, bag records) is new memory again: ~700
//! page faults per copy. Measured here (`tdp bench dds`, `tdp bench bag-echo`): 720p
//! frames over DDS p50 7.0 -> 4.5 ms and the subscriber's CPU 15 -> 8 %; `tdp bag echo`
//! of 200 MB 0.56 -> 0.42 s (0.25 s of which is libtorch's start-up).

/// Allocations below this come from the heap, whose freed blocks are reused.
pub const MMAP_THRESHOLD_BYTES: usize = 32 << 20;
/// Freed memory at the top of the heap is kept up to this much before it is returned.
pub const TRIM_THRESHOLD_BYTES: usize = 128 << 20;

/// Keeps freed frame-sized buffers in the process for the next frame (see the module
/// docs). Call first thing in `main`, before threads start. Returns false where the
/// allocator is not glibc's or refused a setting (nothing else changes).
pub fn reuse_frame_buffers() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes glibc's tuning parameters; any value is valid.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES as libc::c_int) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES as libc::c_int) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
