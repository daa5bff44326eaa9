//! `bench reward`: the reward breakdown ([`crate::breakdown`]) of a controller's trials
//! under the paper's protocol (noisy trials per terrain, the evaluation's seeds): the
//! cost per step of each term, before and after the first failure, the return per trial
//! by how the trials ended, and the fall rates at which walking stops paying.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};

use crate::biped::Action;
use crate::breakdown::{Breakdown, Group, break_even_fall_rate, standing_still};
use crate::evaluation::{check_trials, evaluate};
use crate::policy::{InferencePolicy, Policy, PolicyController};
use crate::rollout::{Controller, Observation, RolloutConfig};
use crate::simbicon::{Gait, Simbicon};
use crate::simulator::SimConfig;
use crate::task::RewardConfig;
use crate::terrain::Terrain;

/// Whose trials to break down.
#[derive(Debug, Clone)]
pub enum Subject {
    /// The demonstrator.
    Simbicon,
    /// No torque at all: the body falls and lies limp.
    Limp,
    /// A trained network (a checkpoint with its `policy.json`).
    Checkpoint(PathBuf),
}

impl Subject {
    /// `simbicon`, `limp`, or a checkpoint's path.
    pub fn parse(s: &str) -> Subject {
        match s {
            "simbicon" => Subject::Simbicon,
            "limp" => Subject::Limp,
            path => Subject::Checkpoint(PathBuf::from(path)),
        }
    }

    fn name(&self) -> String {
        match self {
            Subject::Simbicon => "simbicon".into(),
            Subject::Limp => "limp".into(),
            Subject::Checkpoint(p) => p.display().to_string(),
        }
    }
}

enum Any<'a> {
    Simbicon(Box<Simbicon>),
    Limp,
    Policy(PolicyController<'a>),
}

impl Controller for Any<'_> {
    fn reset(&mut self) {
        match self {
            Any::Simbicon(c) => c.reset(),
            Any::Limp => {}
            Any::Policy(c) => c.reset(),
        }
    }

    fn act(&mut self, obs: &Observation) -> Action {
        match self {
            Any::Simbicon(c) => c.act(obs),
            Any::Limp => crate::task::ZERO_ACTION,
            Any::Policy(c) => c.act(obs),
        }
    }
}

/// The trials of `subject` on every terrain, in `evaluate`'s order.
fn trials_of(
    subject: &Subject,
    terrains: &[Arc<Terrain>],
    trials: usize,
    rollout: &RolloutConfig,
    seed: u64,
) -> Result<Vec<crate::rollout::Trajectory>> {
    let gait = Gait::committed()?;
    let device = crate::backend::Backend::DEFAULT.device()?;
    let inference = match subject {
        Subject::Checkpoint(path) => {
            let policy = Policy::load(path, &device)
                .with_context(|| format!("cannot load the policy {}", path.display()))?;
            crate::backend::flush_denormals_everywhere();
            Some(InferencePolicy::new(&policy))
        }
        _ => None,
    };
    let (_, trajectories) = evaluate(
        terrains,
        |t| match (subject, &inference) {
            (Subject::Simbicon, _) => Any::Simbicon(Box::new(Simbicon::new(gait, t.clone()))),
            (Subject::Limp, _) => Any::Limp,
            (Subject::Checkpoint(_), Some(p)) => Any::Policy(PolicyController::new(p, false, 0)),
            (Subject::Checkpoint(_), None) => unreachable!("loaded above"),
        },
        trials,
        &SimConfig::default(),
        rollout,
        seed,
    )?;
    Ok(trajectories)
}

