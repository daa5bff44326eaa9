//! Small file helpers shared by every command that saves work, and the test-only hook
//! that stops a process at a chosen instant.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result};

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
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    kill_point(&format!(
        "write {}: before the rename",
        file_name.to_string_lossy()
    ));
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))?;
    kill_point(&format!("write {}: renamed", file_name.to_string_lossy()));
    Ok(())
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
        eprintln!("kill-point {n} {label}: stopped, waiting for SIGKILL");
        std::io::stderr().flush().ok();
        loop {
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
    }
}
