//! `bench mdgps`: the parts of one mirror-descent GPS C-step on a policy's own samples on
//! one terrain, measured: how well the fitted dynamics predict held-out samples, what
//! the policy's linearization leaves unexplained, and what the KL-bounded controller is
//! predicted to gain at each bound, with its η and the dual's tries.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use nalgebra::DMatrix;

use crate::biped::ACTION_DIM;

use crate::mdgps::iteration::{LocalModel, fit_dynamics, relative_error, vectors};
use crate::policy::{InferencePolicy, Policy, PolicyController};
use crate::rollout::{RolloutConfig, Trajectory, run_trial};
use crate::seeds::{self, Purpose};
use crate::simulator::SimConfig;

/// What to measure.
pub struct Settings<'a> {
    pub checkpoint: &'a Path,
    pub terrain: &'a str,
    /// Samples the fits use, and held-out samples the dynamics are judged on.
    pub samples: usize,
    pub held_out: usize,
    /// The normal-inverse-Wishart prior's strength, in samples.
    pub strength: f64,
    /// The on-policy samples' action noise, N·m.
    pub policy_std: f64,
    /// Mean KL bounds per step to solve the C-step at.
    pub epsilons: &'a [f64],
    pub steps: usize,
    pub reward: crate::task::RewardConfig,
}

pub fn mdgps(settings: &Settings) -> Result<()> {
    ensure!(settings.samples >= 2, "--samples must be at least 2");
    let device = burn::tensor::Device::flex();
    let mut policy = Policy::load(settings.checkpoint, &device)?;
    policy.set_torque_std(settings.policy_std, &device);
    let inference = InferencePolicy::new(&policy);
    let terrain = Arc::new(crate::terrain::resolve(settings.terrain)?);
    let sim = SimConfig::default();
    settings.reward.validate()?;
    crate::rollout::check_steps(settings.steps).context("--steps")?;
    let rollout = RolloutConfig {
        steps: settings.steps,
        reward: settings.reward,
        ..RolloutConfig::default()
    };
    let t0 = Instant::now();
    let draw = |i: usize| {
        let seed = seeds::stream(0, Purpose::OnPolicySamples, i as u64);
        let mut controller = PolicyController::new(&inference, true, seed);
        run_trial(&terrain, &sim, &mut controller, &rollout, seed)
    };
    let trials: Vec<Trajectory> = (0..settings.samples + settings.held_out)
        .map(draw)
        .collect::<Result<_>>()?;
    let sample_seconds = t0.elapsed().as_secs_f64();
    let (fitted, held_out) = trials.split_at(settings.samples);
    // The fits need samples of one length: the walking ones, over the whole trial.
    let walked: Vec<&Trajectory> = fitted.iter().filter(|t| t.outcome.success).collect();
    ensure!(
        walked.len() >= 2,
        "only {} of {} samples walked: the fits need 2",
        walked.len(),
        fitted.len()
    );
    let steps = settings.steps;
    let t0 = Instant::now();
    let local = LocalModel::fit(
        &inference,
        &walked,
        (&rollout, &terrain),
        (settings.strength, settings.policy_std),
        false,
    )?;
    let fit_seconds = t0.elapsed().as_secs_f64();
    let held: Vec<&Trajectory> = held_out.iter().collect();
    let planned: Vec<_> = held.iter().map(|s| vectors(&s.states)).collect();
    let time_invariant = relative_error(
        &fit_dynamics(&walked, &local.planned, 1e9)?,
        &held,
        &planned,
        steps,
    );
    let errors = serde_json::json!({
        "prior_strength": settings.strength,
        "per_step": relative_error(&local.dynamics, &held, &planned, steps),
        "time_invariant": time_invariant,
    });
    let noise = DMatrix::identity(ACTION_DIM, ACTION_DIM) * settings.policy_std.powi(2);
    // What the linear law leaves of the network's mean, as an RMS in N·m.
    let unexplained = (local
        .prior
        .cov
        .iter()
        .map(|c| (c - &noise).trace())
        .sum::<f64>()
        / (local.prior.cov.len() * ACTION_DIM) as f64)
        .max(0.0)
        .sqrt();
    let before = local.expected_cost(&local.prior);
    let mut steps_out = Vec::new();
    for &epsilon in settings.epsilons {
        let t0 = Instant::now();
        let step = local.c_step(epsilon);
        let seconds = t0.elapsed().as_secs_f64();
        let row = match step {
            Ok((step, gain)) => {
                let x0 = &local.x0_mean;
                let shift = (0..steps)
                    .map(|t| (step.controller.mean(t, x0) - local.prior.mean(t, x0)).norm())
                    .sum::<f64>()
                    / steps as f64;
                serde_json::json!({
                    "epsilon": epsilon, "eta": step.eta, "kl": step.kl,
                    "converged": step.converged, "tries": step.tries,
                    "predicted_improvement": gain,
                    "mean_action_shift_at_x0_mean": shift, "seconds": seconds,
                })
            }
            Err(e) => {
                serde_json::json!({"epsilon": epsilon, "error": format!("{e:#}"), "seconds": seconds})
            }
        };
        println!("{row}");
        steps_out.push(row);
    }
    let summary = serde_json::json!({
        "checkpoint": settings.checkpoint.display().to_string(),
        "terrain": terrain.name,
        "samples": fitted.len(),
        "walked": walked.len(),
        "held_out": held_out.len(),
        "held_out_walked": held.iter().filter(|t| t.outcome.success).count(),
        "steps": steps,
        "dynamics_relative_error": errors,
        "linearization_unexplained_rms_nm": unexplained,
        "expected_cost_of_linearization_up_to_a_constant": before,
        "c_steps": steps_out,
        "seconds": {"samples": sample_seconds, "fits_and_cost": fit_seconds},
    });
    println!("{summary}");
    Ok(())
}

