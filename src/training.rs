//! The run a config describes, by the policy search it names (`gps.algorithm`): the
//! paper's importance-sampled GPS ([`crate::gps::train()`]) or mirror-descent GPS
//! ([`crate::mdgps::train()`]), both after the same DDP guiding samples and supervised
//! initialization θ⁰. `train` and every grid cell start here.

use anyhow::Result;

use crate::gps::config::{Algorithm, TrainConfig};
use crate::gps::train::{Summary, TrainOptions};

/// Trains (or resumes) the run `config` describes and evaluates its result.
pub fn train(config: TrainConfig, options: &TrainOptions) -> Result<Summary> {
    match config.gps.algorithm {
        Algorithm::Importance => crate::gps::train(config, options),
        Algorithm::Mdgps => crate::mdgps::train(config, options),
    }
}
