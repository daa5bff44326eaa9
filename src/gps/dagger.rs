//! Dataset aggregation (DAgger, Ross, Gordon and Bagnell 2011) for the supervised
//! initialization: the network drives the biped, SIMBICON rides along and says what it
//! would have done in every state the network reached, and the network is refitted to
//! the guiding samples plus every such correction so far.
//!
//! Why: fitted to the guiding samples alone, the network's small errors take it to
//! states no sample visits, where it has learned nothing, and it falls within seconds.
//! SIMBICON can be asked anywhere: its state machine switches on the state only (hip
//! ahead of the stance ankle, touchdowns), so it follows the network's trajectory as
//! well as its own.

use std::sync::Arc;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::optimizer::OptimizerConfig;
use crate::biped::Action;
use crate::policy::{InferencePolicy, PolicyController};
use crate::rollout::{Controller, Observation, RolloutConfig, Trajectory, run_trial};
use crate::seeds;
use crate::simbicon::{Gait, Simbicon};
use crate::simulator::SimConfig;
use crate::terrain::Terrain;

/// The `[dagger]` table of a run's config.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaggerSettings {
    /// Rounds of rollouts and refitting after the first fit (0: none, the paper's
    /// initialization).
    pub rounds: usize,
    /// Trials of the network per training terrain per round.
    pub trials: usize,
    /// The refit after each round, from the current network (feed-forward nets:
    /// `minibatch_steps` random steps of the aggregated data).
    pub optimizer: OptimizerConfig,
    /// Return the network of the round whose trials walked most often (the last
    /// network's are run too), rather than the last one. The trials are on the
    /// training terrains with DAgger's own seeds, never the evaluation's.
    pub keep_best: bool,
}

impl Default for DaggerSettings {
    fn default() -> Self {
        Self {
            rounds: 0,
            trials: 10,
            optimizer: OptimizerConfig {
                method: super::Method::Adam,
                iterations: 5000,
                learning_rate: 1e-3,
                final_learning_rate: Some(1e-5),
                minibatch_steps: 4096,
                ..OptimizerConfig::default()
            },
            keep_best: false,
        }
    }
}

impl DaggerSettings {
    pub fn validate(&self) -> Result<()> {
        anyhow::ensure!(self.trials >= 1, "dagger.trials must be at least 1");
        self.optimizer.validate().context("in [dagger.optimizer]")?;
        anyhow::ensure!(
            self.rounds == 0 || self.optimizer.minibatch_steps > 0 || self.optimizer.minibatch > 0,
            "dagger.optimizer needs minibatch_steps (feed-forward nets) or minibatch \
             (whole trajectories, which recurrent nets need)"
        );
        Ok(())
    }
}

/// Drives with the network's mean torques and records SIMBICON's torques for the same
/// observations.
struct Relabel<'a> {
    learner: PolicyController<'a>,
    expert: Simbicon,
    labels: Vec<Action>,
}

impl Controller for Relabel<'_> {
    fn reset(&mut self) {
        self.learner.reset();
        self.expert.reset();
        self.labels.clear();
    }

    fn act(&mut self, obs: &Observation) -> Action {
        self.labels.push(self.expert.act(obs));
        self.learner.act(obs)
    }
}

/// One round's corrections: `trials` runs of the network's mean on every terrain, each
/// cut where it failed, with SIMBICON's torques as the actions. Also returns the
/// fraction of the runs that succeeded. A run whose simulation blows up is left out.
pub fn corrections(
    policy: &InferencePolicy,
    terrains: &[Arc<Terrain>],
    gait: Gait,
    sim: &SimConfig,
    rollout: &RolloutConfig,
    trials: usize,
    stream: u64,
) -> (Vec<Trajectory>, f64) {
    let jobs: Vec<(usize, usize)> = (0..terrains.len())
        .flat_map(|t| (0..trials).map(move |k| (t, k)))
        .collect();
    let runs: Vec<Option<Trajectory>> = jobs
        .par_iter()
        .map(|&(t, k)| {
            let terrain = &terrains[t];
            let seed = seeds::trial(stream, &terrain.name, k);
            let mut controller = Relabel {
                learner: PolicyController::new(policy, false, 0),
                expert: Simbicon::new(gait, terrain.clone()),
                labels: Vec::new(),
            };
            let mut trajectory = run_trial(terrain, sim, &mut controller, rollout, seed).ok()?;
            controller.labels.truncate(trajectory.len());
            let end = trajectory
                .outcome
                .failure
                .map_or(trajectory.len(), |(_, step)| step.min(trajectory.len()));
            trajectory.actions = controller.labels;
            trajectory.actions.truncate(end);
            trajectory.features.truncate(end);
            trajectory.rewards.truncate(end);
            trajectory.foot_contacts.truncate(end);
            trajectory.states.truncate(end + 1);
            Some(trajectory)
        })
        .collect();
    let walked = runs.iter().flatten().filter(|t| t.outcome.success).count();
    let kept: Vec<Trajectory> = runs.into_iter().flatten().collect();
    let rate = walked as f64 / jobs.len().max(1) as f64;
    (kept, rate)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::{Normalization, Policy, PolicyConfig};
    use burn::tensor::Device;

    #[test]
    fn corrections_label_the_networks_states_with_simbicons_torques() {
        // Whatever drives, the label of each step is SIMBICON's torque for that step's
        // observation: replaying the recorded states through a fresh SIMBICON gives the
        // labels back exactly.
        let gait = Gait::committed().unwrap();
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let device = Device::flex();
        let policy = Policy::new(
            PolicyConfig::preset("deep20").unwrap(),
            Normalization::identity(),
            &device,
        );
        let inference = InferencePolicy::new(&policy);
        let rollout = RolloutConfig {
            steps: 60,
            ..RolloutConfig::default()
        };
        let (runs, rate) = corrections(
            &inference,
            std::slice::from_ref(&terrain),
            gait,
            &SimConfig::default(),
            &rollout,
            2,
            7,
        );
        assert_eq!(runs.len(), 2);
        assert!((0.0..=1.0).contains(&rate));
        for (k, run) in runs.iter().enumerate() {
            // The states are the network's own: driving it alone with the trial's seed
            // gives them again; and the labels are not what it did.
            let mut learner = PolicyController::new(&inference, false, 0);
            let seed = seeds::trial(7, &terrain.name, k);
            let driven = run_trial(
                &terrain,
                &SimConfig::default(),
                &mut learner,
                &rollout,
                seed,
            )
            .unwrap();
            assert_eq!(
                driven.states[..run.states.len()],
                run.states[..],
                "trial {k}"
            );
            assert!(
                run.actions.iter().zip(&driven.actions).any(|(a, b)| a != b),
                "trial {k}: the labels are the network's own torques"
            );
            assert_eq!(run.actions.len(), run.features.len());
            assert!(run.states.len() == run.actions.len() + 1);
            if let Some((_, step)) = run.outcome.failure {
                assert_eq!(run.actions.len(), step.min(rollout.steps));
            }
            let mut expert = Simbicon::new(gait, terrain.clone());
            for t in 0..run.actions.len() {
                let obs = Observation {
                    step: t,
                    time: t as f64 * run.control_dt,
                    state: &run.states[t],
                    features: &run.features[t],
                    foot_contact: run.foot_contacts[t],
                };
                assert_eq!(expert.act(&obs), run.actions[t], "step {t}");
            }
        }
    }
}
