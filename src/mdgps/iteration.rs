//! One mirror-descent GPS iteration on the biped, on-policy (Montgomery and Levine 2016;
//! Berkeley GPS's `algorithm_mdgps.py` with `sample_on_policy`):
//!
//! 1. per training terrain, in parallel: N noisy trials of π_θ; the dynamics and π̄
//!    fitted to those that walked; the return's expansion; the C-step's controller at
//!    the KL bound ε;
//! 2. the S-step: π_θ regressed onto every terrain's controller means at its samples'
//!    states, weighted by the controllers' precisions, warm-started from θ.
//!
//! The local controllers are never executed: time-indexed linear laws drift out of phase
//! under motor noise and fall, while the policy's own samples stay on its states.
//! Terrains where fewer than two samples walked take no part in the step.

use std::sync::Arc;

use anyhow::{Context, Result};
use burn::tensor::{Tensor, TensorData};
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::verdict::{Scores, Verdict, paired_gain};
use super::{c_step, cost, dynamics, lqg, policy_fit, s_step};
use crate::biped::ACTION_DIM;
use crate::policy::{InferencePolicy, Policy, PolicyController, TrajectoryBatch};
use crate::rollout::{RolloutConfig, Trajectory, run_trial};
use crate::simulator::SimConfig;
use crate::terrain::Terrain;

/// What one iteration does.
#[derive(Debug, Clone)]
pub struct Settings {
    /// On-policy samples per terrain.
    pub samples: usize,
    /// The dynamics' and π̄'s prior strength, in samples.
    pub strength: f64,
    /// The C-step's mean KL bound per step.
    pub epsilon: f64,
    /// The samples' action noise, N·m.
    pub policy_std: f64,
    pub s_step: crate::gps::OptimizerConfig,
    pub target: Target,
    /// Each terrain's multiplier of `epsilon`, by the terrains' order (none: 1).
    pub multipliers: Vec<f64>,
    /// Plan the recurrent network's memory with the biped's state ([`planned_states`]).
    pub memory_in_state: bool,
}

/// What the S-step regresses the network onto (a config key, `mdgps.target`).
pub use crate::gps::config::SStepTarget as Target;

/// One terrain's C-step.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TerrainStep {
    pub terrain: String,
    pub walked: usize,
    pub eta: Option<f64>,
    pub kl: Option<f64>,
    pub predicted_gain: Option<f64>,
    /// The mean return of the samples that walked (none if none did).
    pub walked_return: Option<f64>,
    /// The fitted dynamics' one-step error on the samples that fell, before their fall
    /// (held out: only those that walked are fitted), against the steps' own size.
    pub dynamics_error: Option<f64>,
}

/// What an iteration did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct IterationLog {
    /// The share of this iteration's on-policy samples (of π_θ before the step) that
    /// walked.
    pub on_policy_success: f64,
    pub terrains: Vec<TerrainStep>,
    pub s_step_initial_loss: f64,
    pub s_step_final_loss: f64,
    pub simulator_steps: usize,
    /// The on-policy samples' returns and walking, terrain by terrain: what the check of
    /// the step (`mdgps.verify`) compares the new policy's against.
    #[serde(skip)]
    pub scores: Scores,
}

/// A terrain's C-step result and the samples it was fitted to.
struct Solved {
    step: TerrainStep,
    samples: Vec<Trajectory>,
    /// The C-step's controller, the local models and the samples that walked.
    target: Option<(lqg::LinearGaussianPolicy, LocalModel, Vec<Trajectory>)>,
}

/// Each sample's vectors (planned states, mean actions), step by step.
pub type Sequences = Vec<Vec<DVector<f64>>>;

/// A trajectory's rows (states, actions) as vectors.
pub fn vectors(rows: &[impl AsRef<[f64]>]) -> Vec<DVector<f64>> {
    rows.iter()
        .map(|r| DVector::from_column_slice(r.as_ref()))
        .collect()
}

