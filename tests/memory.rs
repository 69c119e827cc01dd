//! Resident memory and freed heap (one test in its own process: the
//! figures are the whole process's).

use im360::memory::{peak_rss, release_freed_heap, reset_peak_rss, rss};

#[test]
fn freed_heap_goes_back_and_the_peak_window_restarts() {
    let Some(before) = rss() else {
        return; // no /proc/self/status: not Linux
    };
    // 64 KiB blocks come from the heap (below the mmap threshold); a small
    // block kept after each stops free() from trimming them off the top.
    let mut big = Vec::new();
    let mut keep = Vec::new();
    for _ in 0..1024 {
        big.push(vec![1u8; 64 << 10]);
        keep.push(vec![2u8; 64]);
    }
    let held = rss().unwrap();
    assert!(held >= before + (48 << 20), "64 MiB touched: {before} -> {held}");
    drop(big);
    let freed = rss().unwrap();
    release_freed_heap();
    let after = rss().unwrap();
    if cfg!(all(target_os = "linux", target_env = "gnu")) {
        assert!(freed + (32 << 20) > held, "free() alone keeps the pages below the kept blocks: {held} -> {freed}");
        assert!(after + (48 << 20) <= held, "64 MiB freed and trimmed: {held} -> {after}");
    }
    assert!(reset_peak_rss());
    assert!(peak_rss().unwrap() + (32 << 20) < held, "the window restarts below the earlier peak");
    assert_eq!(keep.len(), 1024);
}
