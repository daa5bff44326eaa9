//! What this process has used so far, from `getrusage`: CPU time and peak resident
//! memory. A grid's cells each run in their own process, so these are a cell's
//! compute and memory whatever else shares the machine (wall time is not: a cell
//! sharing the cores, or paused, takes longer without computing more).

fn rusage() -> Option<libc::rusage> {
    // SAFETY: getrusage fills the struct it is given.
    unsafe {
        let mut usage: libc::rusage = std::mem::zeroed();
        (libc::getrusage(libc::RUSAGE_SELF, &mut usage) == 0).then_some(usage)
    }
}

/// CPU seconds (user and system, all threads) this process has used.
pub fn cpu_seconds() -> f64 {
    let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    rusage().map_or(0.0, |u| seconds(u.ru_utime) + seconds(u.ru_stime))
}

/// This process's peak resident memory, bytes.
pub fn peak_memory_bytes() -> u64 {
    rusage().map_or(0, |u| u.ru_maxrss as u64 * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clock(id: libc::clockid_t) -> f64 {
        // SAFETY: clock_gettime fills the struct it is given.
        let t = unsafe {
            let mut t: libc::timespec = std::mem::zeroed();
            assert_eq!(libc::clock_gettime(id, &mut t), 0);
            t
        };
        t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
    }

    #[test]
    fn cpu_time_agrees_with_the_process_cpu_clock_and_counts_this_threads_work() {
        // The kernel's process CPU clock, read around the call, brackets it (other
        // tests' threads add to both).
        let low = clock(libc::CLOCK_PROCESS_CPUTIME_ID);
        let cpu = cpu_seconds();
        let high = clock(libc::CLOCK_PROCESS_CPUTIME_ID);
        assert!(
            low - 0.01 <= cpu && cpu <= high + 0.01,
            "{low} ≤ {cpu} ≤ {high}"
        );
        // 0.2 s of this thread's CPU time, however loaded the machine, adds at least
        // that much to the process's.
        let thread0 = clock(libc::CLOCK_THREAD_CPUTIME_ID);
        let mut x = 1.0f64;
        while clock(libc::CLOCK_THREAD_CPUTIME_ID) - thread0 < 0.2 {
            x = std::hint::black_box(x * 1.000_000_1 + 1e-9);
        }
        let worked = cpu_seconds() - cpu;
        assert!(worked >= 0.19, "0.2 s of work, counted {worked}");
    }

    /// A field of `/proc/self/status` in bytes (`VmHWM`, `VmRSS`: the kernel gives kB).
    fn proc_status_bytes(field: &str) -> u64 {
        let status = std::fs::read_to_string("/proc/self/status").unwrap();
        let line = status
            .lines()
            .find(|l| l.starts_with(field))
            .unwrap_or_else(|| panic!("no {field} in /proc/self/status"));
        let kb: u64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
        kb * 1024
    }

    #[test]
    fn peak_memory_is_the_kernels_high_water_mark_in_bytes() {
        // 256 MiB written page by page is resident, so the peak is at least that.
        let mut buffer = vec![0u8; 256 << 20];
        for i in (0..buffer.len()).step_by(4096) {
            buffer[i] = 1;
        }
        std::hint::black_box(&buffer);
        let rss = proc_status_bytes("VmRSS:");
        let peak = peak_memory_bytes();
        let hwm = proc_status_bytes("VmHWM:");
        assert!(rss >= 256 << 20, "{rss}");
        // getrusage and /proc read the same high-water mark, which the kernel updates
        // from per-thread counters a few pages at a time (and other tests' threads may
        // raise it between the readings).
        assert!(
            peak + (4 << 20) >= rss,
            "peak {peak} below the resident {rss}"
        );
        assert!(peak <= hwm + (64 << 20), "peak {peak}, VmHWM {hwm}");
        drop(buffer);
    }
}
