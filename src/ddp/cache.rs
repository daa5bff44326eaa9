//! A cache of trajectory distributions on disk, keyed by everything that determines
//! them (terrain, gait, simulator, reward and DDP settings), so DDP runs once per
//! terrain and every training run reuses its result.

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Serialize;

use super::LinearGaussian;

/// The directory of the cache, `runs/cache/ddp/` under the working directory (beside
/// the runs' logs; git-ignored).
pub fn default_dir() -> PathBuf {
    Path::new("runs").join("cache").join("ddp")
}

/// A stable 64-bit key for any serializable settings (FNV-1a over their JSON).
pub fn key(settings: &impl Serialize) -> Result<u64> {
    let text = serde_json::to_string(settings)?;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    Ok(h)
}

/// The cache file for a terrain and a key.
pub fn path(dir: &Path, terrain: &str, key: u64) -> PathBuf {
    dir.join(format!("{terrain}-{key:016x}.json"))
}

/// Loads the distribution for `terrain` and `settings` if cached, else computes and
/// stores it. Returns it and whether it came from the cache. An unreadable cache file
/// is recomputed and replaced, never trusted.
pub fn get_or_compute(
    dir: &Path,
    terrain: &str,
    settings: &impl Serialize,
    compute: impl FnOnce() -> Result<LinearGaussian>,
) -> Result<(LinearGaussian, bool)> {
    let file = path(dir, terrain, key(settings)?);
    if file.exists() {
        match LinearGaussian::load(&file) {
            Ok(dist) => return Ok((dist, true)),
            Err(e) => eprintln!("ignoring the cached distribution: {e:#}"),
        }
    }
    let dist = compute()?;
    dist.save(&file)?;
    Ok((dist, false))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dist(a: f64) -> LinearGaussian {
        LinearGaussian {
            state_dim: 1,
            action_dim: 1,
            states: vec![vec![0.0]],
            actions: vec![vec![a]],
            gains: vec![vec![0.0]],
            cov_chol: vec![vec![1.0]],
            demonstrator: None,
        }
    }

    #[test]
    fn computes_once_then_reuses_and_keys_on_settings() {
        let dir = std::env::temp_dir().join(format!("ddp-cache-{}", std::process::id()));
        let (d, hit) = get_or_compute(&dir, "t", &("a", 1), || Ok(dist(1.0))).unwrap();
        assert!(!hit && d == dist(1.0));
        let (d, hit) = get_or_compute(&dir, "t", &("a", 1), || panic!("cached")).unwrap();
        assert!(hit && d == dist(1.0));
        let (_, hit) = get_or_compute(&dir, "t", &("a", 2), || Ok(dist(2.0))).unwrap();
        assert!(!hit, "other settings, other entry");
        // A corrupt entry is recomputed.
        std::fs::write(path(&dir, "t", key(&("a", 1)).unwrap()), "{").unwrap();
        let (d, hit) = get_or_compute(&dir, "t", &("a", 1), || Ok(dist(3.0))).unwrap();
        assert!(!hit && d == dist(3.0));
        std::fs::remove_dir_all(&dir).ok();
    }
}
