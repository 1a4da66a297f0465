//! `reuse_frame_buffers` against the kernel's count of page faults: frame-sized buffers
//! allocated, written and freed in a loop must touch fresh memory only the first time.
//! (Its own test binary: one thread, so no other test shares the heap.)

#![cfg(all(target_os = "linux", target_env = "gnu"))]

/// Minor page faults of the calling thread so far.
fn minor_faults() -> i64 {
    // SAFETY: plain FFI; all-zero bytes are a valid `rusage`, and the pointer is valid.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    assert_eq!(
        unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) },
        0
    );
    usage.ru_minflt
}

#[test]
fn freed_frames_are_reused_without_page_faults() {
    assert!(tdp_node::allocator::reuse_frame_buffers());
    let frame_bytes = 1280 * 720 * 3;
    let pages_per_frame = (frame_bytes / 4096) as i64;
    // What a DDS reader holds at once: a frame being reassembled, one being decoded, one
    // being used. glibc's defaults trim three freed frames back to the kernel.
    let round = |value: u8| {
        let frames: Vec<Vec<u8>> = (0..3).map(|_| vec![value; frame_bytes]).collect();
        std::hint::black_box(&frames);
    };
    round(1);
    let before = minor_faults();
    for value in 2..22 {
        round(value);
    }
    let faults = minor_faults() - before;
    assert!(
        faults < pages_per_frame,
        "20 rounds of 3 frames took {faults} page faults (one fresh frame is {pages_per_frame})"
    );
}
