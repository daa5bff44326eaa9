//! From a terrain to guiding samples: DDP's settings (what the cache is keyed on), DDP
//! from the demonstration or from an earlier distribution toward a policy, the cache,
//! and the samples.

use std::sync::Arc;

use anyhow::{Context, Result, ensure};
use rayon::prelude::*;
use serde::Serialize;

use crate::biped::ACTION_DIM;
use crate::ddp::{Feedback, Matrix, Problem, Vector};
use crate::rollout::RolloutConfig;
use crate::seeds;
use crate::simbicon::Simbicon;
use crate::simulator::SimConfig;
use crate::task::RewardConfig;
use crate::terrain::Terrain;

use super::base::BaseLaw;
use super::prior::{ActionPrior, PolicyPrior};
use super::problem::{BipedProblem, DynamicsModel};

/// Bumped whenever the code that computes a distribution changes, so cached
/// distributions from older code are never reused.
pub const ALGORITHM_VERSION: u32 = 10;

/// Everything that determines a terrain's distribution besides the terrain, the gait
/// and the simulator: what the cache is keyed on, with them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DdpSettings {
    pub solver: crate::ddp::DdpConfig,
    /// Covariance multiplier: Σ = T · (−Q_uu)⁻¹.
    pub temperature: f64,
    /// Finite-difference steps. Steps this coarse average over contact switches,
    /// which finer ones turn into huge, misleading derivatives.
    pub eps_state: f64,
    pub eps_action: f64,
    /// Noisy trials scoring each line-search candidate.
    pub robust_trials: usize,
    pub dynamics: DynamicsModel,
    /// What the offsets are added to.
    pub base: BaseLaw,
}

impl Default for DdpSettings {
    fn default() -> Self {
        Self {
            solver: crate::ddp::DdpConfig::default(),
            temperature: 1e-3,
            eps_state: 1e-2,
            eps_action: 5.0,
            robust_trials: 32,
            dynamics: DynamicsModel::FiniteDifferences,
            base: BaseLaw::Demonstrator,
        }
    }
}

impl DdpSettings {
    /// Every value checked before DDP runs: a zero or negative step or temperature gives
    /// NaN derivatives or a degenerate distribution long after the command started.
    pub fn validate(&self) -> Result<()> {
        self.solver.validate().context("in [ddp.solver]")?;
        for (name, v) in [
            ("temperature", self.temperature),
            ("eps_state", self.eps_state),
            ("eps_action", self.eps_action),
        ] {
            ensure!(
                v.is_finite() && v > 0.0,
                "ddp.{name} must be positive and finite, got {v}"
            );
        }
        ensure!(
            self.robust_trials <= crate::evaluation::MAX_TRIALS,
            "ddp.robust_trials must be at most {}, got {}",
            crate::evaluation::MAX_TRIALS,
            self.robust_trials
        );
        if let DynamicsModel::LeastSquares { rollouts, .. } = self.dynamics {
            ensure!(
                rollouts >= 1,
                "ddp.dynamics: least squares needs at least one rollout"
            );
        }
        Ok(())
    }
}

impl BipedProblem {
    /// Takes the finite-difference steps, scoring trials and dynamics model from
    /// `settings`.
    pub fn with_settings(self, settings: &DdpSettings) -> Self {
        Self {
            eps_state: settings.eps_state,
            eps_action: settings.eps_action,
            robust_trials: settings.robust_trials,
            dynamics: settings.dynamics,
            base_law: settings.base,
            ..self
        }
    }
}

/// The result of DDP on one terrain.
pub struct Optimized {
    pub dist: crate::ddp::LinearGaussian,
    /// The return DDP started from: the demonstration's (or, adapting, the old law's).
    pub demo_return: f64,
    pub history: Vec<crate::ddp::Iteration>,
    /// Every line-search candidate.
    pub candidates: Vec<crate::ddp::Candidate>,
}

/// Runs DDP from the SIMBICON demonstration on `terrain` and returns the trajectory
/// distribution over torques.
pub fn optimize(
    terrain: &Arc<Terrain>,
    gait: crate::simbicon::Gait,
    sim: SimConfig,
    reward: RewardConfig,
    horizon: usize,
    settings: &DdpSettings,
    report: impl FnMut(&crate::ddp::Iteration),
) -> Result<Optimized> {
    let mut problem =
        BipedProblem::new(terrain.clone(), sim, reward, horizon).with_settings(settings);
    let demo = problem.demonstration(Simbicon::new(gait, terrain.clone()))?;
    let demo_return = demo.total_reward();
    let solution = crate::ddp::solve(&problem, demo, &settings.solver, report)?;
    let dist = problem.distribution(&solution, settings.temperature)?;
    Ok(Optimized {
        dist,
        demo_return,
        history: solution.history,
        candidates: solution.candidates,
    })
}

