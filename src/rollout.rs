//! The one rollout path every controller uses — SIMBICON, the DDP controller and each
//! network — and the trajectory it records.

use std::sync::Arc;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::biped::{Action, State};
use crate::simulator::{SimConfig, Simulator};
use crate::task::{self, Failure, Features, RewardConfig, SuccessCriterion};
use crate::terrain::Terrain;

/// What a controller sees at each control step.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Control step index, from 0.
    pub step: usize,
    /// Seconds since the start of the trial.
    pub time: f64,
    pub state: &'a State,
    pub features: &'a Features,
    /// Whether each foot (left, right) touched the ground during the previous step.
    pub foot_contact: [bool; 2],
}

/// Anything that turns observations into joint torques. Recurrent controllers keep
/// their hidden state inside and clear it in [`Controller::reset`].
pub trait Controller {
    /// Called once before the first step of every trial.
    fn reset(&mut self) {}
    /// The commanded torques for this step.
    fn act(&mut self, obs: &Observation) -> Action;
}

/// How long a rollout runs and what it scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RolloutConfig {
    /// Control steps per trial (the paper's 700).
    pub steps: usize,
    /// Stop at the first failure instead of simulating the remaining steps (the trial
    /// outcome is the same; samples for learning keep their full length).
    pub stop_at_failure: bool,
    pub reward: RewardConfig,
    pub success: SuccessCriterion,
}

impl Default for RolloutConfig {
    fn default() -> Self {
        Self {
            steps: 700,
            stop_at_failure: false,
            reward: RewardConfig::default(),
            success: SuccessCriterion::default(),
        }
    }
}

/// How a trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// No fall and steady progress for every step.
    pub success: bool,
    /// The first failure and the step it happened at.
    pub failure: Option<(Failure, usize)>,
    /// Horizontal distance the hip travelled, m.
    pub distance: f64,
    /// Average forward speed of the hip over the trial, m/s.
    pub mean_speed: f64,
}

/// A recorded trial: `states` has one more entry than the per-step vectors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub terrain: String,
    pub noise_seed: u64,
    pub control_dt: f64,
    pub states: Vec<State>,
    pub features: Vec<Features>,
    pub actions: Vec<Action>,
    pub rewards: Vec<f64>,
    pub foot_contacts: Vec<[bool; 2]>,
    pub outcome: Outcome,
}

impl Trajectory {
    /// Number of control steps recorded.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Sum of the rewards.
    pub fn total_reward(&self) -> f64 {
        self.rewards.iter().sum()
    }

    /// What the controller saw at step `t` (the rollout's own observation, rebuilt).
    pub fn observation(&self, t: usize) -> Observation<'_> {
        Observation {
            step: t,
            time: t as f64 * self.control_dt,
            state: &self.states[t],
            features: &self.features[t],
            foot_contact: self.foot_contacts[t],
        }
    }
}

/// The most control steps a trial may have: 100 000 steps are 1000 s, far past the end
/// of any terrain (a 700-step trial covers about 8.5 m of the 16).
pub const MAX_STEPS: usize = 100_000;

/// A trial's length checked before any work: at least one step (a trial of none would
/// count as a success) and at most [`MAX_STEPS`].
pub fn check_steps(steps: usize) -> Result<()> {
    anyhow::ensure!(
        (1..=MAX_STEPS).contains(&steps),
        "a trial needs between 1 and {MAX_STEPS} control steps, got {steps}"
    );
    Ok(())
}

/// Runs `controller` on `sim` from its current state for `config.steps` steps.
pub fn rollout(
    sim: &mut Simulator,
    controller: &mut dyn Controller,
    config: &RolloutConfig,
) -> Result<Trajectory> {
    rollout_observed(sim, controller, config, |_| {})
}

/// [`rollout`], calling `before_step` with the simulator before every step (DDP uses
/// it to keep a snapshot of each step's starting point).
pub fn rollout_observed(
    sim: &mut Simulator,
    controller: &mut dyn Controller,
    config: &RolloutConfig,
    mut before_step: impl FnMut(&Simulator),
) -> Result<Trajectory> {
    let mut episode = Episode::start(sim, config);
    controller.reset();
    while !episode.is_over() {
        let action = controller.act(&episode.observation());
        before_step(sim);
        episode.step(sim, action)?;
    }
    Ok(episode.finish())
}

/// A trial in progress, one control step at a time: [`rollout`] runs one to its end,
/// and the Python environment steps one from outside. The trajectory so far, and the
/// observation of the step to come.
pub struct Episode {
    terrain: Arc<Terrain>,
    config: RolloutConfig,
    traj: Trajectory,
    state: State,
    features: Features,
    contact: [bool; 2],
}