/// A terrain's local models, fitted to the samples that walked there: the dynamics,
/// the policy's linearization π̄, the return's quadratic cost and the start's Gaussian.
pub struct LocalModel {
    pub dynamics: dynamics::LinearGaussianDynamics,
    pub prior: lqg::LinearGaussianPolicy,
    pub cost: lqg::QuadraticCost,
    pub x0_mean: DVector<f64>,
    pub x0_cov: DMatrix<f64>,
    /// The network's mean actions along each sample, which π̄ was fitted to.
    pub means: Vec<Vec<DVector<f64>>>,
    /// Each sample's planned states ([`planned_states`]), which the models are in.
    pub planned: Vec<Vec<DVector<f64>>>,
}

/// The network's mean actions along a sample and its memory entering each step and
/// after the last (a recurrent network's; empty vectors for a feed-forward one).
fn network_along(
    inference: &InferencePolicy,
    sample: &Trajectory,
) -> (Vec<DVector<f64>>, Vec<DVector<f64>>) {
    let mut memory = inference.initial_state();
    let mut memories = vec![memory.clone()];
    let means = sample
        .features
        .iter()
        .map(|f| {
            let mean = DVector::from_column_slice(&inference.mean(f, &mut memory));
            memories.push(memory.clone());
            mean
        })
        .collect();
    (means, memories)
}

/// A sample's states as the C-step plans them: the biped's, each followed, with `memory`
/// (`mdgps.memory_in_state`), by the recurrent network's memory entering that step, so
/// that the dynamics, π̄ and the controller see it (the paper's suggestion) where
/// otherwise its variation is noise in π̄. The memory's own dynamics are the network's,
/// fitted with the biped's from the samples.
pub fn planned_states(
    inference: &InferencePolicy,
    sample: &Trajectory,
    memory: bool,
) -> Vec<DVector<f64>> {
    let memories = memory.then(|| network_along(inference, sample).1);
    with_memory(sample, memories.as_deref())
}

/// `sample`'s states, each followed by the network's memory entering that step, if given.
fn with_memory(sample: &Trajectory, memories: Option<&[DVector<f64>]>) -> Vec<DVector<f64>> {
    let states = vectors(&sample.states);
    let Some(memories) = memories else {
        return states;
    };
    states
        .iter()
        .zip(memories)
        .map(|(x, h)| DVector::from_iterator(x.len() + h.len(), x.iter().chain(h).copied()))
        .collect()
}

/// `Σ ‖x̂_{t+1} − x_{t+1}‖ / Σ ‖x_{t+1} − x_t‖` over the held-out samples' steps, with
/// `planned` their planned states: the one-step error in the biped's state against the
/// step's own size (0: exact; 1: no better than "no change").
pub fn relative_error(
    model: &dynamics::LinearGaussianDynamics,
    held_out: &[&Trajectory],
    planned: &[Vec<DVector<f64>>],
    steps: usize,
) -> f64 {
    let (mut err, mut size) = (0.0, 0.0);
    for (s, zs) in held_out.iter().zip(planned) {
        let us = vectors(&s.actions);
        let n = s.states[0].len();
        for t in 0..steps.min(cost::live_steps(s)).min(model.f.len()) {
            let next = zs[t + 1].rows(0, n);
            err += (model.predict(t, &zs[t], &us[t]).rows(0, n) - next).norm();
            size += (next - zs[t].rows(0, n)).norm();
        }
    }
    err / size.max(f64::MIN_POSITIVE)
}

/// The dynamics fitted to `walked` (whole trials) in their `planned` states with a prior
/// of `strength` samples.
pub fn fit_dynamics(
    walked: &[&Trajectory],
    planned: &[Vec<DVector<f64>>],
    strength: f64,
) -> Result<dynamics::LinearGaussianDynamics> {
    let states = planned;
    let actions: Vec<Vec<DVector<f64>>> = walked.iter().map(|s| vectors(&s.actions)).collect();
    let pairs: Vec<dynamics::Sample> = states
        .iter()
        .zip(&actions)
        .map(|(x, u)| dynamics::Sample {
            states: x,
            actions: u,
        })
        .collect();
    dynamics::fit(&pairs, strength)
}

