//! Where the committed data lives — the experiment configs, the fixed terrains and the
//! gait, all under `experiments/` — found at run time, so a binary built in one place
//! runs from a checkout anywhere.
//!
//! The data directory is, in order: the one a command's `--data-dir` names, the
//! environment variable `GPS_BIPED_DATA_DIR`, or the first `experiments/` holding
//! `terrains/` in the working directory or one of its parents.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Result, bail};

/// The environment variable that names the data directory.
pub const ENV: &str = "GPS_BIPED_DATA_DIR";

static EXPLICIT: OnceLock<PathBuf> = OnceLock::new();

/// Sets the data directory for this process (a command's `--data-dir`); the first call
/// wins.
pub fn set_dir(dir: PathBuf) -> Result<()> {
    if !looks_like_data(&dir) {
        bail!(
            "--data-dir {}: not a data directory (it should hold terrains/ and simbicon.toml, like the repository's experiments/)",
            dir.display()
        );
    }
    EXPLICIT.get_or_init(|| dir);
    Ok(())
}

fn looks_like_data(dir: &Path) -> bool {
    dir.join("terrains").is_dir() && dir.join("simbicon.toml").is_file()
}

/// The data directory (the repository's `experiments/`).
pub fn dir() -> Result<PathBuf> {
    if let Some(dir) = EXPLICIT.get() {
        return Ok(dir.clone());
    }
    let mut looked = Vec::new();
    if let Some(dir) = std::env::var_os(ENV) {
        let dir = PathBuf::from(dir);
        if looks_like_data(&dir) {
            return Ok(dir);
        }
        bail!(
            "{ENV}={} is not a data directory (it should hold terrains/ and simbicon.toml, like the repository's experiments/)",
            dir.display()
        );
    }
    let cwd = std::env::current_dir()?;
    for base in cwd.ancestors() {
        let candidate = base.join("experiments");
        if looks_like_data(&candidate) {
            return Ok(candidate);
        }
        looked.push(candidate);
    }
    bail!(
        "cannot find the data directory (experiments/ with terrains/ and simbicon.toml): looked in {}; run from the repository, or pass --data-dir or set {ENV}",
        looked
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// A path inside the data directory.
pub fn path(relative: impl AsRef<Path>) -> Result<PathBuf> {
    Ok(dir()?.join(relative))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_repository_data_is_found_from_the_working_directory() {
        // Tests run in the package root, whose experiments/ is the data.
        let dir = dir().unwrap();
        assert!(dir.join("terrains/train-00.json").is_file(), "{dir:?}");
        assert!(!looks_like_data(&dir.join("terrains")));
    }
}