impl Episode {
    /// From the simulator's current state.
    pub fn start(sim: &Simulator, config: &RolloutConfig) -> Self {
        let terrain = sim.terrain().clone();
        let state = sim.state();
        let contact = sim.foot_contact();
        let mut traj = Trajectory {
            terrain: terrain.name.clone(),
            noise_seed: 0,
            control_dt: sim.config().control_dt,
            states: Vec::with_capacity(config.steps + 1),
            features: Vec::with_capacity(config.steps),
            actions: Vec::with_capacity(config.steps),
            rewards: Vec::with_capacity(config.steps),
            foot_contacts: Vec::with_capacity(config.steps),
            outcome: Outcome {
                success: false,
                failure: None,
                distance: 0.0,
                mean_speed: 0.0,
            },
        };
        traj.states.push(state);
        Self {
            features: task::features(&state, contact, &terrain),
            terrain,
            config: *config,
            traj,
            state,
            contact,
        }
    }

    /// What the controller sees before the next step.
    pub fn observation(&self) -> Observation<'_> {
        let step = self.traj.len();
        Observation {
            step,
            time: step as f64 * self.traj.control_dt,
            state: &self.state,
            features: &self.features,
            foot_contact: self.contact,
        }
    }

    /// Applies `action` for one control step and returns its reward (computed from the
    /// state it acted in, as the paper's reward is; under the failure-aware return, the
    /// fixed failure cost once the trial has failed).
    pub fn step(&mut self, sim: &mut Simulator, action: Action) -> Result<f64> {
        let own = task::reward(&self.config.reward, &self.state, &action, &self.terrain);
        let reward = self
            .config
            .reward
            .after(self.traj.outcome.failure.is_some(), own);
        let info = sim
            .step(&action)
            .with_context(|| format!("rollout on terrain '{}'", self.terrain.name))?;
        let traj = &mut self.traj;
        traj.features.push(self.features);
        traj.actions.push(action);
        traj.rewards.push(reward);
        traj.foot_contacts.push(self.contact);
        self.state = sim.state();
        self.contact = info.foot_contact;
        traj.states.push(self.state);
        if traj.outcome.failure.is_none() {
            let failure = self.config.success.failure(
                &traj.states,
                info.body_contact,
                &self.terrain,
                traj.control_dt,
            );
            if let Some(f) = failure {
                traj.outcome.failure = Some((f, traj.actions.len()));
            }
        }
        self.features = task::features(&self.state, self.contact, &self.terrain);
        Ok(reward)
    }

    /// The first failure so far and the step it happened at.
    pub fn failure(&self) -> Option<(Failure, usize)> {
        self.traj.outcome.failure
    }

    /// Control steps taken.
    pub fn steps(&self) -> usize {
        self.traj.len()
    }

    /// Horizontal distance the hip has travelled, m.
    pub fn distance(&self) -> f64 {
        self.state[crate::biped::X] - self.traj.states[0][crate::biped::X]
    }

    /// Whether [`rollout`] would stop here: all steps taken, or a failure when the
    /// config stops at the first.
    pub fn is_over(&self) -> bool {
        self.traj.len() >= self.config.steps
            || (self.config.stop_at_failure && self.traj.outcome.failure.is_some())
    }

    /// The trajectory so far, without its outcome's summary ([`Episode::finish`] adds it).
    pub fn trajectory(&self) -> &Trajectory {
        &self.traj
    }

    /// The recorded trajectory, with its outcome.
    pub fn finish(mut self) -> Trajectory {
        let traj = &mut self.traj;
        let dt = traj.control_dt;
        let x0 = traj.states[0][crate::biped::X];
        let x1 = traj.states[traj.states.len() - 1][crate::biped::X];
        traj.outcome.distance = x1 - x0;
        traj.outcome.mean_speed = traj.outcome.distance / (traj.len().max(1) as f64 * dt);
        traj.outcome.success = traj.outcome.failure.is_none() && traj.len() == self.config.steps;
        self.traj
    }
}

