//! A cache of guiding samples on disk, beside the distributions' cache: every run with
//! the same seed draws the same samples from the same distribution, so a grid's cells
//! (all 12 networks, and each future-work method, at one seed) draw them once between
//! them instead of once each (80–120 s of a cell on one core).
//!
//! An entry holds the samples bit for bit: the floats as their 8 bytes, the rest as
//! JSON, and a checksum over all of it. An entry that does not read back whole is drawn
//! again and replaced, never trusted; one that cannot be written (a full disk) costs the
//! next run the draw, and this one nothing.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::biped::{ACTION_DIM, STATE_DIM};
use crate::rollout::{Outcome, Trajectory};
use crate::task::FEATURE_DIM;

/// Bumped whenever the entries' layout changes.
const FORMAT: &str = "gps-biped guiding samples 1";

/// The directory of the entries: `guiding-samples/` in the distributions' cache.
pub fn dir(ddp_cache: &Path) -> PathBuf {
    ddp_cache.join("guiding-samples")
}

/// The samples `key` names on `terrain`: read from the cache if there, else drawn by
/// `draw` and stored. Returns them and whether they came from the cache.
pub fn get_or_draw(
    dir: &Path,
    terrain: &str,
    key: &impl Serialize,
    draw: impl FnOnce() -> Result<Vec<Trajectory>>,
) -> Result<(Vec<Trajectory>, bool)> {
    let file = dir.join(format!(
        "{terrain}-{:016x}.bin",
        crate::io::settings_key(key)?
    ));
    if file.exists() {
        match std::fs::read(&file)
            .map_err(anyhow::Error::from)
            .and_then(|b| decode(&b))
        {
            Ok(samples) => return Ok((samples, true)),
            Err(e) => eprintln!(
                "ignoring the cached guiding samples {}: {e:#}",
                file.display()
            ),
        }
    }
    let samples = draw()?;
    if let Err(e) = crate::io::write_atomic(&file, &encode(&samples)?) {
        eprintln!("warning: the guiding samples were not cached: {e:#}");
    }
    Ok((samples, false))
}

/// What each trajectory holds besides its per-step floats.
#[derive(Serialize, Deserialize)]
struct Header {
    terrain: String,
    noise_seed: u64,
    control_dt: f64,
    outcome: Outcome,
    steps: usize,
}

/// `FORMAT`, a newline, the headers' JSON and a newline; then each trajectory's
/// states, features, actions and rewards as little-endian f64 and its foot contacts
/// as bytes; then the FNV-1a hash of everything before it.
fn encode(samples: &[Trajectory]) -> Result<Vec<u8>> {
    let headers: Vec<Header> = samples
        .iter()
        .map(|t| Header {
            terrain: t.terrain.clone(),
            noise_seed: t.noise_seed,
            control_dt: t.control_dt,
            outcome: t.outcome,
            steps: t.len(),
        })
        .collect();
    let mut out = format!("{FORMAT}\n{}\n", serde_json::to_string(&headers)?).into_bytes();
    for t in samples {
        ensure!(
            t.states.len() == t.len() + 1
                && t.features.len() == t.len()
                && t.rewards.len() == t.len()
                && t.foot_contacts.len() == t.len(),
            "a trajectory's per-step records disagree in length"
        );
        let floats = t.states.iter().flatten();
        let floats = floats.chain(t.features.iter().flatten());
        let floats = floats.chain(t.actions.iter().flatten()).chain(&t.rewards);
        for x in floats {
            out.extend_from_slice(&x.to_le_bytes());
        }
        out.extend(t.foot_contacts.iter().flatten().map(|&c| u8::from(c)));
    }
    let hash = crate::io::checksum(&out);
    out.extend_from_slice(&hash.to_le_bytes());
    Ok(out)
}

