//! DDP on the biped. The state is the simulator's 18 numbers; the dynamics are the
//! noise-free simulator step, differentiated by central finite differences from
//! restored snapshots (in parallel over time steps), and the reward is the task's,
//! expanded to second order with a Gauss–Newton Hessian (exact for its squared speed
//! and torque terms).
//!
//! Open loop, a walker is unstable, and a linearization through switching contacts is
//! a poor guide over 700 steps. So DDP's action is a torque *offset* `v_t` on top of the
//! demonstrator's own feedback linearized along the demonstration,
//! `u = v_t + K^s_t (x − x̄_t)` ([`BaseFeedback`]): the closed loop it differentiates is
//! stable, and at `v_t = ū_t` it replays the demonstration exactly. The distribution is
//! converted back to torques at the end ([`BipedProblem::torque_distribution`]).

use std::sync::Arc;

use anyhow::{Context, Result};
use rayon::prelude::*;

use super::{
    Feedback, Linearization, Matrix, Problem, QuadraticReward, Rollout, Vector, central_differences,
};
use crate::biped::{ACTION_DIM, Action, NQ, STATE_DIM, State};
use crate::rollout::{Controller, Observation, RolloutConfig, rollout_observed};
use crate::simbicon::Simbicon;
use crate::simulator::{SimConfig, Simulator, Snapshot};
use crate::task::{self, RewardConfig};
use crate::terrain::Terrain;

/// The demonstrator's feedback linearized along its own trajectory:
/// `u ≈ ū_t + K^s_t (x − x̄_t)`.
#[derive(Debug, Clone)]
pub struct BaseFeedback {
    pub states: Vec<Vector>,
    pub gains: Vec<Matrix>,
}

impl BaseFeedback {
    fn torque(&self, t: usize, v: &Vector, x: &Vector) -> Vector {
        v + &self.gains[t] * (x - &self.states[t])
    }
}

/// Records the controller's state before every decision, so its feedback can be
/// differentiated afterwards with the state machine frozen.
struct Recording {
    inner: Simbicon,
    before: Vec<Simbicon>,
    observations: Vec<(State, [bool; 2], f64)>,
}

impl Controller for Recording {
    fn reset(&mut self) {
        self.inner.reset();
        self.before.clear();
        self.observations.clear();
    }

    fn act(&mut self, obs: &Observation) -> Action {
        self.before.push(self.inner.clone());
        self.observations
            .push((*obs.state, obs.foot_contact, obs.time));
        self.inner.act(obs)
    }
}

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
    /// The demonstrator's linearized feedback, once [`Self::demonstration`] ran.
    pub base: Option<BaseFeedback>,
    /// Noisy trials that score each line-search candidate (0: the noise-free return).
    pub robust_trials: usize,
    /// The motor noise of those trials, N·m.
    pub motor_noise: f64,
}

fn state_of(x: &Vector) -> State {
    std::array::from_fn(|i| x[i])
}

fn action_of(u: &Vector) -> Action {
    std::array::from_fn(|i| u[i])
}

/// A DDP feedback law (on top of the base feedback, if any) driving the biped through
/// the shared rollout path.
struct FeedbackController<'a> {
    law: &'a Feedback<'a>,
    base: Option<&'a BaseFeedback>,
}