/// DDP again from `dist`'s law (on `terrain`, with the problem `dist` was made with),
/// its reward now `r(x, u) + λ log π(u | x)` for `prior`: the adaptive guiding
/// distribution of GPS 2013, which moves toward trajectories the policy can follow
/// (without a prior: plain DDP continued from `dist`). Only a distribution on top of
/// SIMBICON itself can be adapted: the linearized base's is stored in torques.
#[allow(clippy::too_many_arguments)]
pub fn adapt(
    dist: &crate::ddp::LinearGaussian,
    terrain: &Arc<Terrain>,
    gait: crate::simbicon::Gait,
    sim: SimConfig,
    reward: RewardConfig,
    settings: &DdpSettings,
    prior: Option<PolicyPrior>,
    report: impl FnMut(&crate::ddp::Iteration),
) -> Result<Optimized> {
    anyhow::ensure!(
        settings.base == BaseLaw::Demonstrator,
        "adaptive guiding needs DDP's offsets on SIMBICON itself (ddp.base = \"demonstrator\")"
    );
    anyhow::ensure!(
        dist.demonstrator == Some(gait),
        "the distribution to adapt was not made on top of this SIMBICON gait"
    );
    let horizon = dist.horizon();
    let mut problem =
        BipedProblem::new(terrain.clone(), sim, reward, horizon).with_settings(settings);
    problem.demonstration(Simbicon::new(gait, terrain.clone()))?;
    problem.prior = prior;
    let states: Vec<Vector> = dist
        .states
        .iter()
        .map(|x| Vector::from_column_slice(x))
        .collect();
    let actions: Vec<Vector> = dist
        .actions
        .iter()
        .map(|u| Vector::from_column_slice(u))
        .collect();
    let gains: Vec<Matrix> = (0..horizon).map(|t| dist.gain(t)).collect();
    let zeros_k = vec![Vector::zeros(ACTION_DIM); horizon];
    let start = problem.rollout(&Feedback {
        states: &states,
        actions: &actions,
        k: &zeros_k,
        gains: &gains,
        alpha: 0.0,
    })?;
    let start_return = start.total_reward();
    let solution = crate::ddp::solve_from(&problem, start, gains, &settings.solver, report)?;
    let dist = problem.distribution(&solution, settings.temperature)?;
    Ok(Optimized {
        dist,
        demo_return: start_return,
        history: solution.history,
        candidates: solution.candidates,
    })
}

/// A terrain's distribution from the cache in `cache_dir` when it holds one for these
/// exact inputs, else from [`optimize`] (then cached); while another process computes
/// it, this one waits and reads it. Returns the distribution, the demonstration's return
/// when DDP ran, and whether it came from the cache.
pub fn cached_distribution(
    terrain: &Arc<Terrain>,
    gait: crate::simbicon::Gait,
    sim: SimConfig,
    rollout: &RolloutConfig,
    settings: &DdpSettings,
    cache_dir: &std::path::Path,
    report: impl FnMut(&crate::ddp::Iteration),
) -> Result<(crate::ddp::LinearGaussian, Option<f64>, bool)> {
    let key = cache_key(terrain, gait, sim, rollout, settings);
    let mut demo_return = None;
    let (dist, cached) = crate::ddp::cache::get_or_compute(cache_dir, &terrain.name, &key, || {
        demonstration_ddp(
            terrain,
            gait,
            sim,
            rollout,
            settings,
            report,
            &mut demo_return,
        )
    })?;
    Ok((dist, demo_return, cached))
}

/// [`cached_distribution`], or none at once while another process computes it (so a
/// caller can do another terrain first).
pub fn cached_distribution_unless_busy(
    terrain: &Arc<Terrain>,
    gait: crate::simbicon::Gait,
    sim: SimConfig,
    rollout: &RolloutConfig,
    settings: &DdpSettings,
    cache_dir: &std::path::Path,
    report: impl FnMut(&crate::ddp::Iteration),
) -> Result<Option<(crate::ddp::LinearGaussian, Option<f64>, bool)>> {
    let key = cache_key(terrain, gait, sim, rollout, settings);
    let mut demo_return = None;
    let got = crate::ddp::cache::get_unless_busy(cache_dir, &terrain.name, &key, || {
        demonstration_ddp(
            terrain,
            gait,
            sim,
            rollout,
            settings,
            report,
            &mut demo_return,
        )
    })?;
    Ok(got.map(|(dist, cached)| (dist, demo_return, cached)))
}

