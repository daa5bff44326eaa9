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

use crate::io::settings_key as key;

/// The cache file for a terrain and a key.
pub fn path(dir: &Path, terrain: &str, key: u64) -> PathBuf {
    dir.join(format!("{terrain}-{key:016x}.json"))
}

/// Loads the distribution for `terrain` and `settings` if cached, else computes and
/// stores it (waiting first for another process computing it). Returns it and whether
/// it came from the cache. An unreadable cache file is recomputed and replaced, never
/// trusted.
pub fn get_or_compute(
    dir: &Path,
    terrain: &str,
    settings: &impl Serialize,
    compute: impl FnOnce() -> Result<LinearGaussian>,
) -> Result<(LinearGaussian, bool)> {
    let mut compute = Some(compute);
    // While another process computes this entry: wait for it, then read it.
    crate::io::wait_for(|| {
        let once = || compute.take().expect("computed at most once")();
        get_unless_busy(dir, terrain, settings, once)
    })
}

/// [`get_or_compute`], or none at once while another process is computing the entry
/// (`compute` is then not called).
pub fn get_unless_busy(
    dir: &Path,
    terrain: &str,
    settings: &impl Serialize,
    compute: impl FnOnce() -> Result<LinearGaussian>,
) -> Result<Option<(LinearGaussian, bool)>> {
    Ok(match try_get(dir, terrain, settings)? {
        None => None,
        Some(Found::Cached(dist)) => Some((*dist, true)),
        Some(Found::Free(lock)) => {
            // Computed and saved while this process holds the entry's lock.
            let dist = compute()?;
            dist.save(&path(dir, terrain, key(settings)?))?;
            drop(lock);
            Some((dist, false))
        }
    })
}

/// What [`try_get`] found.
pub enum Found {
    Cached(Box<LinearGaussian>),
    /// Not cached, and this process now holds the entry's lock.
    Free(crate::io::RunLock),
}

/// The cached entry, or this process's lock on computing it (`<entry>.lock`, so that
/// two runs starting together compute each terrain once between them); none while
/// another process holds that lock.
pub fn try_get(dir: &Path, terrain: &str, settings: &impl Serialize) -> Result<Option<Found>> {
    let file = path(dir, terrain, key(settings)?);
    let read = |file: &Path| match LinearGaussian::load(file) {
        Ok(dist) => Some(dist),
        Err(e) => {
            eprintln!("ignoring the cached distribution: {e:#}");
            None
        }
    };
    if file.exists()
        && let Some(dist) = read(&file)
    {
        return Ok(Some(Found::Cached(Box::new(dist))));
    }
    let lock_path = file.with_extension("lock");
    let Some(lock) = crate::io::RunLock::try_take(&lock_path)? else {
        return Ok(None);
    };
    // Written by the holder that just let go?
    if file.exists()
        && let Some(dist) = read(&file)
    {
        return Ok(Some(Found::Cached(Box::new(dist))));
    }
    Ok(Some(Found::Free(lock)))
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

    #[test]
    fn an_entry_being_computed_elsewhere_is_waited_for_not_computed_again() {
        let dir = std::env::temp_dir().join(format!("ddp-cache-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = path(&dir, "t", key(&"s").unwrap());
        // Another holder (a lock on the entry, as a computing process takes it).
        let held = crate::io::RunLock::try_take(&file.with_extension("lock"))
            .unwrap()
            .unwrap();
        assert!(try_get(&dir, "t", &"s").unwrap().is_none());
        let waiter = {
            let dir = dir.clone();
            std::thread::spawn(move || {
                get_or_compute(&dir, "t", &"s", || panic!("computed twice")).unwrap()
            })
        };
        // The waiter is seen to sleep in the wait loop before the entry appears (no
        // other test of this process waits on a lock), so the hit below is a wait's.
        let before = crate::io::waits();
        while crate::io::waits() == before {
            assert!(!waiter.is_finished(), "the waiter returned without waiting");
            std::thread::yield_now();
        }
        dist(4.0).save(&file).unwrap();
        drop(held);
        let (d, hit) = waiter.join().unwrap();
        assert!(hit && d == dist(4.0));
        assert!(matches!(
            try_get(&dir, "t", &"s").unwrap(),
            Some(Found::Cached(_))
        ));
        std::fs::remove_dir_all(&dir).ok();
    }
}
