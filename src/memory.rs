//! The process's allocator settings. A GPS step allocates and frees tensors of a few
//! hundred MB each (1.26 M samples × 50 units × 4 bytes); glibc serves such blocks by
//! `mmap` and returns them on `free`, so every step the kernel zeroes and maps them
//! again: 20–30% of an objective evaluation on this machine (`perf`: `clear_page_erms`,
//! page faults). Serving every block from the heap and never trimming it keeps the
//! freed buffers for reuse, at the cost of keeping the peak in the process.
//!
//! One heap arena per core: the simulator allocates on every step (rapier's multibody
//! and contact buffers), and with one arena for all threads the two cores' rollouts
//! and DDP's perturbations waited on its lock (`bench ddp` 3.0–5.3 s an iteration
//! against 2.5 s with two arenas, side by side; deep 50's peak memory the same).

/// Keeps freed memory in the process for reuse (glibc only; elsewhere it does nothing
/// and returns false). Call it first thing in `main`, before any thread starts.
pub fn retain_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes the allocator's policy; called before any other
        // thread exists, so no allocation races with it.
        unsafe {
            libc::mallopt(libc::M_ARENA_MAX, arenas()) == 1
                && libc::mallopt(libc::M_MMAP_MAX, 0) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

/// One arena per core the process may use.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn arenas() -> i32 {
    std::thread::available_parallelism().map_or(1, |n| n.get().min(64) as i32)
}