/// `bench mdgps-iterations`: a few on-policy MDGPS iterations from a checkpoint on the
/// first `terrains` training terrains, with the validation terrains' success (the
/// evaluation protocol, deterministic policy) after each: whether the step does work,
/// before it is wired into `train`.
pub struct IterationSettings<'a> {
    pub checkpoint: &'a Path,
    pub terrains: usize,
    pub iterations: usize,
    pub step: crate::mdgps::iteration::Settings,
    pub eval_trials: usize,
    pub reward: crate::task::RewardConfig,
    /// Undo a step whose policy's own samples walk less than the policy before it
    /// (beyond two standard errors of the difference), and halve ε.
    pub guard: bool,
}

pub fn iterations(settings: &IterationSettings) -> Result<()> {
    use crate::terrain::{self, TerrainSet};
    ensure!(
        (1..=terrain::SET_SIZE).contains(&settings.terrains),
        "--terrains must be 1 to {}",
        terrain::SET_SIZE
    );
    settings.reward.validate()?;
    let device = burn::tensor::Device::flex().autodiff();
    let mut policy = Policy::load(settings.checkpoint, &device)?;
    policy.set_torque_std(settings.step.policy_std, &device);
    let names: Vec<String> = (0..settings.terrains)
        .map(|i| format!("train-{i:02}"))
        .collect();
    let train = terrain::select(&names, &[], TerrainSet::Train)?;
    let val = terrain::select(&[], &[], TerrainSet::Val)?;
    let sim = SimConfig::default();
    let rollout = RolloutConfig {
        reward: settings.reward,
        ..RolloutConfig::default()
    };
    let validation = |policy: &Policy| -> Result<f64> {
        let inference = InferencePolicy::new(policy);
        let (report, _) = crate::evaluation::evaluate(
            &val,
            |_| PolicyController::new(&inference, false, 0),
            settings.eval_trials,
            &sim,
            &rollout,
            0,
        )?;
        Ok(report.success_rate)
    };
    let mut rows = vec![serde_json::json!({"iteration": 0, "val_success": validation(&policy)?})];
    println!("{}", rows[0]);
    let mut step = settings.step.clone();
    // With the guard: the last accepted policy and how its own samples walked.
    let mut accepted: Option<(crate::policy::PolicyNet, f64)> = None;
    for k in 1..=settings.iterations {
        let t0 = Instant::now();
        let before = policy.net.clone();
        let log = crate::mdgps::iteration::iteration(
            &mut policy,
            &train,
            (&sim, &rollout),
            &step,
            (0, k),
        )?;
        // This iteration's samples are the previous step's policy's: if it walks less
        // than the policy before it, beyond the two draws' noise, that step is undone
        // (and this one with it) and the bound halved.
        let mut guard = serde_json::Value::Null;
        if settings.guard {
            let n = settings.terrains * step.samples;
            match &accepted {
                Some((net, walked))
                    if crate::mdgps::train::walks_less(log.on_policy_success, *walked, n) =>
                {
                    policy.net = net.clone();
                    step.epsilon /= 2.0;
                    guard = serde_json::json!({"undone": true, "epsilon": step.epsilon});
                }
                _ => {
                    accepted = Some((before, log.on_policy_success));
                    guard = serde_json::json!({"undone": false, "epsilon": step.epsilon});
                }
            }
        }
        let seconds = t0.elapsed().as_secs_f64();
        let row = serde_json::json!({
            "iteration": k,
            "val_success": validation(&policy)?,
            "seconds": seconds,
            "guard": guard,
            "log": log,
        });
        println!("{row}");
        rows.push(row);
    }
    println!(
        "{}",
        serde_json::json!({
            "checkpoint": settings.checkpoint.display().to_string(),
            "terrains": settings.terrains,
            "samples": settings.step.samples,
            "epsilon": settings.step.epsilon,
            "strength": settings.step.strength,
            "s_step_iterations": settings.step.s_step.iterations,
            "target": settings.step.target,
            "guard": settings.guard,
            "return": settings.reward.name(),
            "iterations": rows,
        })
    );
    Ok(())
}