impl LocalModel {
    /// Fits the models to `walked` (at least 2 whole trials) with a prior of `strength`
    /// samples, for a policy acting with `policy_std` N·m of noise, in the planned states
    /// with the network's `memory` or without.
    pub fn fit(
        inference: &InferencePolicy,
        walked: &[&Trajectory],
        (rollout, terrain): (&RolloutConfig, &Terrain),
        (strength, policy_std): (f64, f64),
        memory: bool,
    ) -> Result<Self> {
        // One pass of the network along each sample gives its means and its memory.
        let (planned, means): (Sequences, Sequences) = walked
            .iter()
            .map(|s| {
                let (means, memories) = network_along(inference, s);
                (with_memory(s, memory.then_some(&memories[..])), means)
            })
            .unzip();
        let noise = DMatrix::identity(ACTION_DIM, ACTION_DIM) * policy_std.powi(2);
        Self::from_means(
            walked,
            (planned, means),
            (rollout, terrain),
            strength,
            &|_| noise.clone(),
        )
    }

    /// Fits the models to `walked` (at least 2 whole trials) in their `planned` states,
    /// for a policy whose mean actions along them are `means` and whose action noise at
    /// step t is `noise(t)`.
    pub fn from_means(
        walked: &[&Trajectory],
        (planned, means): (Sequences, Sequences),
        (rollout, terrain): (&RolloutConfig, &Terrain),
        strength: f64,
        noise: &dyn Fn(usize) -> DMatrix<f64>,
    ) -> Result<Self> {
        let states = &planned;
        let along: Vec<policy_fit::PolicySample> = states
            .iter()
            .zip(&means)
            .map(|(x, m)| policy_fit::PolicySample {
                states: x,
                means: m,
            })
            .collect();
        let x0_mean =
            states.iter().map(|x| x[0].clone()).sum::<DVector<f64>>() / states.len() as f64;
        // Every trial starts from the same pose: a small spread keeps the forward pass
        // well posed.
        let x0_cov = DMatrix::identity(x0_mean.len(), x0_mean.len()) * 1e-8;
        let mut prior = policy_fit::fit(&along, strength, &DMatrix::zeros(ACTION_DIM, ACTION_DIM))?;
        for (t, cov) in prior.cov.iter_mut().enumerate() {
            *cov += noise(t);
        }
        let biped = cost::cost(walked, rollout.steps, &rollout.reward, terrain)?;
        let memory = x0_mean.len() - walked[0].states[0].len();
        Ok(Self {
            dynamics: fit_dynamics(walked, &planned, strength)?,
            prior,
            cost: cost::with_free_states(&biped, walked[0].states[0].len(), memory),
            x0_mean,
            x0_cov,
            means,
            planned,
        })
    }

    /// The expected cost of `controller` under the fitted dynamics (up to a constant).
    pub fn expected_cost(&self, controller: &lqg::LinearGaussianPolicy) -> f64 {
        lqg::expected_cost(
            &self.cost,
            &lqg::forward(&self.dynamics, controller, &self.x0_mean, &self.x0_cov),
        )
    }

    /// The C-step at the bound `epsilon`, and the gain in return it predicts over π̄.
    pub fn c_step(&self, epsilon: f64) -> Result<(c_step::CStep, f64)> {
        let step = c_step::solve(
            &self.dynamics,
            &self.cost,
            &self.prior,
            (&self.x0_mean, &self.x0_cov),
            epsilon,
            1.0,
            &c_step::DualSettings::default(),
        )?;
        let gain = self.expected_cost(&self.prior) - self.expected_cost(&step.controller);
        Ok((step, gain))
    }
}

