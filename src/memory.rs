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

/// Memory the system could give this process now (Linux `MemAvailable`
/// plus free swap, or less where its cgroup is limited), in bytes; `None`
/// where it does not say. Checks against it hold for this machine: a
/// config accepted here may still be refused on a smaller one.
pub fn available() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb =
        |key: &str| -> Option<u64> { info.lines().find_map(|l| l.strip_prefix(key))?.trim().trim_end_matches("kB").trim().parse().ok() };
    let system = (kb("MemAvailable:")? + kb("SwapFree:").unwrap_or(0)) * 1024;
    Some(cgroup_room().map_or(system, |c| c.min(system)))
}

/// What this process's cgroup (v2: a container, a batch job's allocation)
/// still lets it take, where it sets a limit.
fn cgroup_room() -> Option<u64> {
    let read = |f: &str| std::fs::read_to_string(format!("/sys/fs/cgroup/{f}")).ok()?.trim().parse::<u64>().ok();
    Some(read("memory.max")?.saturating_sub(read("memory.current").unwrap_or(0)))
}

/// `bytes` for people: "3.2 GB", "512 kB".
pub fn human(bytes: u64) -> String {
    let b = bytes as f64;
    match bytes {
        0..1_000_000 => format!("{:.0} kB", b / 1e3),
        1_000_000..1_000_000_000 => format!("{:.0} MB", b / 1e6),
        1_000_000_000..1_000_000_000_000 => format!("{:.1} GB", b / 1e9),
        _ => format!("{:.1} TB", b / 1e12),
    }
}

/// Refuses a host allocation for `what` that the system cannot give:
/// `bytes` is `None` when the size overflows 64 bits. The error names the
/// bytes needed, the bytes available, and `fix`.
pub fn check_host(what: &str, bytes: Option<u64>, fix: &str) -> anyhow::Result<()> {
    let Some(avail) = available() else { return Ok(()) };
    match bytes {
        Some(b) if b <= avail => Ok(()),
        Some(b) => anyhow::bail!("{what} needs {} ({b} bytes) of memory, but {} are available; {fix}", human(b), human(avail)),
        None => anyhow::bail!("{what} needs more than 2^64 bytes of memory ({} are available); {fix}", human(avail)),
    }
}
