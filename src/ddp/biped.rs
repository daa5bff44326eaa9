//! DDP on the biped. The state is the simulator's 18 numbers and the action its 6
//! torques; the dynamics are the noise-free simulator step, differentiated by central
//! finite differences from restored snapshots (in parallel over time steps), and the
//! reward is the task's, expanded to second order with a Gauss–Newton Hessian (exact
//! for its squared speed and torque terms).

use std::sync::Arc;

use anyhow::{Context, Result};
use rayon::prelude::*;

use super::{
    Feedback, Linearization, Matrix, Problem, QuadraticReward, Rollout, Vector, central_differences,
};
use crate::biped::{ACTION_DIM, Action, NQ, STATE_DIM, State};
use crate::rollout::{Controller, Observation, RolloutConfig, rollout_observed};
use crate::simulator::{SimConfig, Simulator, Snapshot};
use crate::task::{self, RewardConfig};
use crate::terrain::Terrain;

/// The biped on one terrain as a DDP problem.
pub struct BipedProblem {
    pub terrain: Arc<Terrain>,
    /// Simulator settings; DDP always runs them without motor noise.
    pub sim: SimConfig,
    pub reward: RewardConfig,
    pub horizon: usize,
    /// Finite-difference steps for states and torques.
    pub eps_state: f64,
    pub eps_action: f64,
}

fn state_of(x: &Vector) -> State {
    std::array::from_fn(|i| x[i])
}

fn action_of(u: &Vector) -> Action {
    std::array::from_fn(|i| u[i])
}

/// A DDP feedback law driving the biped through the shared rollout path.
struct FeedbackController<'a>(&'a Feedback<'a>);

impl Controller for FeedbackController<'_> {
    fn act(&mut self, obs: &Observation) -> Action {
        action_of(
            &self
                .0
                .action(obs.step, &Vector::from_column_slice(obs.state)),
        )
    }
}

impl BipedProblem {
    pub fn new(
        terrain: Arc<Terrain>,
        sim: SimConfig,
        reward: RewardConfig,
        horizon: usize,
    ) -> Self {
        Self {
            terrain,
            sim: SimConfig {
                motor_noise: 0.0,
                ..sim
            },
            reward,
            horizon,
            eps_state: 1e-6,
            eps_action: 1e-4,
        }
    }

    fn simulator(&self) -> Result<Simulator> {
        let mut sim = Simulator::new(self.terrain.clone(), self.sim, 0)?;
        sim.set_state(&task::initial_state(&self.terrain));
        Ok(sim)
    }

    /// Runs any controller noise-free from the start state, keeping a snapshot before
    /// every step: the demonstration DDP starts from.
    pub fn rollout_controller(
        &self,
        controller: &mut dyn Controller,
    ) -> Result<Rollout<Vec<Snapshot>>> {
        let mut sim = self.simulator()?;
        let config = RolloutConfig {
            steps: self.horizon,
            reward: self.reward,
            ..RolloutConfig::default()
        };
        let mut snapshots = Vec::with_capacity(self.horizon);
        let traj = rollout_observed(&mut sim, controller, &config, |s| {
            snapshots.push(s.snapshot())
        })?;
        Ok(Rollout {
            states: traj
                .states
                .iter()
                .map(|s| Vector::from_column_slice(s))
                .collect(),
            actions: traj
                .actions
                .iter()
                .map(|u| Vector::from_column_slice(u))
                .collect(),
            rewards: traj.rewards,
            aux: snapshots,
        })
    }
}

impl Problem for BipedProblem {
    type Aux = Vec<Snapshot>;

    fn horizon(&self) -> usize {
        self.horizon
    }

    fn rollout(&self, policy: &Feedback) -> Result<Rollout<Vec<Snapshot>>> {
        self.rollout_controller(&mut FeedbackController(policy))
    }

    fn linearize(&self, rollout: &Rollout<Vec<Snapshot>>) -> Result<Vec<Linearization>> {
        (0..rollout.actions.len())
            .into_par_iter()
            .map_init(
                || self.simulator(),
                |sim, t| {
                    let sim = sim.as_mut().map_err(|e| anyhow::anyhow!("{e:#}"))?;
                    let snapshot = &rollout.aux[t];
                    let (x, u) = (&rollout.states[t], &rollout.actions[t]);
                    let mut step = |x: &Vector, u: &Vector| -> Result<Vector> {
                        sim.restore(snapshot);
                        sim.set_state(&state_of(x));
                        sim.step(&action_of(u))?;
                        Ok(Vector::from_column_slice(&sim.state()))
                    };
                    let fx = central_differences(|x| step(x, u), x, self.eps_state)?;
                    let fu = central_differences(|u| step(x, u), u, self.eps_action)?;
                    Ok(Linearization { fx, fu })
                },
            )
            .collect::<Result<Vec<_>>>()
            .context("finite differences through the simulator")
    }

    fn quadratize(&self, rollout: &Rollout<Vec<Snapshot>>) -> Vec<QuadraticReward> {
        let w = &self.reward;
        (0..rollout.actions.len())
            .map(|t| {
                let (x, u) = (&rollout.states[t], &rollout.actions[t]);
                let state = state_of(x);
                let py = task::head_height(&state, &self.terrain);
                // ∂p_y/∂x by central differences of the kinematics (positions only).
                let grad_py = central_differences(
                    |x| {
                        Ok(Vector::from_element(
                            1,
                            task::head_height(&state_of(x), &self.terrain),
                        ))
                    },
                    x,
                    1e-7,
                )
                .expect("kinematics never fail")
                .row(0)
                .transpose();
                let mut e_vx = Vector::zeros(STATE_DIM);
                e_vx[NQ] = 1.0;
                let vx_err = x[NQ] - w.target_speed;
                let py_err = py - w.target_height;
                let rx = -2.0 * w.speed_weight * vx_err * &e_vx
                    - 2.0 * w.height_weight * py_err * &grad_py;
                let rxx = -2.0 * w.speed_weight * &e_vx * e_vx.transpose()
                    - 2.0 * w.height_weight * &grad_py * grad_py.transpose();
                QuadraticReward {
                    rx,
                    ru: -2.0 * w.torque_weight * u,
                    rxx,
                    ruu: Matrix::identity(ACTION_DIM, ACTION_DIM) * (-2.0 * w.torque_weight),
                    rux: Matrix::zeros(ACTION_DIM, STATE_DIM),
                }
            })
            .collect()
    }
}
