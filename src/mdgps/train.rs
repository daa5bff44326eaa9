//! Mirror-descent GPS end to end (`gps.algorithm = "mdgps"`), from the same θ⁰ as
//! importance-sampled GPS: the guiding samples and the supervised initialization are
//! [`crate::gps::train::start`]'s, so a pair of runs that differ only in the algorithm
//! starts from one network. Then `gps.iterations` times:
//!
//! 1. the iteration ([`super::iteration`]): on every training terrain `mdgps.samples`
//!    noisy trials of θ, the local models fitted to those that walked, the C-step at the
//!    bound ε; then the S-step, θ regressed onto every terrain's controller;
//! 2. the guard (`mdgps.guard`): if θ's own samples walked less than the last accepted
//!    policy's, by more than two standard errors of the difference, the step that made θ
//!    is undone (and this one with it), θ goes back to the accepted policy and ε halves;
//!    else θ is accepted with its samples' success. Then the check (`mdgps.verify`):
//!    the new θ drawn on the noise of the iteration's samples on every training terrain
//!    ([`super::verdict`]); unless it walks as often and gains more than a standard
//!    error of the paired difference, θ stays the policy before the step, and ε halves
//!    where it walked less or gained nothing;
//! 3. θ, evaluated on the training, validation and test terrains, and committed.
//!
//! θ after the last iteration is the result. Every iteration draws its samples from the
//! run's seed and its own number, and ends in one commit of the run state, so a run
//! killed at any instant resumes to the uninterrupted run's result.
//!
//! Logged per iteration, besides `eval/*_success`: `mdgps/on_policy_success` (θ's
//! samples before the step), the C-step's `mdgps/kl`, `mdgps/eta` and
//! `mdgps/predicted_gain` (means over the terrains that stepped) and
//! `mdgps/terrains_stepped`, per terrain `mdgps/kl/<terrain>` and
//! `mdgps/walked/<terrain>`, `mdgps/epsilon` (after the guard), `mdgps/undone`, the
//! S-step's `mdgps/s_step_initial_loss` and `mdgps/s_step_final_loss`,
//! `mdgps/simulator_steps`, `time/iteration_seconds` and `time/eval_seconds`; with
//! `mdgps.step_rule`, each terrain's bound multiplier `mdgps/multiplier/<terrain>`; with
//! `mdgps.verify`, the check's `mdgps/check_gain`, `mdgps/check_standard_error`,
//! `mdgps/check_walked` and `mdgps/rejected`.
//!
//! With `mdgps.step_rule` each terrain's bound is ε times a multiplier that follows
//! its last step's predicted gain against the actual one, the change in its walking
//! samples' mean return (the C-step's expected costs are expansions whose constants
//! differ from one iteration's samples to the next, so they cannot say it). With
//! `mdgps.memory_in_state` a recurrent network's memory joins the biped's state in the
//! C-step ([`iteration::planned_states`]).

use std::time::Instant;

use anyhow::Result;

use super::iteration::{self, Check, IterationLog, Settings};
use super::verdict::Verdict;
use crate::gps::config::TrainConfig;
use crate::gps::logger::Metrics;
use crate::gps::run_state::{Accepted, MdgpsState, TerrainStepRule, checkpoint_name};
use crate::gps::train::{LastEvaluation, Run, Summary, TrainOptions, start};
use crate::policy::Policy;