fn decode(bytes: &[u8]) -> Result<Vec<Trajectory>> {
    ensure!(bytes.len() >= 8, "the file is too short");
    let (body, hash) = bytes.split_at(bytes.len() - 8);
    ensure!(
        crate::io::checksum(body).to_le_bytes() == hash,
        "its checksum does not match (a partial or damaged file)"
    );
    let mut lines = body.splitn(3, |&b| b == b'\n');
    let (Some(format), Some(headers), Some(mut rest)) = (lines.next(), lines.next(), lines.next())
    else {
        bail!("no header");
    };
    ensure!(format == FORMAT.as_bytes(), "not an entry of this version");
    let headers: Vec<Header> = serde_json::from_slice(headers).context("its header")?;
    let mut take = |n: usize| -> Result<&[u8]> {
        ensure!(rest.len() >= n, "the file ends early");
        let (head, tail) = rest.split_at(n);
        rest = tail;
        Ok(head)
    };
    let mut out = Vec::with_capacity(headers.len());
    for h in headers {
        let mut floats = |n: usize| -> Result<Vec<f64>> {
            Ok(take(8 * n)?
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
                .collect())
        };
        let states = rows::<STATE_DIM>(&floats((h.steps + 1) * STATE_DIM)?);
        let features = rows::<FEATURE_DIM>(&floats(h.steps * FEATURE_DIM)?);
        let actions = rows::<ACTION_DIM>(&floats(h.steps * ACTION_DIM)?);
        let rewards = floats(h.steps)?;
        let foot_contacts = take(2 * h.steps)?
            .chunks_exact(2)
            .map(|c| [c[0] != 0, c[1] != 0])
            .collect();
        out.push(Trajectory {
            terrain: h.terrain,
            noise_seed: h.noise_seed,
            control_dt: h.control_dt,
            states,
            features,
            actions,
            rewards,
            foot_contacts,
            outcome: h.outcome,
        });
    }
    ensure!(rest.is_empty(), "the file has bytes past its samples");
    Ok(out)
}

fn rows<const N: usize>(flat: &[f64]) -> Vec<[f64; N]> {
    flat.chunks_exact(N)
        .map(|r| r.try_into().expect("N floats"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trajectory(seed: u64, steps: usize) -> Trajectory {
        let x = |i: usize, j: usize| {
            ((seed as f64 + 1.0) * (i as f64 + 0.5) / (j as f64 + 3.0)).sin() * 1e3
        };
        Trajectory {
            terrain: "train-03".into(),
            noise_seed: seed,
            control_dt: 0.01,
            states: (0..=steps)
                .map(|i| std::array::from_fn(|j| x(i, j)))
                .collect(),
            features: (0..steps)
                .map(|i| std::array::from_fn(|j| x(i, j + 40)))
                .collect(),
            actions: (0..steps)
                .map(|i| std::array::from_fn(|j| x(i, j + 80)))
                .collect(),
            rewards: (0..steps).map(|i| -x(i, 99).abs()).collect(),
            foot_contacts: (0..steps).map(|i| [i % 3 == 0, i % 5 == 1]).collect(),
            outcome: Outcome {
                success: seed.is_multiple_of(2),
                failure: (!seed.is_multiple_of(2))
                    .then_some((crate::task::Failure::BodyContact, steps / 2)),
                distance: x(7, 7),
                mean_speed: 1.0 / 3.0,
            },
        }
    }

    #[test]
    fn an_entry_reads_back_bit_for_bit_and_a_damaged_one_is_drawn_again() {
        let dir = std::env::temp_dir().join(format!("sample-cache-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let samples = vec![trajectory(1, 7), trajectory(2, 0), trajectory(3, 12)];
        let (got, hit) = get_or_draw(&dir, "t", &("k", 1), || Ok(samples.clone())).unwrap();
        assert!(!hit && got == samples);
        let (got, hit) = get_or_draw(&dir, "t", &("k", 1), || panic!("cached")).unwrap();
        assert!(hit);
        // Bit for bit, not just equal: -0.0 and 0.0 compare equal.
        let bits = |s: &[Trajectory]| -> Vec<u64> {
            s.iter()
                .flat_map(|t| t.states.iter().flatten().chain(t.rewards.iter()))
                .map(|x| x.to_bits())
                .collect()
        };
        assert_eq!(got, samples);
        assert_eq!(bits(&got), bits(&samples));
        let (_, hit) = get_or_draw(&dir, "t", &("k", 2), || Ok(vec![trajectory(4, 3)])).unwrap();
        assert!(!hit, "another key, another entry");

        // A flipped bit, a cut file and a stranger's file are each drawn again.
        let file = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| std::fs::read(p).unwrap().len() > 2000)
            .unwrap();
        let good = std::fs::read(&file).unwrap();
        let mut flipped = good.clone();
        flipped[good.len() / 2] ^= 4;
        for bad in [flipped, good[..good.len() - 100].to_vec(), b"{}".to_vec()] {
            std::fs::write(&file, bad).unwrap();
            let (got, hit) = get_or_draw(&dir, "t", &("k", 1), || Ok(samples.clone())).unwrap();
            assert!(!hit && got == samples);
            assert_eq!(
                std::fs::read(&file).unwrap(),
                good,
                "replaced by a whole entry"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_cache_that_cannot_be_written_leaves_the_draw_alone() {
        let file = std::env::temp_dir().join(format!("sample-cache-file-{}", std::process::id()));
        std::fs::write(&file, "not a directory").unwrap();
        let samples = vec![trajectory(5, 4)];
        let (got, hit) = get_or_draw(&file.join("sub"), "t", &1, || Ok(samples.clone())).unwrap();
        assert!(!hit && got == samples);
        std::fs::remove_file(&file).unwrap();
    }
}