impl Controller for FeedbackController<'_> {
    fn act(&mut self, obs: &Observation) -> Action {
        let x = Vector::from_column_slice(obs.state);
        let v = self.law.action(obs.step, &x);
        match self.base {
            Some(base) => action_of(&base.torque(obs.step, &v, &x)),
            None => action_of(&v),
        }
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
            eps_state: 1e-2,
            eps_action: 5.0,
            base: None,
            robust_trials: 8,
            motor_noise: sim.motor_noise,
        }
    }

    fn simulator(&self) -> Result<Simulator> {
        let mut sim = Simulator::new(self.terrain.clone(), self.sim, 0)?;
        sim.set_state(&task::initial_state(&self.terrain));
        Ok(sim)
    }

    /// Runs SIMBICON noise-free from the start state, linearizes its feedback along the
    /// way (the problem's [`BaseFeedback`] from then on) and returns the rollout DDP
    /// starts from, in offset actions (equal to the demonstration's torques).
    pub fn demonstration(&mut self, simbicon: Simbicon) -> Result<Rollout<Vec<Snapshot>>> {
        let mut recording = Recording {
            inner: simbicon,
            before: Vec::new(),
            observations: Vec::new(),
        };
        self.base = None;
        let demo = self.rollout_controller(&mut recording)?;
        let gains = recording
            .before
            .iter()
            .zip(&recording.observations)
            .enumerate()
            .map(|(step, (controller, (state, contact, time)))| {
                let x = Vector::from_column_slice(state);
                central_differences(
                    |x| {
                        let s = state_of(x);
                        let features = task::features(&s, *contact, &self.terrain);
                        let obs = Observation {
                            step,
                            time: *time,
                            state: &s,
                            features: &features,
                            foot_contact: *contact,
                        };
                        Ok(Vector::from_column_slice(&controller.clone().act(&obs)))
                    },
                    &x,
                    1e-6,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        self.base = Some(BaseFeedback {
            states: demo.states[..demo.actions.len()].to_vec(),
            gains,
        });
        Ok(demo)
    }

    /// Converts a distribution over offsets `v` into one over torques:
    /// `u = v + K^s (x − x̄)` shifts the mean and adds the base gains.
    pub fn torque_distribution(&self, mut dist: super::LinearGaussian) -> super::LinearGaussian {
        if let Some(base) = &self.base {
            for t in 0..dist.horizon() {
                let x_hat = Vector::from_column_slice(&dist.states[t]);
                let shift = &base.gains[t] * (&x_hat - &base.states[t]);
                for (u, s) in dist.actions[t].iter_mut().zip(shift.iter()) {
                    *u += s;
                }
                let n = dist.state_dim;
                for (i, row) in dist.gains[t].chunks_mut(n).enumerate() {
                    for (j, g) in row.iter_mut().enumerate() {
                        *g += base.gains[t][(i, j)];
                    }
                }
            }
        }
        dist
    }

    /// Runs any controller noise-free from the start state, keeping a snapshot before
    /// every step.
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
        let mut rollout = self.rollout_controller(&mut FeedbackController {
            law: policy,
            base: self.base.as_ref(),
        })?;
        if let Some(base) = &self.base {
            // Record the offsets, the actions DDP optimizes.
            for t in 0..rollout.actions.len() {
                let dx = &rollout.states[t] - &base.states[t];
                rollout.actions[t] -= &base.gains[t] * dx;
            }
        }
        Ok(rollout)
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
                    let mut step = |x: &Vector, v: &Vector| -> Result<Vector> {
                        let u = match &self.base {
                            Some(base) => base.torque(t, v, x),
                            None => v.clone(),
                        };
                        sim.restore(snapshot);
                        sim.set_state(&state_of(x));
                        sim.step(&action_of(&u))?;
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

    /// The feedback law's mean return over [`Self::robust_trials`] trials under motor
    /// noise (fixed seeds, so scores compare), or the noise-free return.
    fn score(&self, policy: &Feedback, rollout: &Rollout<Vec<Snapshot>>) -> Result<f64> {
        if self.robust_trials == 0 {
            return Ok(rollout.total_reward());
        }
        let sim = SimConfig {
            motor_noise: self.motor_noise,
            ..self.sim
        };
        let config = RolloutConfig {
            steps: self.horizon,
            reward: self.reward,
            ..RolloutConfig::default()
        };
        let returns = (0..self.robust_trials)
            .into_par_iter()
            .map(|k| {
                let mut controller = FeedbackController {
                    law: policy,
                    base: self.base.as_ref(),
                };
                let traj = crate::rollout::run_trial(
                    &self.terrain,
                    &sim,
                    &mut controller,
                    &config,
                    0xdd9 + k as u64,
                )?;
                Ok(traj.total_reward())
            })
            .collect::<Result<Vec<f64>>>()?;
        Ok(returns.iter().sum::<f64>() / returns.len() as f64)
    }

    fn quadratize(&self, rollout: &Rollout<Vec<Snapshot>>) -> Vec<QuadraticReward> {
        let w = &self.reward;
        (0..rollout.actions.len())
            .map(|t| {
                let (x, v) = (&rollout.states[t], &rollout.actions[t]);
                let u = &match &self.base {
                    Some(base) => base.torque(t, v, x),
                    None => v.clone(),
                };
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
                let ru = -2.0 * w.torque_weight * u;
                let ruu = Matrix::identity(ACTION_DIM, ACTION_DIM) * (-2.0 * w.torque_weight);
                match &self.base {
                    // Chain rule through u = v + K^s (x − x̄).
                    Some(base) => {
                        let ks = &base.gains[t];
                        QuadraticReward {
                            rx: rx + ks.transpose() * &ru,
                            rxx: rxx + ks.transpose() * &ruu * ks,
                            rux: &ruu * ks,
                            ru,
                            ruu,
                        }
                    }
                    None => QuadraticReward {
                        rx,
                        ru,
                        rxx,
                        ruu,
                        rux: Matrix::zeros(ACTION_DIM, STATE_DIM),
                    },
                }
            })
            .collect()
    }
}
