//! A cache of supervised fits on disk, beside the guiding samples': θ⁰'s fit reads only
//! the guiding samples, the network's initial weights and the fit's settings, so every
//! run that shares them fits the same θ⁰ to the bit. In a grid, a network's baseline,
//! curriculum and dropout cells at one seed share them: the first fits θ⁰ and the others
//! read it (30–430 s of a cell on one core, a quarter to a third of a recurrent one's).
//!
//! An entry is keyed by the fit's inputs, by value (hashes of the samples and the
//! initial weights, the settings themselves), and by the build: a hash of the running
//! executable, since any change to the code may change the fit's bits. So a rebuilt
//! binary, or another binary of the project, fits afresh. An entry holds the fitted
//! weights as Burn's record and the fit's report, behind a checksum. One that does not
//! read back whole is fitted again and replaced, never trusted; one that cannot be
//! written costs the next run the fit, and this one nothing.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

use super::optimizer::OptimizeReport;
use crate::policy::{Policy, PolicyNet};

/// Bumped whenever the entries' layout changes.
const FORMAT: &str = "gps-biped supervised fit 1";

/// The directory of the entries: `initializations/` in the distributions' cache.
pub fn dir(ddp_cache: &Path) -> PathBuf {
    ddp_cache.join("initializations")
}

/// A fit, fresh or from the cache.
pub struct Fit {
    pub net: PolicyNet,
    pub report: OptimizeReport,
    /// From the cache: the seconds the fit took when it was made.
    pub cached: Option<f64>,
}

/// The fit `key` names: read from the cache if there, else made by `fit` (returning
/// the network, its report and its seconds) and stored. `initial` is the network
/// before the fit, whose shape the cached weights are loaded into.
pub fn get_or_fit(
    dir: &Path,
    key: &impl Serialize,
    initial: PolicyNet,
    fit: impl FnOnce(PolicyNet) -> Result<(PolicyNet, OptimizeReport, f64)>,
) -> Result<Fit> {
    let build = match build() {
        Ok(build) => build,
        Err(e) => {
            // No build to key by: fit, and leave the cache alone.
            eprintln!("warning: the supervised fit is not cached: {e:#}");
            let (net, report, _) = fit(initial)?;
            return Ok(Fit {
                net,
                report,
                cached: None,
            });
        }
    };
    let file = dir.join(format!(
        "{:016x}.bin",
        crate::io::settings_key(&(FORMAT, build, key))?
    ));
    if file.exists() {
        match std::fs::read(&file)
            .map_err(anyhow::Error::from)
            .and_then(|b| decode(initial.clone(), b))
        {
            Ok(fit) => return Ok(fit),
            Err(e) => eprintln!(
                "ignoring the cached supervised fit {}: {e:#}",
                file.display()
            ),
        }
    }
    let (net, report, seconds) = fit(initial)?;
    if let Err(e) = encode(&net, &report, seconds).and_then(|b| crate::io::write_atomic(&file, &b))
    {
        eprintln!("warning: the supervised fit was not cached: {e:#}");
    }
    Ok(Fit {
        net,
        report,
        cached: None,
    })
}

/// A hash of the running executable: the build whose code makes the fits it keys.
/// Read through `/proc/self/exe`, which is the running file even after a rebuild has
/// replaced it on disk (its path then names the new build, or nothing).
fn build() -> Result<u64> {
    static BUILD: OnceLock<u64> = OnceLock::new();
    if let Some(&b) = BUILD.get() {
        return Ok(b);
    }
    let bytes = std::fs::read("/proc/self/exe").or_else(|_| {
        let exe = std::env::current_exe().context("cannot find the running executable")?;
        std::fs::read(&exe).with_context(|| format!("cannot read {}", exe.display()))
    })?;
    Ok(*BUILD.get_or_init(|| crate::io::checksum(&bytes)))
}

/// What an entry holds besides the weights. The losses are kept as their bits.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    initial_loss: u64,
    final_loss: u64,
    evaluations: usize,
    seconds: f64,
    weights_bytes: usize,
    weights_checksum: u64,
}

/// `FORMAT`, a line of JSON (the header), then the weights' record.
fn encode(net: &PolicyNet, report: &OptimizeReport, seconds: f64) -> Result<Vec<u8>> {
    let weights = Policy::weights_bytes(net)?;
    let header = Header {
        initial_loss: report.initial_loss.to_bits(),
        final_loss: report.final_loss.to_bits(),
        evaluations: report.evaluations,
        seconds,
        weights_bytes: weights.len(),
        weights_checksum: crate::io::checksum(&weights),
    };
    let mut out = format!("{FORMAT}\n{}\n", serde_json::to_string(&header)?).into_bytes();
    out.extend_from_slice(&weights);
    Ok(out)
}

