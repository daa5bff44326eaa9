//! Small file helpers shared by every command that saves work: atomic writes, the lock
//! that keeps one process per run, and the test-only hook that stops a process at a
//! chosen instant.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result, bail};

/// Writes `bytes` to `path` atomically: a temporary file beside it, then a rename,
/// so a killed process never leaves a half-written file behind.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create directory {}", dir.display()))?;
    }
    let file_name = path
        .file_name()
        .with_context(|| format!("{} is not a file path", path.display()))?;
    let tmp = path.with_file_name(format!(
        ".{}.tmp-{}",
        file_name.to_string_lossy(),
        std::process::id()
    ));
    if let Err(e) = std::fs::write(&tmp, bytes) {
        // A full disk leaves no partial file behind to fill it further.
        let _ = std::fs::remove_file(&tmp);
        return Err(e).with_context(|| {
            format!(
                "cannot write {} (through {})",
                path.display(),
                tmp.display()
            )
        });
    }
    kill_point(&format!(
        "write {}: before the rename",
        file_name.to_string_lossy()
    ));
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))?;
    kill_point(&format!("write {}: renamed", file_name.to_string_lossy()));
    Ok(())
}

/// Checks that files can be written in `dir` (creating it), with a probe file made and
/// removed at once: an unwritable output is found in the first second, not hours in.
pub fn probe_writable(dir: &Path, what: &str) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the {what} {}", dir.display()))?;
    let probe = dir.join(format!(".probe-{}", std::process::id()));
    std::fs::write(&probe, b"probe")
        .with_context(|| format!("cannot write in the {what} {}", dir.display()))?;
    std::fs::remove_file(&probe).with_context(|| format!("cannot remove {}", probe.display()))?;
    Ok(())
}

/// An exclusive lock held for as long as a process works on a run (or a grid cell): an
/// `flock` on a lock file, which names the holder's PID. The kernel releases it when
/// the holder exits or is killed, so a lock left by a killed process never blocks; a
/// holder that ends normally removes the file.
pub struct RunLock {
    _file: std::fs::File,
    path: PathBuf,
}

impl RunLock {
    /// Takes the lock at `path` for `what` (as error messages name it), or fails at once,
    /// naming the holder's PID, when another process holds it.
    pub fn take(path: &Path, what: &str) -> Result<Self> {
        match Self::try_take(path)? {
            Some(lock) => Ok(lock),
            None => {
                let holder = std::fs::read_to_string(path).unwrap_or_default();
                let holder = match holder.trim() {
                    "" => String::new(),
                    pid => format!(" (PID {pid})"),
                };
                bail!(
                    "{what} is in use by another process{holder}: one process per run (lock {})",
                    path.display()
                )
            }
        }
    }

    /// The lock at `path`, or none while another process holds it.
    pub fn try_take(path: &Path) -> Result<Option<Self>> {
        use std::io::Write;
        use std::os::fd::AsRawFd;
        use std::os::unix::fs::MetadataExt;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create directory {}", dir.display()))?;
        }
        loop {
            let file = std::fs::OpenOptions::new()
                .create(true)
                .truncate(false)
                .read(true)
                .write(true)
                .open(path)
                .with_context(|| format!("cannot open the lock file {}", path.display()))?;
            // SAFETY: flock on a descriptor this process owns.
            let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
            if rc != 0 {
                return Ok(None);
            }
            // A holder that just ended may have removed the file we opened: lock the
            // one at the path now.
            let same = match (std::fs::metadata(path), file.metadata()) {
                (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
                _ => false,
            };
            if !same {
                continue;
            }
            file.set_len(0)
                .and_then(|()| (&file).write_all(format!("{}\n", std::process::id()).as_bytes()))
                .with_context(|| format!("cannot write the lock file {}", path.display()))?;
            return Ok(Some(Self {
                _file: file,
                path: path.to_path_buf(),
            }));
        }
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Removed while still held, so no other process can take a lock on a file that
        // is about to vanish without noticing (`take` checks the path after locking).
        std::fs::remove_file(&self.path).ok();
    }
}

/// Stops the process at its `N`-th kill point, where the environment variable
/// `GPS_BIPED_KILL_AT=N` says so (tests only): it prints `kill-point N <label>` to
/// standard error and waits, doing nothing more, for the test to SIGKILL it. With
/// `GPS_BIPED_KILL_POINTS=list` every point is printed as it passes. Kill points sit
/// at every file write (before and after its rename) and at every step of every
/// long phase (a DDP iteration, an optimizer step, a trial), so a test can stop a run
/// at an instant that timing alone would rarely hit.
pub fn kill_point(label: &str) {
    static COUNT: AtomicU64 = AtomicU64::new(0);
    static SETTINGS: std::sync::OnceLock<(Option<u64>, bool)> = std::sync::OnceLock::new();
    let (at, list) = *SETTINGS.get_or_init(|| {
        let at = std::env::var("GPS_BIPED_KILL_AT")
            .ok()
            .and_then(|v| v.parse().ok());
        let list = std::env::var("GPS_BIPED_KILL_POINTS").is_ok_and(|v| v == "list");
        (at, list)
    });
    if at.is_none() && !list {
        return;
    }
    let n = COUNT.fetch_add(1, Ordering::SeqCst) + 1;
    if list {
        eprintln!("kill-point {n} {label}");
    }
    if at == Some(n) {
        use std::io::Write;
        // `GPS_BIPED_PAUSE_UNTIL=FILE`: wait there until the file exists, then go on.
        if let Some(file) = std::env::var_os("GPS_BIPED_PAUSE_UNTIL") {
            eprintln!(
                "kill-point {n} {label}: paused until {} exists",
                Path::new(&file).display()
            );
            std::io::stderr().flush().ok();
            while !Path::new(&file).exists() {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            return;
        }
        eprintln!("kill-point {n} {label}: stopped, waiting for SIGKILL");
        std::io::stderr().flush().ok();
        loop {
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
    }
}

/// FNV-1a, 64 bits, over bytes: the one hash behind the seeds' terrain streams and the
/// caches' keys (stable across builds and machines, which `std`'s hashers are not).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// A cache key for any serializable settings: [`fnv1a`] over their JSON, so that every
/// field that determines a cached result is in its key.
pub fn settings_key(settings: &impl serde::Serialize) -> Result<u64> {
    Ok(fnv1a(serde_json::to_string(settings)?.as_bytes()))
}

/// How many times [`wait_for`] has slept, process-wide (a test's proof that it waited).
static WAITS: AtomicU64 = AtomicU64::new(0);

/// Polls `poll` every 500 ms until it gives a value: for an entry another process is
/// computing (a DDP distribution, a guiding sample set), whose lock it holds.
pub fn wait_for<T>(mut poll: impl FnMut() -> Result<Option<T>>) -> Result<T> {
    loop {
        if let Some(value) = poll()? {
            return Ok(value);
        }
        WAITS.fetch_add(1, Ordering::SeqCst);
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
}

/// [`wait_for`]'s sleeps so far.
pub fn waits() -> u64 {
    WAITS.load(Ordering::SeqCst)
}

/// FNV-1a, 64 bits, eight bytes at a time (a guard against damaged files, not against
/// tampering).
pub fn checksum(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let words = bytes.chunks_exact(8);
    let tail = words.remainder();
    for w in words {
        h = (h ^ u64::from_le_bytes(w.try_into().expect("8 bytes"))).wrapping_mul(0x0100_0000_01b3);
    }
    for &b in tail {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    h
}