/// `n` noisy trials of `inference` on the run's `terrain_index`-th training terrain, on
/// iteration `k`'s noise: the noise of that iteration's samples, which the check of its
/// step (`mdgps.verify`) draws the new policy on again.
fn draw(
    inference: &InferencePolicy,
    terrain: &Arc<Terrain>,
    (sim, rollout): (&SimConfig, &RolloutConfig),
    n: usize,
    (run_seed, k, terrain_index): (u64, usize, usize),
) -> Result<Vec<Trajectory>> {
    (0..n)
        .map(|i| {
            let index = ((k as u64) << 32) | ((terrain_index as u64) << 16) | i as u64;
            let s = crate::seeds::stream(run_seed, crate::seeds::Purpose::OnPolicySamples, index);
            run_trial(
                terrain,
                sim,
                &mut PolicyController::new(inference, true, s),
                rollout,
                s,
            )
        })
        .collect()
}

/// The C-step on one terrain from `policy`'s samples there.
fn c_step_on(
    inference: &InferencePolicy,
    terrain: &Arc<Terrain>,
    (sim, rollout): (&SimConfig, &RolloutConfig),
    settings: &Settings,
    (run_seed, k, terrain_index): (u64, usize, usize),
) -> Result<Solved> {
    let samples = draw(
        inference,
        terrain,
        (sim, rollout),
        settings.samples,
        (run_seed, k, terrain_index),
    )?;
    let walked: Vec<Trajectory> = samples
        .iter()
        .filter(|t| t.outcome.success)
        .cloned()
        .collect();
    let returns: Vec<f64> = walked.iter().map(|t| t.rewards.iter().sum()).collect();
    let mut step = TerrainStep {
        terrain: terrain.name.clone(),
        walked: walked.len(),
        eta: None,
        kl: None,
        predicted_gain: None,
        walked_return: (!returns.is_empty())
            .then(|| returns.iter().sum::<f64>() / returns.len() as f64),
        dynamics_error: None,
    };
    if walked.len() < 2 {
        return Ok(Solved {
            step,
            samples,
            target: None,
        });
    }
    let refs: Vec<&Trajectory> = walked.iter().collect();
    let local = LocalModel::fit(
        inference,
        &refs,
        (rollout, terrain),
        (settings.strength, settings.policy_std),
        settings.memory_in_state,
    )?;
    let fell: Vec<&Trajectory> = samples.iter().filter(|t| !t.outcome.success).collect();
    let planned: Vec<_> = fell
        .iter()
        .map(|s| planned_states(inference, s, settings.memory_in_state))
        .collect();
    step.dynamics_error =
        (!fell.is_empty()).then(|| relative_error(&local.dynamics, &fell, &planned, rollout.steps));
    let multiplier = settings.multipliers.get(terrain_index).copied();
    let (solved, gain) = local.c_step(settings.epsilon * multiplier.unwrap_or(1.0))?;
    step.eta = Some(solved.eta);
    step.kl = Some(solved.kl);
    step.predicted_gain = Some(gain);
    Ok(Solved {
        step,
        samples,
        target: Some((solved.controller, local, walked)),
    })
}