/// Runs the breakdown and prints its table and, last, its JSON; with `against`, also
/// the break-even fall rate against that controller's mean return on the same trials.
pub fn reward(
    subject: &Subject,
    against: Option<&Subject>,
    terrains: &[Arc<Terrain>],
    trials: usize,
    reward: RewardConfig,
    seed: u64,
) -> Result<()> {
    check_trials(trials)?;
    reward.validate()?;
    let sim = SimConfig::default();
    let rollout = RolloutConfig {
        reward,
        ..RolloutConfig::default()
    };
    let trajectories = trials_of(subject, terrains, trials, &rollout, seed)?;
    let terrain_of: Vec<usize> = (0..trajectories.len()).map(|k| k / trials).collect();
    let b = Breakdown::new(&reward, &trajectories, terrains, &terrain_of);
    let other = match against {
        Some(s) => {
            let t = trials_of(s, terrains, trials, &rollout, seed)?;
            Some((
                s.name(),
                t.iter().map(|x| x.total_reward()).sum::<f64>() / t.len() as f64,
            ))
        }
        None => None,
    };
    let standing: Vec<f64> = terrains
        .iter()
        .map(|t| standing_still(&reward, t, rollout.steps, sim.control_dt).1)
        .collect();
    let standing_return = standing.iter().sum::<f64>() / standing.len() as f64;
    let (standing_terms, _) = standing_still(&reward, &terrains[0], rollout.steps, sim.control_dt);
    print!(
        "{}",
        table(&subject.name(), &b, standing_terms, standing_return)
    );
    let walked = b.walked.mean_return();
    let failed = b.failed_mean_return();
    let stopped = b.stopped.mean_return();
    let against = |reference: Option<f64>| match (walked, failed, reference) {
        (Some(w), Some(f), Some(r)) => break_even_fall_rate(w, f, r),
        (Some(w), None, Some(r)) => Some(if w >= r { 1.0 } else { 0.0 }),
        _ => None,
    };
    let vs_standing = against(Some(standing_return));
    let vs_stopped = against(stopped);
    let vs_other = against(other.as_ref().map(|o| o.1));
    let say = |p: Option<f64>| p.map_or("n/a".to_string(), |p| format!("{:.1}%", 100.0 * p));
    println!(
        "break-even fall rate: against standing still {}, against its own stopped trials {}",
        say(vs_standing),
        say(vs_stopped)
    );
    if let Some((name, r)) = &other {
        println!(
            "against {name} (mean return {r:.0} on the same trials): {}",
            say(vs_other)
        );
    }
    let group = |g: &Group| {
        serde_json::json!({
            "trials": g.trials,
            "mean_return": g.mean_return(),
            "per_step_before_failure": {
                "steps": g.before.steps,
                "torque": per_step(g.before.torque, g.before.steps),
                "speed": per_step(g.before.speed, g.before.steps),
                "height": per_step(g.before.height, g.before.steps),
            },
            "per_step_after_failure": {
                "steps": g.after.steps,
                "torque": per_step(g.after.torque, g.after.steps),
                "speed": per_step(g.after.speed, g.after.steps),
                "height": per_step(g.after.height, g.after.steps),
            },
            "absorbed_steps": g.absorbed_steps,
        })
    };
    println!(
        "{}",
        serde_json::json!({
            "bench": "reward",
            "subject": subject.name(),
            "return": reward.name(),
            "reward": reward,
            "terrains": terrains.iter().map(|t| t.name.clone()).collect::<Vec<_>>(),
            "trials_per_terrain": trials,
            "seed": seed,
            "walked": group(&b.walked),
            "fell": group(&b.fell),
            "stopped": group(&b.stopped),
            "all": group(&b.all()),
            "standing_still": {
                "per_step": {
                    "torque": standing_terms.torque,
                    "speed": standing_terms.speed,
                    "height": standing_terms.height,
                },
                "mean_return": standing_return,
            },
            "break_even_fall_rate": {
                "against_standing": vs_standing,
                "against_own_stopped": vs_stopped,
                "against": other.as_ref().map(|o| serde_json::json!({
                    "controller": o.0,
                    "mean_return": o.1,
                    "fall_rate": vs_other,
                })),
            },
        })
    );
    Ok(())
}

fn per_step(sum: f64, steps: usize) -> Option<f64> {
    (steps > 0).then(|| sum / steps as f64)
}

/// The breakdown as a markdown table: one row per ending, costs per step.
fn table(
    subject: &str,
    b: &Breakdown,
    standing: crate::task::RewardTerms,
    standing_return: f64,
) -> String {
    let mut out = format!(
        "reward breakdown of {subject} under the {} return: cost per step by term (torque / speed / height), before and after the first failure\n\n",
        b.reward.name()
    );
    out.push_str("| trials | n | steps before | torque | speed | height | per step | steps after | own cost per step after | return per trial |\n");
    out.push_str("|---|---|---|---|---|---|---|---|---|---|\n");
    let cell = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.2}"));
    let all = b.all();
    for (name, g) in [
        ("walked", &b.walked),
        ("fell", &b.fell),
        ("stopped", &b.stopped),
        ("all", &all),
    ] {
        out.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            g.trials,
            g.before.steps,
            cell(per_step(g.before.torque, g.before.steps)),
            cell(per_step(g.before.speed, g.before.steps)),
            cell(per_step(g.before.height, g.before.steps)),
            cell(per_step(g.before.cost(), g.before.steps)),
            g.after.steps,
            cell(per_step(g.after.cost(), g.after.steps)),
            g.mean_return()
                .map_or("–".to_string(), |v| format!("{v:.0}")),
        ));
    }
    out.push_str(&format!(
        "| standing still (at rest, no torque) | – | – | {:.2} | {:.2} | {:.2} | {:.2} | – | – | {:.0} |\n",
        standing.torque,
        standing.speed,
        standing.height,
        standing.cost(),
        standing_return
    ));
    out
}
