//! Guided policy search: the importance-sampled objective, the optimizers, the sample
//! set with its mixture sampling density, and the training loop.

pub mod objective;
pub mod optimizer;

pub use objective::{
    ImportanceBatch, Objective, gps_objective, normalized_weights, supervised_loss,
};
pub use optimizer::{
    Method, OptimizeReport, OptimizerConfig, minimize, minimize_stochastic, minimize_with,
};
pub mod config;
pub mod dagger;
pub mod samples;
pub mod train;

pub use config::{GpsSettings, TerrainChoice, TrainConfig};
pub use train::{Summary, TrainOptions, train};

#[cfg(test)]
mod tests;