/// Runs mirror-descent GPS as `config` says (or resumes the interrupted run in its
/// directory) and evaluates the result.
pub fn train(config: TrainConfig, options: &TrainOptions) -> Result<Summary> {
    let mut run = start(config, options)?;
    let config = run.setup.config.clone();
    let mut state = run.state.mdgps.clone().unwrap_or_else(|| MdgpsState {
        epsilon: config.mdgps.epsilon,
        accepted: None,
        on_policy_samples: 0,
        policies: Vec::new(),
        steps: Vec::new(),
    });
    with_sampling_noise(&mut run.best, config.mdgps.policy_std);
    let mut last_evaluation = LastEvaluation::default();
    for k in run.state.completed + 1..=config.gps.iterations {
        // 1. The iteration: θ's samples, the local models, the C-step, the S-step.
        let t0 = Instant::now();
        let mut theta = run.best.clone();
        let step = settings(&config, &state, run.setup.train.len());
        let log = iteration::iteration(
            &mut theta,
            &run.setup.train,
            (&run.setup.sim, &cost_rollout(&config)),
            &step,
            (config.seed, k),
        )?;
        state.on_policy_samples += run.setup.train.len() * config.mdgps.samples;
        // 2. The guard, the check and the step rule.
        let undone = guard(&run, &mut state, &mut theta, &log)?;
        let check = if config.mdgps.verify && !undone {
            Some(verify(&run, &mut state, &mut theta, &log, k)?)
        } else {
            None
        };
        let rejected = check.as_ref().is_some_and(|c| c.verdict != Verdict::Better);
        if config.mdgps.step_rule {
            adapt(&mut state.steps, &log.terrains, undone || rejected);
        }
        let iteration_seconds = t0.elapsed().as_secs_f64();
        // 3. θ, saved (unless it is a policy saved before), evaluated and committed.
        let name = if rejected {
            run.state.best_checkpoint.clone()
        } else {
            save(&mut run, &state, &theta, undone, k)?
        };
        let t0 = Instant::now();
        let eval = last_evaluation.of(&run.setup, &name, &theta)?;
        let seconds = [iteration_seconds, t0.elapsed().as_secs_f64()];
        announce(
            k,
            (&log, check.as_ref()),
            undone,
            (run.state.best_iteration, state.epsilon),
            &eval,
        );
        let record = metrics(
            k,
            (&log, &step, check.as_ref()),
            &state,
            undone,
            &eval,
            seconds,
        );
        state.policies.push(name.clone());
        run.state.best_checkpoint = name;
        run.state.mdgps = Some(state.clone());
        run.best = theta;
        run.commit_step(k, record)?;
    }
    run.conclude(last_evaluation)
}

/// θ's checkpoint after iteration `k`: a new one, or with an undone step the accepted
/// policy's; θ*'s iteration follows.
fn save(
    run: &mut Run,
    state: &MdgpsState,
    theta: &Policy,
    undone: bool,
    k: usize,
) -> Result<String> {
    if undone {
        let accepted = state
            .accepted
            .as_ref()
            .expect("undone against an accepted policy");
        run.state.best_iteration = accepted.iteration;
        return Ok(accepted.checkpoint.clone());
    }
    let name = checkpoint_name(k);
    theta.save_weights(&run.dir.checkpoint(&name))?;
    run.state.best_iteration = k;
    Ok(name)
}

/// Step 2's check (`mdgps.verify`): θ, the S-step's policy, drawn on the noise of
/// iteration `k`'s samples of the policy before it. Unless it is shown better, θ goes
/// back to that policy, and where it walked less or gained nothing ε halves.
fn verify(
    run: &Run,
    state: &mut MdgpsState,
    theta: &mut Policy,
    log: &IterationLog,
    k: usize,
) -> Result<Check> {
    let config = &run.setup.config;
    let check = iteration::check(
        theta,
        &run.setup.train,
        (&run.setup.sim, &cost_rollout(config)),
        (config.mdgps.samples, &log.scores),
        (config.seed, k),
    )?;
    state.on_policy_samples += run.setup.train.len() * config.mdgps.samples;
    if check.verdict != Verdict::Better {
        *theta = run.best.clone();
    }
    if check.verdict == Verdict::Worse {
        state.epsilon /= 2.0;
    }
    Ok(check)
}

/// Iteration `k`'s line.
fn announce(
    k: usize,
    (log, check): (&IterationLog, Option<&Check>),
    undone: bool,
    (theta_iteration, epsilon): (usize, f64),
    eval: &crate::gps::setup::Evaluations,
) {
    let undone = if undone {
        format!(": the step is undone, θ is iteration {theta_iteration}'s, ε = {epsilon:.3e}")
    } else {
        String::new()
    };
    let checked = check.map_or(String::new(), |c| {
        format!(
            "; the step's samples walked {:.2}, gain {:.1} ± {:.1}: {:?}",
            c.walked, c.gain.0, c.gain.1, c.verdict
        )
    });
    crate::say!(
        "iteration {k:>3}: θ's samples walked {:.2}{undone}{checked}; θ walks train {:.2} val {:.2} test {:.2}",
        log.on_policy_success,
        eval.train.success_rate,
        eval.val.success_rate,
        eval.test.success_rate
    );
}

/// The iteration's settings at the bound and, with the step rule, the multipliers that
/// `state` holds for the run's `terrains` training terrains.
fn settings(config: &TrainConfig, state: &MdgpsState, terrains: usize) -> Settings {
    let m = &config.mdgps;
    Settings {
        samples: m.samples,
        strength: m.strength,
        epsilon: state.epsilon,
        policy_std: m.policy_std,
        s_step: m.s_step,
        target: m.target,
        multipliers: match (m.step_rule, state.steps.is_empty()) {
            (false, _) => Vec::new(),
            (true, true) => vec![1.0; terrains],
            (true, false) => state.steps.iter().map(|r| r.multiplier).collect(),
        },
        memory_in_state: m.memory_in_state,
    }
}

