//! Benchmarks that print their figures; the last line of standard output is JSON. The
//! `bench` binary is a thin command line over these; `experiments/bench/README.md` has the
//! figures and how to compare them.

pub mod ddp;
pub mod dynamics;
pub mod fit;
pub mod gps;
pub mod policy;
pub mod products;
pub mod reward;
pub mod sim;

use std::sync::Arc;

use anyhow::Result;

use crate::policy::{Activation, PolicyConfig};
use crate::rollout::RolloutConfig;
use crate::simbicon::{Gait, Simbicon};
use crate::simulator::SimConfig;
use crate::terrain;

/// The biped's DDP problem on a fixed terrain with the default settings, and the
/// SIMBICON demonstration it starts from.
pub fn demonstration(
    terrain: &str,
) -> Result<(
    crate::ddp::biped::BipedProblem,
    crate::ddp::Rollout<crate::ddp::biped::Steps>,
)> {
    use crate::ddp::biped::{BipedProblem, DdpSettings};
    let terrain = Arc::new(terrain::resolve(terrain)?);
    let gait = Gait::committed()?;
    let rollout = RolloutConfig::default();
    let mut problem = BipedProblem::new(
        terrain.clone(),
        SimConfig::default(),
        rollout.reward,
        rollout.steps,
    )
    .with_settings(&DdpSettings::default());
    let demo = problem.demonstration(Simbicon::new(gait, terrain))?;
    Ok((problem, demo))
}

pub fn policy_config(arch: &str, activation: Activation) -> Result<PolicyConfig> {
    let mut config = PolicyConfig::preset(arch)?;
    config.activation = activation;
    Ok(config)
}
