//! Guided policy search: the importance-sampled objective, the optimizers, the sample
//! set with its mixture sampling density, and the training loop (Algorithm 1) in its
//! parts: the run's setup, the samples, the initialization (and its cache), one GPS iteration, the run
//! state on disk, the logs and where the importance weights lie; and the paper's proposed curriculum over terrains.

pub mod objective;
pub mod optimizer;

pub use objective::{
    ImportanceBatch, Objective, gps_objective, normalized_weights, supervised_loss,
};
pub use optimizer::{
    Method, OptimizeReport, OptimizerConfig, minimize, minimize_stochastic, minimize_with,
};
pub mod config;
pub mod curriculum;
pub mod dagger;
pub mod init;
pub mod init_cache;
pub mod iteration;
pub mod logger;
pub mod run_state;
pub mod samples;
pub mod sampling;
pub mod setup;
pub mod train;
pub mod weight_shares;

pub use config::{Acceptance, GpsSettings, TerrainChoice, TrainConfig};
pub use setup::TrainOptions;
pub use train::{Summary, train};

#[cfg(test)]
pub(crate) mod tests;
