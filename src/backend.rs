//! The Burn backend, chosen at run time: `ndarray` or `flex` on the CPU, `wgpu` on a
//! GPU (or a Vulkan CPU driver) when the crate is built with `--features wgpu`.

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
    /// The default CPU backend (picked by `bench gps`; see the README).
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
            #[allow(deprecated)]
            Backend::Ndarray => Device::ndarray(),
            Backend::Flex => Device::flex(),
            Backend::Wgpu => wgpu_device()?,
        })
    }

    /// The device with automatic differentiation, for training.
    pub fn autodiff_device(self) -> Result<Device> {
        Ok(self.device()?.autodiff())
    }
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