/// The S-step's regression on one terrain: its walking samples' features, the
/// controller's means at their states (normalized) and its precisions.
fn regression(
    policy: &Policy,
    (controller, local): (&lqg::LinearGaussianPolicy, &LocalModel),
    walked: &[Trajectory],
    (steps, target): (usize, Target),
    device: &burn::tensor::Device,
) -> Result<s_step::Regression> {
    let norm = &policy.normalization;
    let refs: Vec<&Trajectory> = walked.iter().collect();
    let batch = TrajectoryBatch::new(&refs, steps, norm, device)?;
    let n = walked.len();
    let mut targets = Vec::with_capacity(steps * n * ACTION_DIM);
    // Time-major, as the batch: t indexes every sample's means and states.
    #[allow(clippy::needless_range_loop)]
    for t in 0..steps {
        for i in 0..walked.len() {
            let x = &local.planned[i][t];
            let u = match target {
                Target::Controller => controller.mean(t, x),
                Target::Change => {
                    &local.means[i][t] + controller.mean(t, x) - local.prior.mean(t, x)
                }
            };
            targets
                .extend((0..ACTION_DIM).map(|k| (u[k] - norm.action_mean[k]) / norm.action_std[k]));
        }
    }
    let dtype = batch.features.dtype();
    let precisions: Vec<DMatrix<f64>> = controller
        .cov
        .iter()
        .map(|c| {
            c.clone()
                .try_inverse()
                .context("a controller covariance is singular")
        })
        .collect::<Result<_>>()?;
    Ok(s_step::Regression {
        features: batch.features,
        targets: Tensor::from_data(
            TensorData::new(targets, [steps, n, ACTION_DIM]),
            (device, dtype),
        ),
        factors: s_step::precision_factors(&precisions, &norm.action_std, (device, dtype))?,
        mask: None,
    })
}

/// Iteration `k` from `policy` (its net on an autodiff device) on `terrains`; the run's
/// seed and `k` draw the samples.
pub fn iteration(
    policy: &mut Policy,
    terrains: &[Arc<Terrain>],
    (sim, rollout): (&SimConfig, &RolloutConfig),
    settings: &Settings,
    (run_seed, k): (u64, usize),
) -> Result<IterationLog> {
    let inference = InferencePolicy::new(policy);
    let before = crate::simulator::control_steps_taken();
    let solved: Vec<Solved> = terrains
        .par_iter()
        .enumerate()
        .map(|(i, t)| c_step_on(&inference, t, (sim, rollout), settings, (run_seed, k, i)))
        .collect::<Result<_>>()?;
    let simulator_steps = (crate::simulator::control_steps_taken() - before) as usize;
    crate::io::kill_point("mdgps S-step");
    let all = solved.iter().flat_map(|s| &s.samples);
    let on_policy_success = crate::gps::sampling::success_fraction(all.clone());
    let scores = Scores::of(all);
    let device = policy.net.log_std.val().device();
    let parts: Vec<(f64, s_step::Regression)> = solved
        .iter()
        .filter_map(|s| s.target.as_ref())
        .map(|(controller, local, walked)| {
            Ok((
                walked.len() as f64,
                regression(
                    policy,
                    (controller, local),
                    walked,
                    (rollout.steps, settings.target),
                    &device,
                )?,
            ))
        })
        .collect::<Result<_>>()?;
    let total: f64 = parts.iter().map(|p| p.0).sum();
    let (mut initial, mut last) = (f64::NAN, f64::NAN);
    if total > 0.0 {
        let loss = |net: &crate::policy::PolicyNet| {
            parts
                .iter()
                .map(|(w, r)| r.loss(net).mul_scalar(w / total))
                .reduce(|a, b| a + b)
                .expect("at least one part")
        };
        let net = policy.net.clone();
        let (net, report) = crate::gps::optimizer::minimize(&settings.s_step, net, loss)?;
        policy.net = net;
        initial = report.initial_loss;
        last = report.final_loss;
    }
    Ok(IterationLog {
        on_policy_success,
        terrains: solved.into_iter().map(|s| s.step).collect(),
        s_step_initial_loss: initial,
        s_step_final_loss: last,
        simulator_steps,
        scores,
    })
}

/// The simulator's check of iteration `k`'s step (`mdgps.verify`): `candidate`, the
/// policy the S-step made, drawn on the noise of the iteration's samples of the policy
/// before it, on every training terrain, and judged against their `incumbent` scores.
#[derive(Debug, Clone)]
pub struct Check {
    pub verdict: Verdict,
    /// The paired gain in return per trial and its standard error.
    pub gain: (f64, f64),
    /// The candidate's share of trials that walked.
    pub walked: f64,
    pub simulator_steps: usize,
}

