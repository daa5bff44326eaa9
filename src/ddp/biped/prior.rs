//! The adaptive-guiding prior (GPS 2013): the reward term `λ log π(u_t | x_t)` that
//! pulls DDP's trajectories toward a policy (its quadratic expansion in the offsets is
//! the problem's, `BipedProblem::add_prior_expansion`).

use std::sync::Arc;

use crate::biped::{ACTION_DIM, Action};
use crate::ddp::Vector;
use crate::task::Features;

/// A policy DDP can be rewarded for agreeing with, as adaptive guiding samples need
/// (GPS 2013): the policy's mean torques, advancing a recurrent memory (empty for
/// feed-forward nets), and its Gaussian noise.
pub trait ActionPrior: Send + Sync {
    fn initial_memory(&self) -> Vector;
    fn mean(&self, features: &Features, memory: &mut Vector) -> Action;
    fn torque_std(&self) -> Action;
}

/// The reward term `λ log π(u_t | x_t)` that pulls DDP's trajectories toward a policy.
/// Its expansion is Gauss–Newton in `e = u − μ(x)`, the policy's memory frozen at
/// each step as SIMBICON's machine is.
#[derive(Clone)]
pub struct PolicyPrior {
    pub policy: Arc<dyn ActionPrior>,
    /// λ.
    pub weight: f64,
}

impl PolicyPrior {
    /// The policy's memory before each step and its mean torques along a trajectory.
    pub(super) fn along(&self, features: &[Features]) -> (Vec<Vector>, Vec<Action>) {
        let mut memory = self.policy.initial_memory();
        features
            .iter()
            .map(|f| {
                let before = memory.clone();
                (before, self.policy.mean(f, &mut memory))
            })
            .unzip()
    }

    /// `λ log π(u_t | x_t)` at every step of a trajectory.
    pub fn rewards(&self, features: &[Features], torques: &[Action]) -> Vec<f64> {
        let std = self.policy.torque_std();
        let log_norm: f64 = std
            .iter()
            .map(|s| -0.5 * (2.0 * std::f64::consts::PI).ln() - s.ln())
            .sum();
        let (_, means) = self.along(features);
        means
            .iter()
            .zip(torques)
            .map(|(mu, u)| {
                let quad: f64 = (0..ACTION_DIM)
                    .map(|k| ((u[k] - mu[k]) / std[k]).powi(2))
                    .sum();
                self.weight * (log_norm - 0.5 * quad)
            })
            .collect()
    }
}
