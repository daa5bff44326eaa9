//! Benchmarks that print their figures; the last line of standard output is JSON. The
//! `bench` binary is a thin command line over these; `experiments/bench/README.md` has the
//! figures and how to compare them.

pub mod ddp;
pub mod dynamics;
pub mod fit;
pub mod gps;
pub mod mdgps;
pub mod policy;
pub mod products;
pub mod reward;
pub mod sim;

use anyhow::Result;

use crate::ddp::biped::BipedProblem;
use crate::policy::{Activation, PolicyConfig};

/// The biped's DDP problem on a fixed terrain with the default settings, and the
/// SIMBICON demonstration it starts from ([`BipedProblem::on_terrain`]).
pub fn demonstration(
    terrain: &str,
) -> Result<(BipedProblem, crate::ddp::Rollout<crate::ddp::biped::Steps>)> {
    BipedProblem::on_terrain(terrain)
}

pub fn policy_config(arch: &str, activation: Activation) -> Result<PolicyConfig> {
    let mut config = PolicyConfig::preset(arch)?;
    config.activation = activation;
    Ok(config)
}