/// The step rule after an iteration: each terrain's multiplier follows its last step's
/// predicted gain against the gain shown, the change in its walking samples' mean return
/// from the iteration before to this one, whose samples are that step's policy's. An
/// undone step's prediction is dropped: the next samples are the accepted policy's.
fn adapt(rules: &mut Vec<TerrainStepRule>, steps: &[iteration::TerrainStep], undone: bool) {
    if rules.is_empty() {
        let start = TerrainStepRule {
            multiplier: 1.0,
            predicted_gain: None,
            walked_return: None,
        };
        *rules = vec![start; steps.len()];
    }
    let rule = super::c_step::StepRule::default();
    for (r, s) in rules.iter_mut().zip(steps) {
        if let (Some(predicted), Some(before), Some(now)) =
            (r.predicted_gain, r.walked_return, s.walked_return)
            && predicted > 0.0
        {
            r.multiplier = rule.next(r.multiplier, predicted, now - before);
        }
        r.predicted_gain = if undone { None } else { s.predicted_gain };
        r.walked_return = s.walked_return;
    }
}

/// The rollouts the iteration samples with, their return's torque weight the C-step's
/// (`mdgps.cost_torque_weight`); the samples' motion and success do not depend on it.
fn cost_rollout(config: &TrainConfig) -> crate::rollout::RolloutConfig {
    let mut reward = config.reward;
    reward.torque_weight = config.mdgps.cost_torque_weight;
    crate::rollout::RolloutConfig {
        steps: config.steps,
        reward,
        ..crate::rollout::RolloutConfig::default()
    }
}

/// The policy's torque noise set to the samples' (the supervised fit's is its
/// imitation residual, tens of N·m); evaluation runs the mean, which it leaves alone.
fn with_sampling_noise(policy: &mut Policy, std: f64) {
    let device = policy.net.log_std.val().device();
    policy.set_torque_std(std, &device);
}

/// Step 2: this iteration's samples are the previous step's policy's. If they walked less
/// than the accepted policy's beyond the two draws' noise, θ goes back to the accepted
/// policy and ε halves (returns true); else that policy is accepted with its success.
fn guard(
    run: &Run,
    state: &mut MdgpsState,
    theta: &mut Policy,
    log: &IterationLog,
) -> Result<bool> {
    let config = &run.setup.config;
    if !config.mdgps.guard {
        return Ok(false);
    }
    let n = run.setup.train.len() * config.mdgps.samples;
    if let Some(accepted) = &state.accepted
        && walks_less(log.on_policy_success, accepted.walked, n)
    {
        *theta = run
            .dir
            .load_policy(&accepted.checkpoint, &run.setup.device)?;
        with_sampling_noise(theta, config.mdgps.policy_std);
        state.epsilon /= 2.0;
        return Ok(true);
    }
    state.accepted = Some(Accepted {
        checkpoint: run.state.best_checkpoint.clone(),
        iteration: run.state.best_iteration,
        walked: log.on_policy_success,
    });
    Ok(false)
}

/// The guard's test: a share `walked` of `n` samples is below the accepted policy's
/// share `accepted` of as many by more than two standard errors of the difference.
pub fn walks_less(walked: f64, accepted: f64, n: usize) -> bool {
    walked < accepted - 2.0 * (2.0 * accepted * (1.0 - accepted) / n as f64).sqrt()
}

