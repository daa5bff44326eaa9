//! The fixed affine maps between the task's units and the network's: standardized
//! features in, standardized torques out.

use anyhow::{Result, ensure};
use serde::{Deserialize, Serialize};

use crate::biped::ACTION_DIM;
use crate::rollout::Trajectory;
use crate::task::FEATURE_DIM;

/// Fixed affine maps: standardized features in, standardized torques out. Computed
/// once from the guiding samples and never trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    pub feature_mean: Vec<f64>,
    pub feature_std: Vec<f64>,
    pub action_mean: Vec<f64>,
    pub action_std: Vec<f64>,
    /// Features the network never sees: their standardized input is held at 0.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ignored_features: Vec<usize>,
}

impl Normalization {
    /// No change of units.
    pub fn identity() -> Self {
        Self {
            feature_mean: vec![0.0; FEATURE_DIM],
            feature_std: vec![1.0; FEATURE_DIM],
            action_mean: vec![0.0; ACTION_DIM],
            action_std: vec![1.0; ACTION_DIM],
            ignored_features: Vec::new(),
        }
    }

    /// The network's input for feature `k` of value `v`.
    pub fn feature(&self, k: usize, v: f64) -> f64 {
        if self.ignored_features.contains(&k) {
            0.0
        } else {
            (v - self.feature_mean[k]) / self.feature_std[k]
        }
    }

    /// Means and standard deviations over every step of `trajectories`. A nearly
    /// constant feature keeps a unit scale rather than blowing up.
    pub fn fit(trajectories: &[&Trajectory]) -> Result<Self> {
        let steps: usize = trajectories.iter().map(|t| t.len()).sum();
        ensure!(steps > 1, "normalization needs at least two samples");
        let stats = |dim: usize, value: &dyn Fn(&Trajectory, usize, usize) -> f64| {
            let mut mean = vec![0.0; dim];
            let mut sq = vec![0.0; dim];
            for traj in trajectories {
                for t in 0..traj.len() {
                    for k in 0..dim {
                        let v = value(traj, t, k);
                        mean[k] += v;
                        sq[k] += v * v;
                    }
                }
            }
            let n = steps as f64;
            let std: Vec<f64> = (0..dim)
                .map(|k| {
                    let m = mean[k] / n;
                    let var = (sq[k] / n - m * m).max(0.0);
                    if var.sqrt() < 1e-3 { 1.0 } else { var.sqrt() }
                })
                .collect();
            (mean.iter().map(|m| m / n).collect::<Vec<_>>(), std)
        };
        let (feature_mean, feature_std) = stats(FEATURE_DIM, &|tr, t, k| tr.features[t][k]);
        let (action_mean, action_std) = stats(ACTION_DIM, &|tr, t, k| tr.actions[t][k]);
        Ok(Self {
            feature_mean,
            feature_std,
            action_mean,
            action_std,
            ignored_features: Vec::new(),
        })
    }

    /// The same maps with `features` hidden from the network.
    pub fn ignoring(mut self, features: &[usize]) -> Self {
        self.ignored_features = features.to_vec();
        self
    }

    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.feature_mean.len() == FEATURE_DIM
                && self.feature_std.len() == FEATURE_DIM
                && self.action_mean.len() == ACTION_DIM
                && self.action_std.len() == ACTION_DIM,
            "normalization has the wrong sizes"
        );
        let all = self
            .feature_mean
            .iter()
            .chain(&self.feature_std)
            .chain(&self.action_mean)
            .chain(&self.action_std);
        ensure!(
            all.into_iter().all(|v| v.is_finite()),
            "normalization is not finite"
        );
        ensure!(
            self.feature_std
                .iter()
                .chain(&self.action_std)
                .all(|&s| s > 0.0),
            "normalization scales must be positive"
        );
        ensure!(
            self.ignored_features.iter().all(|&k| k < FEATURE_DIM),
            "an ignored feature is not one of the {FEATURE_DIM} features"
        );
        Ok(())
    }

    /// `log π(u)` in torque units = `log π(ũ)` in normalized units + this constant
    /// (the Jacobian of the output scaling).
    pub fn log_jacobian(&self) -> f64 {
        -self.action_std.iter().map(|s| s.ln()).sum::<f64>()
    }

    pub fn normalize_features(&self, x: &[f64], out: &mut [f32]) {
        for k in 0..FEATURE_DIM {
            out[k] = self.feature(k, x[k]) as f32;
        }
    }

    pub fn normalize_action(&self, u: &[f64], out: &mut [f32]) {
        for k in 0..ACTION_DIM {
            out[k] = ((u[k] - self.action_mean[k]) / self.action_std[k]) as f32;
        }
    }
}
