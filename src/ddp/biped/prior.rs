//! The adaptive-guiding prior (GPS 2013): the reward term `λ log π(u_t | x_t)` that
//! pulls DDP's trajectories toward a policy, and its quadratic expansion.

use std::sync::Arc;

use rayon::prelude::*;

use crate::biped::{ACTION_DIM, Action};
use crate::ddp::{Matrix, QuadraticReward, Rollout, Vector, central_differences};
use crate::task::{self, Features};

use super::problem::{BipedProblem, Steps, state_of};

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

impl BipedProblem {
    /// Adds `λ log π(u | x)`'s expansion in the offsets to `quad`: with
    /// `e = S(x) + v − μ(x)`, `J = ∂e/∂x = K^s − ∂μ/∂x` and `P = λ Σ_π⁻¹`,
    /// `r_v = −P e`, `r_x = −Jᵀ P e`, `r_vv = −P`, `r_xx ≈ −Jᵀ P J`, `r_vx = −P J`.
    pub(super) fn add_prior_expansion(
        &self,
        prior: &PolicyPrior,
        rollout: &Rollout<Steps>,
        base_gains: Option<&[Matrix]>,
        quad: &mut [QuadraticReward],
    ) {
        let (memories, means) = prior.along(&rollout.aux.features);
        let std = prior.policy.torque_std();
        let precision = Matrix::from_diagonal(&Vector::from_fn(ACTION_DIM, |k, _| {
            prior.weight / (std[k] * std[k])
        }));
        let mean_gains: Vec<Matrix> = (0..quad.len())
            .into_par_iter()
            .map(|t| {
                let contact = rollout.aux.contacts[t];
                central_differences(
                    |x| {
                        let features = task::features(&state_of(x), contact, &self.terrain);
                        let mut memory = memories[t].clone();
                        Ok(Vector::from_column_slice(
                            &prior.policy.mean(&features, &mut memory),
                        ))
                    },
                    &rollout.states[t],
                    1e-6,
                )
                .expect("the policy's mean never fails")
            })
            .collect();
        for (t, q) in quad.iter_mut().enumerate() {
            let e = &rollout.aux.torques[t] - Vector::from_column_slice(&means[t]);
            let j = match base_gains {
                Some(gains) => &gains[t] - &mean_gains[t],
                None => -&mean_gains[t],
            };
            let pe = &precision * e;
            let pj = &precision * &j;
            q.ru -= &pe;
            q.rx -= j.transpose() * &pe;
            q.ruu -= &precision;
            q.rxx -= j.transpose() * &pj;
            q.rux -= pj;
        }
    }
}
