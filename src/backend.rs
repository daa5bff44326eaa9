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
/// global pool, where the CPU backends run their kernels.
pub fn flush_denormals_everywhere() -> bool {
    let here = crate::fpu::flush_denormals();
    rayon::broadcast(|_| crate::fpu::flush_denormals());
    here
}