/// [`optimize`] on the demonstration, for the cache: its distribution, with the
/// demonstration's return noted in `demo_return`.
fn demonstration_ddp(
    terrain: &Arc<Terrain>,
    gait: crate::simbicon::Gait,
    sim: SimConfig,
    rollout: &RolloutConfig,
    settings: &DdpSettings,
    report: impl FnMut(&crate::ddp::Iteration),
    demo_return: &mut Option<f64>,
) -> Result<crate::ddp::LinearGaussian> {
    let result = optimize(
        terrain,
        gait,
        sim,
        rollout.reward,
        rollout.steps,
        settings,
        report,
    )?;
    *demo_return = Some(result.demo_return);
    Ok(result.dist)
}

/// What a cached distribution is keyed by: everything that determines it.
fn cache_key<'a>(
    terrain: &'a Terrain,
    gait: crate::simbicon::Gait,
    sim: SimConfig,
    rollout: &'a RolloutConfig,
    settings: &'a DdpSettings,
) -> impl Serialize + 'a {
    (
        ALGORITHM_VERSION,
        terrain,
        gait,
        sim,
        rollout.reward,
        rollout.steps,
        settings,
    )
}

/// Draws guiding samples from a distribution under motor noise, in parallel; sample
/// `k` is trial `k` of `stream` (its motor noise and the distribution's draws).
pub fn guiding_samples(
    dist: &crate::ddp::LinearGaussian,
    terrain: &Arc<Terrain>,
    sim: &SimConfig,
    rollout: &RolloutConfig,
    count: usize,
    stream: u64,
) -> Result<Vec<crate::rollout::Trajectory>> {
    (0..count)
        .into_par_iter()
        .map(|k| {
            let seed = seeds::trial(stream, &terrain.name, k);
            let mut controller = crate::ddp::LinearGaussianController::new(
                dist,
                terrain,
                true,
                seeds::controller(seed),
            );
            crate::rollout::run_trial(terrain, sim, &mut controller, rollout, seed)
        })
        .collect()
}

/// [`guiding_samples`] through the samples' cache beside the distributions' in
/// `ddp_cache`: keyed by the distribution itself and everything else the draw depends
/// on, so a run with another network but the same seed reads back the very samples it
/// would draw. Returns them and whether they came from the cache.
#[allow(clippy::too_many_arguments)]
pub fn cached_guiding_samples(
    dist: &crate::ddp::LinearGaussian,
    terrain: &Arc<Terrain>,
    sim: &SimConfig,
    rollout: &RolloutConfig,
    count: usize,
    stream: u64,
    ddp_cache: &std::path::Path,
) -> Result<(Vec<crate::rollout::Trajectory>, bool)> {
    let key = (
        ALGORITHM_VERSION,
        dist,
        &**terrain,
        sim,
        rollout,
        count,
        stream,
    );
    crate::ddp::sample_cache::get_or_draw(
        &crate::ddp::sample_cache::dir(ddp_cache),
        &terrain.name,
        &key,
        || guiding_samples(dist, terrain, sim, rollout, count, stream),
    )
}

/// How far the distribution's expected trajectory is from what `policy` would do
/// along it: the mean `|u_t − μ(x_t)|`, N·m per joint and step.
pub fn policy_distance(
    dist: &crate::ddp::LinearGaussian,
    terrain: &Arc<Terrain>,
    sim: &SimConfig,
    rollout: &RolloutConfig,
    policy: &dyn ActionPrior,
) -> Result<f64> {
    let mean = mean_trajectory(dist, terrain, sim, rollout)?;
    let mut memory = policy.initial_memory();
    let sum: f64 = mean
        .features
        .iter()
        .zip(&mean.actions)
        .map(|(f, u)| {
            let mu = policy.mean(f, &mut memory);
            (0..ACTION_DIM).map(|k| (u[k] - mu[k]).abs()).sum::<f64>()
        })
        .sum();
    Ok(sum / (mean.actions.len() * ACTION_DIM).max(1) as f64)
}

/// The distribution's mean played without any noise: its expected trajectory.
pub fn mean_trajectory(
    dist: &crate::ddp::LinearGaussian,
    terrain: &Arc<Terrain>,
    sim: &SimConfig,
    rollout: &RolloutConfig,
) -> Result<crate::rollout::Trajectory> {
    let quiet = SimConfig {
        motor_noise: 0.0,
        ..*sim
    };
    let mut controller = crate::ddp::LinearGaussianController::new(dist, terrain, false, 0);
    crate::rollout::run_trial(terrain, &quiet, &mut controller, rollout, 0)
}
