//! The Burn backend, chosen at run time: `ndarray` or `flex` on the CPU, `wgpu` on a
//! GPU (or a Vulkan CPU driver) when the crate is built with `--features wgpu`.
//!
//! # Choosing one
//!
//! `--device ndarray|flex|wgpu` (or `device = "..."` in the config) picks
//! Burn's backend at run time, with no code change; `wgpu` needs a build with
//! `--features wgpu`. The default is `flex`, the faster CPU backend by `bench gps` (`experiments/bench/README.md`).
//! On Mesa's Vulkan CPU driver (lavapipe) `train --config smoke --device wgpu
//! --iterations 1` runs end to end in 77 s, and `tests/wgpu.rs` checks that wgpu and flex
//! give the same losses to 1e-4.

use anyhow::{Result, bail};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    Ndarray,
    Flex,
    Wgpu,
}

impl Backend {
    /// The default CPU backend (picked by `bench gps`; `experiments/bench/README.md`).
    pub const DEFAULT: Backend = Backend::Flex;

    pub fn name(self) -> &'static str {
        match self {
            Backend::Ndarray => "ndarray",
            Backend::Flex => "flex",
            Backend::Wgpu => "wgpu",
        }
    }

    /// The device to compute on, without autodiff.
    pub fn device(self) -> Result<Device> {
        Ok(match self {
            Backend::Ndarray => ndarray_device()?,
            Backend::Flex => Device::flex(),
            Backend::Wgpu => wgpu_device()?,
        })
    }

    /// The device with automatic differentiation, for training.
    pub fn autodiff_device(self) -> Result<Device> {
        Ok(self.device()?.autodiff())
    }
}

#[cfg(feature = "ndarray")]
#[allow(deprecated)]
fn ndarray_device() -> Result<Device> {
    Ok(Device::ndarray())
}

#[cfg(not(feature = "ndarray"))]
fn ndarray_device() -> Result<Device> {
    bail!(
        "this build has no ndarray backend: rebuild with `cargo build --release --features ndarray`"
    )
}

#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device> {
    Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device() -> Result<Device> {
    bail!("this build has no wgpu backend: rebuild with `cargo build --release --features wgpu`")
}

impl std::str::FromStr for Backend {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s {
            "ndarray" => Backend::Ndarray,
            "flex" => Backend::Flex,
            "wgpu" => Backend::Wgpu,
            _ => bail!("unknown device '{s}' (known: ndarray, flex, wgpu)"),
        })
    }
}

/// Flushes denormals to zero (FTZ/DAZ) on this thread and on every thread of rayon's
/// global pool, where the CPU backends run their kernels. For a whole process (the
/// binaries' choice); a library call scopes it with [`FlushedDenormals`].
pub fn flush_denormals_everywhere() -> bool {
    let here = crate::fpu::flush_denormals();
    rayon::broadcast(|_| crate::fpu::flush_denormals());
    here
}

/// Denormals flushed to zero on this thread and on every thread of the current rayon
/// pool for as long as it lives; dropped, each thread's own setting comes back. Drop it
/// on the thread that made it (it is not `Send`).
pub struct FlushedDenormals {
    here: Option<u32>,
    pool: Vec<Option<u32>>,
    _not_send: std::marker::PhantomData<*const ()>,
}

impl FlushedDenormals {
    pub fn start() -> Self {
        let here = crate::fpu::control();
        let pool = rayon::broadcast(|_| {
            let word = crate::fpu::control();
            crate::fpu::flush_denormals();
            word
        });
        crate::fpu::flush_denormals();
        Self {
            here,
            pool,
            _not_send: std::marker::PhantomData,
        }
    }
}

impl Drop for FlushedDenormals {
    fn drop(&mut self) {
        let pool = &self.pool;
        rayon::broadcast(|ctx| crate::fpu::restore(pool[ctx.index()]));
        crate::fpu::restore(self.here);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flushed_denormals_are_restored_on_every_thread_when_dropped() {
        // On a pool of its own, so that no other test's threads change.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            let quarter = || std::hint::black_box(f64::MIN_POSITIVE) / 4.0;
            let everywhere = || rayon::broadcast(|_| quarter());
            assert!(quarter() > 0.0 && everywhere().iter().all(|&q| q > 0.0));
            let flushed = FlushedDenormals::start();
            if crate::fpu::control().is_some() {
                assert_eq!(quarter(), 0.0);
                assert!(everywhere().iter().all(|&q| q == 0.0));
            }
            drop(flushed);
            assert!(quarter() > 0.0, "this thread still flushes");
            assert!(
                everywhere().iter().all(|&q| q > 0.0),
                "a pool thread still flushes"
            );
        });
    }
}