fn decode(initial: PolicyNet, bytes: Vec<u8>) -> Result<Fit> {
    let mut lines = bytes.splitn(3, |&b| b == b'\n');
    let (Some(format), Some(header), Some(weights)) = (lines.next(), lines.next(), lines.next())
    else {
        bail!("not an entry of this cache");
    };
    ensure!(format == FORMAT.as_bytes(), "not an entry of this cache");
    let header: Header = serde_json::from_slice(header).context("a damaged header")?;
    ensure!(
        weights.len() == header.weights_bytes
            && crate::io::checksum(weights) == header.weights_checksum,
        "the weights do not match their checksum"
    );
    let net = Policy::weights_from_bytes(initial, weights.to_vec(), "the cached fit")?;
    Ok(Fit {
        net,
        report: OptimizeReport {
            initial_loss: f64::from_bits(header.initial_loss),
            final_loss: f64::from_bits(header.final_loss),
            evaluations: header.evaluations,
        },
        cached: Some(header.seconds),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::{Activation, Architecture, PolicyConfig};

    /// A recurrent net whose weights depend on `seed` alone (not on the device's
    /// generator, which the tests running beside this one draw from).
    fn net(seed: u64) -> PolicyNet {
        let device = crate::backend::Backend::Flex.device().unwrap();
        let base =
            PolicyConfig::new(Architecture::Recurrent, 5, Activation::Softplus).init_net(&device);
        let values: Vec<f64> = (0..base.flat_parameters().len())
            .map(|i| ((seed as f64 + 1.0) * (i as f64 + 0.5)).sin() / 3.0)
            .collect();
        base.with_flat_parameters(&values, burn::tensor::DType::F32)
    }

    fn bits(net: &PolicyNet) -> Vec<u64> {
        net.flat_parameters().iter().map(|v| v.to_bits()).collect()
    }

    fn report(k: usize) -> OptimizeReport {
        OptimizeReport {
            initial_loss: 1.0 / 3.0 + k as f64,
            final_loss: -0.1 / 7.0,
            evaluations: 17 + k,
        }
    }

    #[test]
    fn a_fit_reads_back_bit_for_bit_and_a_damaged_one_is_fitted_again() {
        let dir = std::env::temp_dir().join(format!("init-cache-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let fitted = net(2);
        let fit = get_or_fit(&dir, &("k", 1), net(1), |_| {
            Ok((fitted.clone(), report(0), 12.5))
        })
        .unwrap();
        assert!(fit.cached.is_none());
        let hit = get_or_fit(&dir, &("k", 1), net(1), |_| panic!("cached")).unwrap();
        assert_eq!(hit.cached, Some(12.5));
        assert_eq!(bits(&hit.net), bits(&fitted));
        assert_ne!(
            bits(&hit.net),
            bits(&net(1)),
            "the fitted weights, not the initial"
        );
        let (a, b) = (hit.report, report(0));
        assert_eq!(a.initial_loss.to_bits(), b.initial_loss.to_bits());
        assert_eq!(a.final_loss.to_bits(), b.final_loss.to_bits());
        assert_eq!(a.evaluations, b.evaluations);
        let other = get_or_fit(&dir, &("k", 2), net(1), |n| Ok((n, report(1), 1.0))).unwrap();
        assert!(other.cached.is_none(), "another key, another entry");

        // A flipped bit in the weights or the header, a cut file and a stranger's file
        // are each fitted again, and replaced by a whole entry.
        let file = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| {
                let b = std::fs::read(p).unwrap();
                b.windows(4).any(|w| w == b"12.5")
            })
            .unwrap();
        let good = std::fs::read(&file).unwrap();
        let header_end = good.iter().rposition(|&b| b == b'}').unwrap();
        let mut flipped = good.clone();
        flipped[good.len() - 40] ^= 4;
        let mut flipped_header = good.clone();
        flipped_header[header_end - 3] ^= 1;
        for bad in [
            flipped,
            flipped_header,
            good[..good.len() - 100].to_vec(),
            b"{}".to_vec(),
        ] {
            std::fs::write(&file, bad).unwrap();
            let fit = get_or_fit(&dir, &("k", 1), net(1), |_| {
                Ok((fitted.clone(), report(0), 12.5))
            })
            .unwrap();
            assert!(fit.cached.is_none());
            assert_eq!(
                std::fs::read(&file).unwrap(),
                good,
                "replaced by a whole entry"
            );
        }
        // Weights of another shape are refused, not loaded.
        let small = PolicyConfig::new(Architecture::Shallow, 3, Activation::Relu)
            .init_net(&crate::backend::Backend::Flex.device().unwrap());
        assert!(decode(net(1), good.clone()).is_ok());
        assert!(decode(small, good).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_cache_that_cannot_be_written_leaves_the_fit_alone() {
        let file = std::env::temp_dir().join(format!("init-cache-file-{}", std::process::id()));
        std::fs::write(&file, "not a directory").unwrap();
        let fit = get_or_fit(&file.join("sub"), &1, net(3), |n| Ok((n, report(2), 2.0))).unwrap();
        assert!(fit.cached.is_none());
        assert_eq!(bits(&fit.net), bits(&net(3)));
        std::fs::remove_file(&file).unwrap();
    }
}