/// Iteration `k`'s numbers: the iteration's and its settings', the guard's, θ's
/// evaluation and the seconds of the iteration and of the evaluation.
fn metrics(
    k: usize,
    (log, step, check): (&IterationLog, &Settings, Option<&Check>),
    state: &MdgpsState,
    undone: bool,
    eval: &crate::gps::setup::Evaluations,
    [iteration_seconds, eval_seconds]: [f64; 2],
) -> Metrics {
    let stepped: Vec<&iteration::TerrainStep> =
        log.terrains.iter().filter(|t| t.kl.is_some()).collect();
    let mut record = Metrics::new(
        k,
        &[
            ("mdgps/on_policy_success", log.on_policy_success),
            ("mdgps/terrains_stepped", stepped.len() as f64),
            ("mdgps/epsilon", state.epsilon),
            ("mdgps/undone", f64::from(u8::from(undone))),
            (
                "mdgps/simulator_steps",
                (log.simulator_steps + check.map_or(0, |c| c.simulator_steps)) as f64,
            ),
        ],
    );
    if let Some(c) = check {
        record.values.extend([
            ("mdgps/check_gain".to_string(), c.gain.0),
            ("mdgps/check_standard_error".to_string(), c.gain.1),
            ("mdgps/check_walked".to_string(), c.walked),
            (
                "mdgps/rejected".to_string(),
                f64::from(u8::from(c.verdict != Verdict::Better)),
            ),
        ]);
    }
    // Where no terrain stepped, the C-step's and S-step's numbers do not exist.
    if !stepped.is_empty() {
        let mean = |f: fn(&iteration::TerrainStep) -> Option<f64>| {
            stepped.iter().filter_map(|t| f(t)).sum::<f64>() / stepped.len() as f64
        };
        record.values.extend([
            ("mdgps/kl".to_string(), mean(|t| t.kl)),
            ("mdgps/eta".to_string(), mean(|t| t.eta)),
            (
                "mdgps/predicted_gain".to_string(),
                mean(|t| t.predicted_gain),
            ),
            (
                "mdgps/s_step_initial_loss".to_string(),
                log.s_step_initial_loss,
            ),
            ("mdgps/s_step_final_loss".to_string(), log.s_step_final_loss),
        ]);
        let errors: Vec<f64> = stepped.iter().filter_map(|t| t.dynamics_error).collect();
        if !errors.is_empty() {
            record.values.insert(
                "mdgps/dynamics_error".to_string(),
                errors.iter().sum::<f64>() / errors.len() as f64,
            );
        }
    }
    for t in &log.terrains {
        record
            .values
            .insert(format!("mdgps/walked/{}", t.terrain), t.walked as f64);
        if let Some(kl) = t.kl {
            record.values.insert(format!("mdgps/kl/{}", t.terrain), kl);
        }
    }
    for (t, m) in log.terrains.iter().zip(&step.multipliers) {
        record
            .values
            .insert(format!("mdgps/multiplier/{}", t.terrain), *m);
    }
    record.values.extend([
        ("eval/train_success".to_string(), eval.train.success_rate),
        ("eval/val_success".to_string(), eval.val.success_rate),
        ("eval/test_success".to_string(), eval.test.success_rate),
        ("time/iteration_seconds".to_string(), iteration_seconds),
        ("time/eval_seconds".to_string(), eval_seconds),
    ]);
    record
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(predicted: Option<f64>, walked_return: Option<f64>) -> iteration::TerrainStep {
        iteration::TerrainStep {
            terrain: "t".into(),
            walked: 5,
            eta: None,
            kl: None,
            predicted_gain: predicted,
            walked_return,
            dynamics_error: None,
        }
    }

    #[test]
    fn the_step_rule_follows_each_terrains_predicted_and_actual_gain() {
        let mut rules = Vec::new();
        // The first iteration only records what its step predicts and its samples return.
        adapt(
            &mut rules,
            &[
                step(Some(100.0), Some(-5000.0)),
                step(Some(100.0), Some(-4000.0)),
            ],
            false,
        );
        assert_eq!(
            rules.iter().map(|r| r.multiplier).collect::<Vec<_>>(),
            [1.0, 1.0]
        );
        // The next samples show the first terrain's step delivered three quarters of its
        // prediction (the multiplier doubles: 100 / (2 · 25)) and the second's lost 100
        // (it halves, to the bound).
        adapt(
            &mut rules,
            &[
                step(Some(50.0), Some(-4925.0)),
                step(Some(80.0), Some(-4100.0)),
            ],
            false,
        );
        assert!((rules[0].multiplier - 2.0).abs() < 1e-12, "{rules:?}");
        assert_eq!(rules[1].multiplier, 0.5, "{rules:?}");
        // Then the first terrain's step delivers nothing (halved), and that iteration is
        // undone: its own prediction is not judged by the accepted policy's samples.
        adapt(
            &mut rules,
            &[step(Some(40.0), Some(-4925.0)), step(None, None)],
            true,
        );
        assert!((rules[0].multiplier - 1.0).abs() < 1e-12, "{rules:?}");
        adapt(
            &mut rules,
            &[step(None, Some(-9000.0)), step(None, None)],
            false,
        );
        assert!((rules[0].multiplier - 1.0).abs() < 1e-12, "{rules:?}");
        assert_eq!(rules[1].multiplier, 0.5);
    }

    #[test]
    fn the_guard_fires_beyond_two_standard_errors_of_the_difference() {
        // 200 samples at 0.75: the difference's standard error is √(2·0.75·0.25/200)
        // = 0.0433, so the bound is 0.75 − 0.0866 = 0.6634.
        assert!(!walks_less(0.67, 0.75, 200));
        assert!(walks_less(0.66, 0.75, 200));
        // Fewer samples, a wider band.
        assert!(!walks_less(0.60, 0.75, 20));
        // A policy that walked every sample: any fall is beyond its (zero) noise.
        assert!(walks_less(0.99, 1.0, 200) && !walks_less(1.0, 1.0, 200));
    }
}
