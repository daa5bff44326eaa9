//! The losses GPS optimizes, as Burn functions of the policy's log-likelihoods.
//!
//! For the samples ζ_1..ζ_m of one terrain, the regularized, self-normalized
//! importance-sampled estimate of the return is
//!
//! ```text
//! Φ(θ) = Σ_t [ Σ_i w_t^i r_t^i + w_r log Z_t ],   w_t^i = ρ_t^i / Z_t,   Z_t = Σ_i ρ_t^i,
//! log ρ_t^i = Σ_{s≤t} log π_θ(u_s^i | x^i_{1:s}) − log q(ζ^i_{1:t}),
//! ```
//!
//! computed in log space (cumulative sums and log-sum-exp), normalized within each
//! terrain and summed over terrains. `Z_t` has no `1/m`: that changes Φ by a constant.

use std::ops::Range;

use anyhow::{Result, ensure};
use burn::tensor::{Device, Tensor, TensorData};

/// The importance-sampling inputs of a set of samples, all `[T, N]` (time-major), with
/// the columns of each terrain.
pub struct ImportanceBatch {
    /// `log q(ζ_{1:t})` of every sample's prefix under the sampling mixture.
    pub log_q: Tensor<2>,
    /// `r(x_t, u_t)`.
    pub rewards: Tensor<2>,
    /// The samples (columns) of each terrain.
    pub groups: Vec<Range<usize>>,
}

impl ImportanceBatch {
    /// From per-sample rows (`log_q[i][t]`, `rewards[i][t]`), grouped by terrain.
    pub fn new(
        log_q: &[Vec<f64>],
        rewards: &[Vec<f64>],
        steps: usize,
        groups: Vec<Range<usize>>,
        device: &Device,
    ) -> Result<Self> {
        let n = log_q.len();
        ensure!(
            n == rewards.len(),
            "log q and rewards differ in sample count"
        );
        ensure!(
            groups.iter().map(|g| g.len()).sum::<usize>() == n
                && groups.iter().all(|g| !g.is_empty() && g.end <= n),
            "terrain groups must cover every sample once"
        );
        let to_tensor = |rows: &[Vec<f64>]| -> Result<Tensor<2>> {
            let mut v = vec![0f32; steps * n];
            for (i, row) in rows.iter().enumerate() {
                ensure!(
                    row.len() >= steps,
                    "sample {i} is shorter than {steps} steps"
                );
                for t in 0..steps {
                    ensure!(
                        row[t].is_finite(),
                        "sample {i} has a non-finite value at step {t}"
                    );
                    v[t * n + i] = row[t] as f32;
                }
            }
            Ok(Tensor::from_data(TensorData::new(v, [steps, n]), device))
        };
        Ok(Self {
            log_q: to_tensor(log_q)?,
            rewards: to_tensor(rewards)?,
            groups,
        })
    }
}

/// Φ and the estimate without the regularizer, both scalars (`[1]`) to maximize.
pub struct Objective {
    pub phi: Tensor<1>,
    pub estimate: Tensor<1>,
}

/// `log Σ_i exp(x_i)` along `dim`, shifted by the (constant) maximum for stability.
fn log_sum_exp(x: Tensor<2>, dim: usize) -> Tensor<2> {
    let m = x.clone().max_dim(dim).detach();
    (x - m.clone()).exp().sum_dim(dim).log() + m
}

/// `log ρ_t^i`: `[T, N]`.
fn log_ratios(log_pi: Tensor<2>, log_q: Tensor<2>) -> Tensor<2> {
    log_pi.cumsum(0) - log_q
}

/// The normalized weights `w_t^i` (`[T, N]`), summing to one over each terrain's
/// samples at every step.
pub fn normalized_weights(log_pi: Tensor<2>, batch: &ImportanceBatch) -> Tensor<2> {
    let log_rho = log_ratios(log_pi, batch.log_q.clone());
    let [t_len, _] = log_rho.dims();
    let parts = batch
        .groups
        .iter()
        .map(|g| {
            let lr = log_rho.clone().slice([0..t_len, g.clone()]);
            let log_z = log_sum_exp(lr.clone(), 1);
            (lr - log_z).exp()
        })
        .collect();
    Tensor::cat(parts, 1)
}

/// Φ with regularizer weight `w_r`, from the policy's `log π(u_t | x_{1:t})` (`[T, N]`).
pub fn gps_objective(log_pi: Tensor<2>, batch: &ImportanceBatch, w_r: f64) -> Objective {
    let log_rho = log_ratios(log_pi, batch.log_q.clone());
    let [t_len, _] = log_rho.dims();
    let mut estimate: Option<Tensor<1>> = None;
    let mut regularizer: Option<Tensor<1>> = None;
    for g in &batch.groups {
        let lr = log_rho.clone().slice([0..t_len, g.clone()]);
        let r = batch.rewards.clone().slice([0..t_len, g.clone()]);
        let log_z = log_sum_exp(lr.clone(), 1);
        let w = (lr - log_z.clone()).exp();
        let e = (w * r).sum();
        let z = log_z.sum();
        estimate = Some(match estimate {
            Some(acc) => acc + e,
            None => e,
        });
        regularizer = Some(match regularizer {
            Some(acc) => acc + z,
            None => z,
        });
    }
    let estimate = estimate.expect("at least one terrain");
    let phi = estimate.clone() + regularizer.expect("at least one terrain").mul_scalar(w_r);
    Objective { phi, estimate }
}

/// The supervised loss of GPS's initialization: the negative mean log-likelihood of the
/// guiding samples' actions.
pub fn supervised_loss(log_pi: Tensor<2>) -> Tensor<1> {
    log_pi.mean().neg()
}