/// Draws `candidate` as iteration `k` drew its samples and judges it against them.
pub fn check(
    candidate: &Policy,
    terrains: &[Arc<Terrain>],
    (sim, rollout): (&SimConfig, &RolloutConfig),
    (samples, incumbent): (usize, &Scores),
    (run_seed, k): (u64, usize),
) -> Result<Check> {
    let inference = InferencePolicy::new(candidate);
    let before = crate::simulator::control_steps_taken();
    let drawn: Vec<Vec<Trajectory>> = terrains
        .par_iter()
        .enumerate()
        .map(|(i, t)| draw(&inference, t, (sim, rollout), samples, (run_seed, k, i)))
        .collect::<Result<_>>()?;
    let simulator_steps = (crate::simulator::control_steps_taken() - before) as usize;
    let scores = Scores::of(drawn.iter().flatten());
    Ok(Check {
        verdict: scores.judged_against(incumbent),
        gain: paired_gain(&scores.returns, &incumbent.returns),
        walked: scores.walked as f64 / scores.returns.len().max(1) as f64,
        simulator_steps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::biped::STATE_DIM;
    use crate::mdgps::dynamics::LinearGaussianDynamics;

    /// A trial of the known linear system `x' = 0.9 x + B u + c` over `len` steps,
    /// failing at `failure`.
    fn trial(len: usize, failure: Option<usize>) -> (Trajectory, LinearGaussianDynamics) {
        let (n, m) = (STATE_DIM, ACTION_DIM);
        let b = DMatrix::from_fn(n, m, |i, j| 0.01 * ((i + 2 * j) % 3) as f64);
        let c = DVector::from_fn(n, |i, _| 0.1 * (i % 4) as f64);
        let mut fxu = DMatrix::zeros(n, n + m);
        fxu.view_mut((0, 0), (n, n))
            .copy_from(&(DMatrix::identity(n, n) * 0.9));
        fxu.view_mut((0, n), (n, m)).copy_from(&b);
        let actions: Vec<[f64; ACTION_DIM]> = (0..len)
            .map(|t| std::array::from_fn(|k| 5.0 * ((t * 13 + k * 5) as f64).cos()))
            .collect();
        let mut states = vec![[1.0; STATE_DIM]];
        for u in &actions {
            let x = DVector::from_column_slice(states.last().unwrap());
            let next = fxu.view((0, 0), (n, n)) * x + &b * DVector::from_column_slice(u) + &c;
            states.push(std::array::from_fn(|i| next[i]));
        }
        let model = LinearGaussianDynamics {
            fxu: vec![fxu; len],
            f: vec![c; len],
            cov: vec![DMatrix::identity(n, n); len],
        };
        let trajectory = crate::mdgps::cost::tests::trial_along("linear", states, actions, failure);
        (trajectory, model)
    }

    #[test]
    fn the_dynamics_error_is_zero_for_the_true_model_and_one_for_no_change() {
        let planned = |s: &Trajectory| vec![vectors(&s.states)];
        let (s, exact) = trial(30, Some(20));
        let walking = trial(30, None).0;
        assert!(relative_error(&exact, &[&s], &planned(&s), 30) < 1e-12);
        let n = STATE_DIM;
        let mut still = exact.clone();
        for (fxu, f) in still.fxu.iter_mut().zip(&mut still.f) {
            fxu.fill(0.0);
            fxu.view_mut((0, 0), (n, n)).fill_with_identity();
            f.fill(0.0);
        }
        assert!((relative_error(&still, &[&s], &planned(&s), 30) - 1.0).abs() < 1e-12);
        // Only the steps before the failure count: a model wrong from step 20 on is exact.
        let mut late = exact.clone();
        for f in &mut late.f[20..] {
            f.fill(7.0);
        }
        assert!(relative_error(&late, &[&s], &planned(&s), 30) < 1e-12);
        assert!(relative_error(&late, &[&walking], &planned(&walking), 30) > 0.1);
    }

    #[test]
    fn the_check_draws_the_new_policy_on_the_noise_of_the_iterations_samples() {
        use crate::policy::PolicyConfig;
        use crate::policy::tests::random_policy;
        use crate::terrain::TerrainSpec;

        let device = burn::tensor::Device::flex();
        let policy = random_policy(PolicyConfig::preset("deep20").unwrap(), &device, 1);
        let terrains: Vec<Arc<Terrain>> = (0..2)
            .map(|i| Arc::new(Terrain::generate("t", i, TerrainSpec::default())))
            .collect();
        let sim = SimConfig::default();
        let rollout = RolloutConfig {
            steps: 30,
            ..RolloutConfig::default()
        };
        let inference = InferencePolicy::new(&policy);
        let (seed, k) = (7, 3);
        let drawn: Vec<Trajectory> = (0..terrains.len())
            .flat_map(|i| {
                draw(&inference, &terrains[i], (&sim, &rollout), 3, (seed, k, i)).unwrap()
            })
            .collect();
        let scores = Scores::of(&drawn);
        assert!(scores.returns.iter().any(|r| *r != scores.returns[0]));
        // The same policy on the same noise: the same trials, a gain of exactly nothing,
        // which is not a step.
        let checked = |k| {
            check(
                &policy,
                &terrains,
                (&sim, &rollout),
                (3, &scores),
                (seed, k),
            )
        };
        let same = checked(k).unwrap();
        assert_eq!(same.gain, (0.0, 0.0));
        assert_eq!(same.verdict, Verdict::Worse);
        let steps: usize = drawn.iter().map(|t| t.actions.len()).sum();
        // At least: other tests of this process may simulate meanwhile.
        assert!(same.simulator_steps >= steps);
        // Another iteration's noise: other trials.
        assert!(checked(k + 1).unwrap().gain.1 > 0.0);
    }

    #[test]
    fn a_recurrent_networks_memory_joins_the_planned_state_and_the_c_step_keeps_its_bound() {
        use crate::policy::PolicyConfig;
        use crate::policy::tests::random_policy;
        use crate::terrain::TerrainSpec;

        let device = burn::tensor::Device::flex();
        let config = PolicyConfig::preset("rnn20").unwrap();
        let policy = random_policy(config, &device, 2);
        let terrain = Arc::new(Terrain::generate("t", 3, TerrainSpec::default()));
        let rollout = RolloutConfig {
            steps: 20,
            ..RolloutConfig::default()
        };
        let inference = InferencePolicy::new(&policy);
        let samples = draw(
            &inference,
            &terrain,
            (&SimConfig::default(), &rollout),
            6,
            (1, 1, 0),
        )
        .unwrap();
        let refs: Vec<&Trajectory> = samples.iter().collect();
        assert!(refs.iter().all(|s| cost::live_steps(s) > 0));
        let fit = |memory| {
            LocalModel::fit(&inference, &refs, (&rollout, &terrain), (1.0, 10.0), memory).unwrap()
        };
        let (plain, with_memory) = (fit(false), fit(true));
        assert_eq!(plain.x0_mean.len(), STATE_DIM);
        assert_eq!(with_memory.x0_mean.len(), STATE_DIM + config.hidden);
        // The memory's part is the network's: its initial memory first, then what each
        // step leaves, which moves.
        let h0 = inference.initial_state();
        assert_eq!(with_memory.planned[0][0].rows(STATE_DIM, config.hidden), h0);
        assert_ne!(with_memory.planned[0][5].rows(STATE_DIM, config.hidden), h0);
        assert_eq!(
            with_memory.dynamics.fxu[0].ncols(),
            STATE_DIM + config.hidden + ACTION_DIM
        );
        // The C-step in the larger state meets its bound as in the biped's own.
        for local in [&plain, &with_memory] {
            let (step, _) = local.c_step(0.01).unwrap();
            assert!((step.kl - 0.01).abs() < 0.001, "KL {}", step.kl);
        }
    }
}