/// One trial of the paper's protocol: a fresh simulator on `terrain` at the start
/// state, motor noise seeded with `noise_seed`, then [`rollout`].
pub fn run_trial(
    terrain: &Arc<Terrain>,
    sim_config: &SimConfig,
    controller: &mut dyn Controller,
    config: &RolloutConfig,
    noise_seed: u64,
) -> Result<Trajectory> {
    let mut sim = Simulator::new(terrain.clone(), *sim_config, noise_seed)?;
    sim.set_state(&task::initial_state(terrain));
    let mut traj = rollout(&mut sim, controller, config)?;
    traj.noise_seed = noise_seed;
    Ok(traj)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::ZERO_ACTION;
    use crate::terrain::TerrainSpec;

    struct Limp;

    impl Controller for Limp {
        fn act(&mut self, _: &Observation) -> Action {
            ZERO_ACTION
        }
    }

    fn terrain() -> Arc<Terrain> {
        Arc::new(Terrain::generate("rollout", 5, TerrainSpec::default()))
    }

    #[test]
    fn a_limp_walker_falls_and_the_trajectory_is_consistent() {
        let config = RolloutConfig {
            steps: 200,
            ..RolloutConfig::default()
        };
        let t = run_trial(&terrain(), &SimConfig::default(), &mut Limp, &config, 1).unwrap();
        assert_eq!(t.states.len(), 201);
        assert_eq!(
            (t.features.len(), t.actions.len(), t.rewards.len()),
            (200, 200, 200)
        );
        let (failure, step) = t
            .outcome
            .failure
            .expect("without torques the walker collapses");
        assert!(!t.outcome.success);
        assert!(step < 150, "{failure:?} at {step}");
        for k in 0..t.len() {
            let r = task::reward(&config.reward, &t.states[k], &t.actions[k], &terrain());
            assert_eq!(r, t.rewards[k]);
            assert_eq!(
                t.features[k],
                task::features(&t.states[k], t.foot_contacts[k], &terrain())
            );
        }
    }

    #[test]
    fn the_failure_aware_return_is_the_papers_until_the_failure_then_the_fixed_cost() {
        // One trial under both returns, by hand: the same states (the return does not
        // act on the body), the paper's reward at every step before the first failure,
        // and exactly −cost at every step from it on.
        let paper = RolloutConfig {
            steps: 200,
            ..RolloutConfig::default()
        };
        let aware = RolloutConfig {
            reward: RewardConfig {
                failure_aware: true,
                failure_cost: 17.5,
                ..RewardConfig::default()
            },
            ..paper
        };
        let a = run_trial(&terrain(), &SimConfig::default(), &mut Limp, &paper, 1).unwrap();
        let b = run_trial(&terrain(), &SimConfig::default(), &mut Limp, &aware, 1).unwrap();
        assert_eq!(a.states, b.states);
        let (_, f) = b.outcome.failure.expect("the limp walker falls");
        assert!(f > 0 && f < 200, "{f}");
        assert_eq!(&a.rewards[..f], &b.rewards[..f]);
        assert!(b.rewards[f..].iter().all(|&r| r == -17.5));
        let by_hand: f64 = a.rewards[..f].iter().sum::<f64>() - 17.5 * (200 - f) as f64;
        assert!((b.total_reward() - by_hand).abs() < 1e-9);
        // The paper's return charged the limp body its own costs, different ones.
        assert_ne!(&a.rewards[f..], &b.rewards[f..]);
    }

    #[test]
    fn the_clamped_torque_term_charges_a_command_past_its_limit_only_to_the_limit() {
        let (config, terrain) = (
            RewardConfig {
                torque: task::TorqueTerm::Clamped,
                ..RewardConfig::default()
            },
            terrain(),
        );
        let state = task::initial_state(&terrain);
        let within = [100.0, -50.0, 20.0, 0.0, 10.0, -5.0];
        let past = [1e4, -50.0, 20.0, 0.0, 10.0, -900.0];
        let at_limit = [400.0, -50.0, 20.0, 0.0, 10.0, -200.0];
        let paper = RewardConfig::default();
        // Within the limits the two terms agree bit for bit.
        assert_eq!(
            task::reward(&config, &state, &within, &terrain),
            task::reward(&paper, &state, &within, &terrain)
        );
        // Past them, the command costs what the limit costs (hip 400, ankle 200 N·m).
        assert_eq!(
            task::reward(&config, &state, &past, &terrain),
            task::reward(&paper, &state, &at_limit, &terrain)
        );
        assert!(
            task::reward(&paper, &state, &past, &terrain)
                < task::reward(&paper, &state, &at_limit, &terrain) - 9000.0
        );
    }

    #[test]
    fn stopping_at_failure_keeps_the_same_outcome() {
        let full = RolloutConfig {
            steps: 200,
            ..RolloutConfig::default()
        };
        let short = RolloutConfig {
            stop_at_failure: true,
            ..full
        };
        let a = run_trial(&terrain(), &SimConfig::default(), &mut Limp, &full, 1).unwrap();
        let b = run_trial(&terrain(), &SimConfig::default(), &mut Limp, &short, 1).unwrap();
        assert_eq!(a.outcome.failure, b.outcome.failure);
        let step = b.outcome.failure.unwrap().1;
        assert_eq!(b.len(), step);
        assert_eq!(&a.states[..=step], &b.states[..]);
    }
}
