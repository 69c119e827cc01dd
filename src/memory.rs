//! The process's resident memory (Linux `/proc/self/status`), and handing
//! freed heap back to the system.
//!
//! glibc serves allocations below its mmap threshold (which rises to 32 MiB
//! once a larger block is freed) from its heap, and keeps freed heap pages
//! resident. The GPU host allocates and frees buffers of a few MiB per
//! dispatch, and on a CPU driver those are heap memory too. `run` calls
//! [`release_freed_heap`] between its stages, so that a stage does not
//! start on the gigabytes that the one before it freed.

/// Returns the heap freed so far to the system (glibc's `malloc_trim`); a
/// no-op elsewhere.
pub fn release_freed_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only walks and trims glibc's own arenas.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Resident memory now, in bytes.
pub fn rss() -> Option<u64> {
    status_bytes("VmRSS:")
}

/// Peak resident memory since the process began or since the last
/// [`reset_peak_rss`], in bytes.
pub fn peak_rss() -> Option<u64> {
    status_bytes("VmHWM:")
}

/// Starts a new peak-memory window: the peak restarts from the current
/// resident size. False where the kernel does not offer it.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn status_bytes(key: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: u64 = status.lines().find_map(|l| l.strip_prefix(key))?.trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb * 1024)
}
