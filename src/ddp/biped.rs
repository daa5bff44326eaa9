//! DDP on the biped. The state is the simulator's 18 numbers; the dynamics are the
//! noise-free simulator step, differentiated by central finite differences from
//! restored snapshots (in parallel over time steps), and the reward is the task's,
//! expanded to second order with a Gauss–Newton Hessian (exact for its squared speed
//! and torque terms).
//!
//! Open loop, a walker is unstable, and a linearization through switching contacts is
//! a poor guide over 700 steps. So DDP's action is a torque *offset* `v_t` on top of the
//! demonstrator's own feedback ([`BaseLaw`]): by default SIMBICON itself,
//! `u = S(x_{1:t}) + v_t`, its state machine switching on the trajectory, so that at
//! `v = 0` it replays the demonstration and under motor noise its touchdowns move with
//! the trajectory's; or, as first built, SIMBICON's feedback linearized once along the
//! demonstration, `u = v_t + K^s_t (x − x̄_t)` ([`BaseFeedback`]). Either way the closed
//! loop DDP differentiates (the machine frozen at each step) is stable.

use std::sync::Arc;

use anyhow::{Context, Result};
use rayon::prelude::*;

use super::{
    Feedback, Linearization, Matrix, Problem, QuadraticReward, Rollout, Vector, central_differences,
};
use crate::biped::{ACTION_DIM, Action, NQ, STATE_DIM, State};
use crate::rollout::{Controller, Observation, RolloutConfig, rollout_observed};
use crate::seeds::{self, Purpose};
use crate::simbicon::Simbicon;
use crate::simulator::{SimConfig, Simulator, Snapshot};
use crate::task::{self, Features, RewardConfig};
use crate::terrain::Terrain;

/// A policy DDP can be rewarded for agreeing with, as adaptive guiding samples need
/// (GPS 2013): the policy's mean torques, advancing a recurrent memory (empty for
/// feed-forward nets), and its Gaussian noise.
pub trait ActionPrior: Send + Sync {
    fn initial_memory(&self) -> Vector;
    fn mean(&self, features: &Features, memory: &mut Vector) -> Action;
    fn torque_std(&self) -> Action;
}

/// The reward term `λ log π(u_t | x_t)` that pulls DDP's trajectories toward a policy.
/// Its expansion is Gauss–Newton in `e = u − μ(x)`, the policy's memory frozen at
/// each step as SIMBICON's machine is.
#[derive(Clone)]
pub struct PolicyPrior {
    pub policy: Arc<dyn ActionPrior>,
    /// λ.
    pub weight: f64,
}

impl PolicyPrior {
    /// The policy's memory before each step and its mean torques along a trajectory.
    fn along(&self, features: &[Features]) -> (Vec<Vector>, Vec<Action>) {
        let mut memory = self.policy.initial_memory();
        features
            .iter()
            .map(|f| {
                let before = memory.clone();
                (before, self.policy.mean(f, &mut memory))
            })
            .unzip()
    }

    /// `λ log π(u_t | x_t)` at every step of a trajectory.
    pub fn rewards(&self, features: &[Features], torques: &[Action]) -> Vec<f64> {
        let std = self.policy.torque_std();
        let log_norm: f64 = std
            .iter()
            .map(|s| -0.5 * (2.0 * std::f64::consts::PI).ln() - s.ln())
            .sum();
        let (_, means) = self.along(features);
        means
            .iter()
            .zip(torques)
            .map(|(mu, u)| {
                let quad: f64 = (0..ACTION_DIM)
                    .map(|k| ((u[k] - mu[k]) / std[k]).powi(2))
                    .sum();
                self.weight * (log_norm - 0.5 * quad)
            })
            .collect()
    }
}

/// What DDP's offsets are added to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BaseLaw {
    /// SIMBICON's feedback linearized once along its demonstration, indexed by time.
    /// Under motor noise a sample's touchdowns drift from the demonstration's, and this
    /// law keeps applying the old stance's feedback: most samples fall on some terrains.
    Linearized,
    /// SIMBICON itself, its state machine running on the trajectory.
    Demonstrator,
}

/// The closed loop DDP's offsets act in, set by [`BipedProblem::demonstration`].
#[derive(Debug, Clone)]
pub enum Base {
    /// Offsets are torques.
    None,
    Linearized(BaseFeedback),
    /// A fresh machine, cloned for every rollout.
    Demonstrator(Box<Simbicon>),
}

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

/// Records the controller's state after every decision's switch, so its feedback can
/// be differentiated afterwards with the state machine frozen.
struct Recording {
    inner: Simbicon,
    after_switch: Vec<Simbicon>,
    observations: Vec<(State, [bool; 2], f64)>,
}

impl Controller for Recording {
    fn reset(&mut self) {
        self.inner.reset();
        self.after_switch.clear();
        self.observations.clear();
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let u = self.inner.act(obs);
        self.after_switch.push(self.inner.clone());
        self.observations
            .push((*obs.state, obs.foot_contact, obs.time));
        u
    }
}

/// What a biped rollout keeps beyond states and actions: the simulator's snapshot
/// before every step (for finite differences), the torques actually commanded, the
/// feet's contacts and, with the demonstrator as the base, its machine after each
/// step's switch (what its feedback is differentiated with).
#[derive(Clone)]
pub struct Steps {
    pub snapshots: Vec<Snapshot>,
    pub torques: Vec<Vector>,
    pub contacts: Vec<[bool; 2]>,
    /// The observed features, what a policy prior sees.
    pub features: Vec<Features>,
    pub machines: Vec<Simbicon>,
}

/// How the dynamics are linearized around a nominal trajectory.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DynamicsModel {
    /// Central differences through the simulator from each step's snapshot.
    FiniteDifferences,
    /// Time-varying linear dynamics fitted by ridge regression to noisy rollouts of
    /// the nominal law, pooling `window` steps on either side.
    LeastSquares { rollouts: usize, window: usize },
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
    /// Which base [`Self::demonstration`] sets up.
    pub base_law: BaseLaw,
    /// The base the offsets act on, once [`Self::demonstration`] ran.
    pub base: Base,
    /// Noisy trials that score each line-search candidate (0: the noise-free return).
    pub robust_trials: usize,
    pub dynamics: DynamicsModel,
    /// The motor noise of those trials, N·m.
    pub motor_noise: f64,
    /// A policy the reward also asks the torques to agree with (adaptive guiding).
    pub prior: Option<PolicyPrior>,
}

fn state_of(x: &Vector) -> State {
    std::array::from_fn(|i| x[i])
}

fn action_of(u: &Vector) -> Action {
    std::array::from_fn(|i| u[i])
}

/// A DDP feedback law on top of the base driving the biped through the shared rollout
/// path. With the demonstrator as the base and `record`, it keeps the machine after
/// each step's switch and the machine's torques.
struct FeedbackController<'a> {
    law: &'a Feedback<'a>,
    base: &'a Base,
    machine: Option<Simbicon>,
    record: bool,
    recorded: Vec<(Simbicon, Vector)>,
}

impl<'a> FeedbackController<'a> {
    fn new(law: &'a Feedback<'a>, base: &'a Base, record: bool) -> Self {
        let machine = match base {
            Base::Demonstrator(m) => Some(m.as_ref().clone()),
            _ => None,
        };
        Self {
            law,
            base,
            machine,
            record,
            recorded: Vec::new(),
        }
    }
}

impl Controller for FeedbackController<'_> {
    fn reset(&mut self) {
        if let Some(m) = &mut self.machine {
            m.reset();
        }
        self.recorded.clear();
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let x = Vector::from_column_slice(obs.state);
        let v = self.law.action(obs.step, &x);
        match (self.base, &mut self.machine) {
            (Base::Linearized(base), _) => action_of(&base.torque(obs.step, &v, &x)),
            (Base::Demonstrator(_), Some(machine)) => {
                let s = Vector::from_column_slice(&machine.act(obs));
                let u = action_of(&(&s + v));
                if self.record {
                    self.recorded.push((machine.clone(), s));
                }
                u
            }
            _ => action_of(&v),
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
            base_law: BaseLaw::Demonstrator,
            base: Base::None,
            robust_trials: 32,
            dynamics: DynamicsModel::FiniteDifferences,
            motor_noise: sim.motor_noise,
            prior: None,
        }
    }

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

    fn simulator(&self) -> Result<Simulator> {
        let mut sim = Simulator::new(self.terrain.clone(), self.sim, 0)?;
        sim.set_state(&task::initial_state(&self.terrain));
        Ok(sim)
    }

    /// Runs SIMBICON noise-free from the start state, sets up the base (SIMBICON itself,
    /// or its feedback linearized along the way) and returns the rollout DDP starts
    /// from, in offset actions (zero on SIMBICON itself; the demonstration's torques on
    /// its linearization).
    pub fn demonstration(&mut self, simbicon: Simbicon) -> Result<Rollout<Steps>> {
        if self.base_law == BaseLaw::Demonstrator {
            self.base = Base::Demonstrator(Box::new(simbicon));
            let h = self.horizon;
            let (n, m) = (STATE_DIM, ACTION_DIM);
            let zeros_x = vec![Vector::zeros(n); h];
            let zeros_v = vec![Vector::zeros(m); h];
            let zeros_k = vec![Matrix::zeros(m, n); h];
            return self.rollout(&Feedback {
                states: &zeros_x,
                actions: &zeros_v,
                k: &zeros_v,
                gains: &zeros_k,
                alpha: 0.0,
            });
        }
        let mut recording = Recording {
            inner: simbicon,
            after_switch: Vec::new(),
            observations: Vec::new(),
        };
        self.base = Base::None;
        let demo = self.rollout_controller(&mut recording)?;
        let gains = recording
            .after_switch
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
                        Ok(Vector::from_column_slice(&controller.torques(&obs)))
                    },
                    &x,
                    1e-6,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        self.base = Base::Linearized(BaseFeedback {
            states: demo.states[..demo.actions.len()].to_vec(),
            gains,
        });
        Ok(demo)
    }

    /// Converts a distribution over offsets `v` into one over torques. On the
    /// linearized base, `u = v + K^s (x − x̄)` adds the base gains, and the mean action
    /// at the nominal state becomes the torque the nominal rollout commanded (`torques`,
    /// exactly, so the mean replays the nominal bit for bit). On SIMBICON itself the
    /// distribution stays one of offsets, marked as adding to SIMBICON's torques.
    pub fn torque_distribution(
        &self,
        mut dist: super::LinearGaussian,
        torques: &[Vector],
    ) -> super::LinearGaussian {
        if let Base::Demonstrator(machine) = &self.base {
            dist.demonstrator = Some(machine.gait());
        }
        if let Base::Linearized(base) = &self.base {
            let n = dist.state_dim;
            let steps = dist.actions.iter_mut().zip(dist.gains.iter_mut());
            for (t, (action, gains)) in steps.enumerate() {
                *action = torques[t].as_slice().to_vec();
                for (i, row) in gains.chunks_mut(n).enumerate() {
                    for (j, g) in row.iter_mut().enumerate() {
                        *g += base.gains[t][(i, j)];
                    }
                }
            }
        }
        dist
    }

    /// The linear-Gaussian distribution of a DDP solution on this problem, over torques
    /// (or offsets from SIMBICON's).
    fn distribution(
        &self,
        solution: &super::Solution<Steps>,
        temperature: f64,
    ) -> Result<super::LinearGaussian> {
        let offsets =
            super::LinearGaussian::from_solution(&solution.rollout, &solution.gains, temperature)?;
        Ok(self.torque_distribution(offsets, &solution.rollout.aux.torques))
    }

    /// Trials of a feedback law (on top of the base feedback) under the problem's motor
    /// noise, trial `k` seeded with [`seeds::indexed`]`(stream, k)`, in parallel.
    pub fn noisy_rollouts(
        &self,
        policy: &Feedback,
        count: usize,
        stream: u64,
    ) -> Result<Vec<crate::rollout::Trajectory>> {
        let sim = SimConfig {
            motor_noise: self.motor_noise,
            ..self.sim
        };
        let config = RolloutConfig {
            steps: self.horizon,
            reward: self.reward,
            ..RolloutConfig::default()
        };
        (0..count)
            .into_par_iter()
            .map(|k| {
                let mut controller = FeedbackController::new(policy, &self.base, false);
                crate::rollout::run_trial(
                    &self.terrain,
                    &sim,
                    &mut controller,
                    &config,
                    seeds::indexed(stream, k as u64),
                )
            })
            .collect()
    }

    /// The offset actions a recorded trajectory's torques correspond to (SIMBICON
    /// replayed along it, when it is the base).
    pub fn offsets(&self, trajectory: &crate::rollout::Trajectory) -> Vec<Vector> {
        let torques = trajectory
            .actions
            .iter()
            .map(|u| Vector::from_column_slice(u));
        match &self.base {
            Base::None => torques.collect(),
            Base::Linearized(base) => torques
                .enumerate()
                .map(|(t, u)| {
                    let x = Vector::from_column_slice(&trajectory.states[t]);
                    u - &base.gains[t] * (x - &base.states[t])
                })
                .collect(),
            Base::Demonstrator(machine) => {
                let s = Simbicon::replay(
                    machine.gait(),
                    self.terrain.clone(),
                    trajectory,
                    trajectory.len(),
                );
                torques
                    .zip(s)
                    .map(|(u, s)| u - Vector::from_column_slice(&s))
                    .collect()
            }
        }
    }

    /// The torque of offset `v` at state `x` and step `t` of `rollout`: the base's
    /// feedback (SIMBICON's machine as it was at that step) plus `v`.
    fn torque(&self, rollout: &Rollout<Steps>, t: usize, x: &Vector, v: &Vector) -> Vector {
        match &self.base {
            Base::None => v.clone(),
            Base::Linearized(base) => base.torque(t, v, x),
            Base::Demonstrator(_) => {
                let s = state_of(x);
                let contact = rollout.aux.contacts[t];
                let features = task::features(&s, contact, &self.terrain);
                let obs = Observation {
                    step: t,
                    time: t as f64 * self.sim.control_dt,
                    state: &s,
                    features: &features,
                    foot_contact: contact,
                };
                v + Vector::from_column_slice(&rollout.aux.machines[t].torques(&obs))
            }
        }
    }

    /// `∂u/∂x` of the base at every step of `rollout` (none without a base): SIMBICON's
    /// feedback by central differences with its machine frozen, or the linearization.
    fn base_gains(&self, rollout: &Rollout<Steps>) -> Option<Vec<Matrix>> {
        match &self.base {
            Base::None => None,
            Base::Linearized(base) => Some(base.gains.clone()),
            Base::Demonstrator(_) => {
                let zero = Vector::zeros(ACTION_DIM);
                (0..rollout.actions.len())
                    .into_par_iter()
                    .map(|t| {
                        central_differences(
                            |x| Ok(self.torque(rollout, t, x, &zero)),
                            &rollout.states[t],
                            1e-6,
                        )
                    })
                    .collect::<Result<Vec<_>>>()
                    .ok()
            }
        }
    }

    /// Runs any controller noise-free from the start state, keeping a snapshot before
    /// every step.
    pub fn rollout_controller(&self, controller: &mut dyn Controller) -> Result<Rollout<Steps>> {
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
        let contacts = traj.foot_contacts.clone();
        let mut rewards = traj.rewards;
        if let Some(prior) = &self.prior {
            let extra = prior.rewards(&traj.features, &traj.actions);
            rewards.iter_mut().zip(extra).for_each(|(r, p)| *r += p);
        }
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
            rewards,
            aux: Steps {
                snapshots,
                torques: traj
                    .actions
                    .iter()
                    .map(|u| Vector::from_column_slice(u))
                    .collect(),
                contacts,
                features: traj.features,
                machines: Vec::new(),
            },
        })
    }
}

impl Problem for BipedProblem {
    type Aux = Steps;

    fn horizon(&self) -> usize {
        self.horizon
    }

    fn rollout(&self, policy: &Feedback) -> Result<Rollout<Steps>> {
        let mut controller = FeedbackController::new(policy, &self.base, true);
        let mut rollout = self.rollout_controller(&mut controller)?;
        // Record the offsets, the actions DDP optimizes.
        match &self.base {
            Base::None => {}
            Base::Linearized(base) => {
                for t in 0..rollout.actions.len() {
                    let dx = &rollout.states[t] - &base.states[t];
                    rollout.actions[t] -= &base.gains[t] * dx;
                }
            }
            Base::Demonstrator(_) => {
                for (v, (_, s)) in rollout.actions.iter_mut().zip(&controller.recorded) {
                    *v -= s;
                }
                rollout.aux.machines = controller.recorded.into_iter().map(|r| r.0).collect();
            }
        }
        Ok(rollout)
    }

    fn linearize(&self, rollout: &Rollout<Steps>) -> Result<Vec<Linearization>> {
        match self.dynamics {
            DynamicsModel::FiniteDifferences => self.finite_differences(rollout),
            DynamicsModel::LeastSquares { rollouts, window } => {
                self.least_squares(rollout, rollouts, window)
            }
        }
    }

    /// The feedback law's mean return over [`Self::robust_trials`] trials under motor
    /// noise (fixed seeds, so scores compare), or the noise-free return.
    fn score(
        &self,
        policy: &Feedback,
        rollout: &Rollout<Steps>,
        round: usize,
    ) -> Result<super::Score> {
        if self.robust_trials == 0 {
            return Ok(super::Score {
                value: rollout.total_reward(),
                successes: 0,
            });
        }
        let returns: Vec<(f64, bool)> = self
            .noisy_rollouts(
                policy,
                self.robust_trials,
                seeds::stream(seeds::DDP_SEED, Purpose::DdpScoring, round as u64),
            )?
            .iter()
            .map(|t| (self.total_reward(t), t.outcome.success))
            .collect();
        Ok(super::Score {
            value: returns.iter().map(|r| r.0).sum::<f64>() / returns.len() as f64,
            successes: returns.iter().filter(|r| r.1).count(),
        })
    }

    fn quadratize(&self, rollout: &Rollout<Steps>) -> Vec<QuadraticReward> {
        let w = &self.reward;
        let base_gains = self.base_gains(rollout);
        let mut quad: Vec<QuadraticReward> = (0..rollout.actions.len())
            .map(|t| {
                let x = &rollout.states[t];
                let u = &rollout.aux.torques[t];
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
                match &base_gains {
                    // Chain rule through u = v + S(x) (or its linearization K^s).
                    Some(gains) => {
                        let ks = &gains[t];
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
            .collect();
        if let Some(prior) = &self.prior {
            self.add_prior_expansion(prior, rollout, base_gains.as_deref(), &mut quad);
        }
        quad
    }
}

impl BipedProblem {
    /// A recorded trajectory's return under this problem's reward, the policy prior's
    /// term included.
    fn total_reward(&self, trajectory: &crate::rollout::Trajectory) -> f64 {
        let prior = self.prior.as_ref().map_or(0.0, |p| {
            p.rewards(&trajectory.features, &trajectory.actions)
                .iter()
                .sum()
        });
        trajectory.total_reward() + prior
    }

    /// Adds `λ log π(u | x)`'s expansion in the offsets to `quad`: with
    /// `e = S(x) + v − μ(x)`, `J = ∂e/∂x = K^s − ∂μ/∂x` and `P = λ Σ_π⁻¹`,
    /// `r_v = −P e`, `r_x = −Jᵀ P e`, `r_vv = −P`, `r_xx ≈ −Jᵀ P J`, `r_vx = −P J`.
    fn add_prior_expansion(
        &self,
        prior: &PolicyPrior,
        rollout: &Rollout<Steps>,
        base_gains: Option<&[Matrix]>,
        quad: &mut [QuadraticReward],
    ) {
        let (memories, means) = prior.along(&rollout.aux.features);
        let std = prior.policy.torque_std();
        let precision = Matrix::from_diagonal(&Vector::from_fn(ACTION_DIM, |k, _| {
            prior.weight / (std[k] * std[k])
        }));
        let mean_gains: Vec<Matrix> = (0..quad.len())
            .into_par_iter()
            .map(|t| {
                let contact = rollout.aux.contacts[t];
                central_differences(
                    |x| {
                        let features = task::features(&state_of(x), contact, &self.terrain);
                        let mut memory = memories[t].clone();
                        Ok(Vector::from_column_slice(
                            &prior.policy.mean(&features, &mut memory),
                        ))
                    },
                    &rollout.states[t],
                    1e-6,
                )
                .expect("the policy's mean never fails")
            })
            .collect();
        for (t, q) in quad.iter_mut().enumerate() {
            let e = &rollout.aux.torques[t] - Vector::from_column_slice(&means[t]);
            let j = match base_gains {
                Some(gains) => &gains[t] - &mean_gains[t],
                None => -&mean_gains[t],
            };
            let pe = &precision * e;
            let pj = &precision * &j;
            q.ru -= &pe;
            q.rx -= j.transpose() * &pe;
            q.ruu -= &precision;
            q.rxx -= j.transpose() * &pj;
            q.rux -= pj;
        }
    }

    fn finite_differences(&self, rollout: &Rollout<Steps>) -> Result<Vec<Linearization>> {
        (0..rollout.actions.len())
            .into_par_iter()
            .map_init(
                || self.simulator(),
                |sim, t| {
                    let sim = sim.as_mut().map_err(|e| anyhow::anyhow!("{e:#}"))?;
                    let snapshot = &rollout.aux.snapshots[t];
                    let (x, u) = (&rollout.states[t], &rollout.actions[t]);
                    let mut step = |x: &Vector, v: &Vector| -> Result<Vector> {
                        let u = self.torque(rollout, t, x, v);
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

    fn least_squares(
        &self,
        rollout: &Rollout<Steps>,
        count: usize,
        window: usize,
    ) -> Result<Vec<Linearization>> {
        let (n, m, h) = (STATE_DIM, ACTION_DIM, rollout.actions.len());
        let zeros_k = vec![Vector::zeros(m); h];
        let zeros_gain = vec![Matrix::zeros(m, n); h];
        // The nominal's offsets on top of the base feedback replay it exactly without
        // noise; with noise they explore around it.
        let law = Feedback {
            states: &rollout.states,
            actions: &rollout.actions,
            k: &zeros_k,
            gains: &zeros_gain,
            alpha: 0.0,
        };
        let stream = seeds::stream(seeds::DDP_SEED, Purpose::DdpDynamicsFit, 0);
        let trajs = self.noisy_rollouts(&law, count, stream)?;
        let dim = n + m + 1;
        let mut gram = vec![Matrix::zeros(dim, dim); h];
        let mut cross = vec![Matrix::zeros(dim, n); h];
        for tr in &trajs {
            let end = tr
                .outcome
                .failure
                .map_or(h, |f| f.1.min(h))
                .saturating_sub(1);
            for (s, v) in self.offsets(tr).iter().enumerate().take(end) {
                let x = Vector::from_column_slice(&tr.states[s]);
                let dx1 = Vector::from_column_slice(&tr.states[s + 1]) - &rollout.states[s + 1];
                let z = Vector::from_iterator(
                    dim,
                    (&x - &rollout.states[s])
                        .iter()
                        .chain((v - &rollout.actions[s]).iter())
                        .copied()
                        .chain([1.0]),
                );
                let zz = &z * z.transpose();
                let zy = &z * dx1.transpose();
                for t in s.saturating_sub(window)..=(s + window).min(h - 1) {
                    gram[t] += &zz;
                    cross[t] += &zy;
                }
            }
        }
        (0..h)
            .map(|t| {
                // A light ridge keeps directions the data never excited at zero.
                let scale = gram[t].diagonal().amax().max(1e-12);
                let regularized = &gram[t] + Matrix::identity(dim, dim) * (1e-6 * scale);
                let w = regularized
                    .cholesky()
                    .with_context(|| format!("least-squares fit at step {t} is singular"))?
                    .solve(&cross[t]);
                let wt = w.transpose();
                Ok(Linearization {
                    fx: wt.columns(0, n).into_owned(),
                    fu: wt.columns(n, m).into_owned(),
                })
            })
            .collect()
    }
}

/// Bumped whenever the code that computes a distribution changes, so cached
/// distributions from older code are never reused.
pub const ALGORITHM_VERSION: u32 = 10;

/// Everything that determines a terrain's distribution besides the terrain, the gait
/// and the simulator: what the cache is keyed on, with them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DdpSettings {
    pub solver: super::DdpConfig,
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
            solver: super::DdpConfig::default(),
            temperature: 1e-3,
            eps_state: 1e-2,
            eps_action: 5.0,
            robust_trials: 32,
            dynamics: DynamicsModel::FiniteDifferences,
            base: BaseLaw::Demonstrator,
        }
    }
}

/// The result of DDP on one terrain.
pub struct Optimized {
    pub dist: super::LinearGaussian,
    /// The return DDP started from: the demonstration's (or, adapting, the old law's).
    pub demo_return: f64,
    pub history: Vec<super::Iteration>,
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
    report: impl FnMut(&super::Iteration),
) -> Result<Optimized> {
    let mut problem =
        BipedProblem::new(terrain.clone(), sim, reward, horizon).with_settings(settings);
    let demo = problem.demonstration(Simbicon::new(gait, terrain.clone()))?;
    let demo_return = demo.total_reward();
    let solution = super::solve(&problem, demo, &settings.solver, report)?;
    let dist = problem.distribution(&solution, settings.temperature)?;
    Ok(Optimized {
        dist,
        demo_return,
        history: solution.history,
    })
}

/// DDP again from `dist`'s law (on `terrain`, with the problem `dist` was made with),
/// its reward now `r(x, u) + λ log π(u | x)` for `prior`: the adaptive guiding
/// distribution of GPS 2013, which moves toward trajectories the policy can follow
/// (without a prior: plain DDP continued from `dist`). Only a distribution on top of
/// SIMBICON itself can be adapted: the linearized base's is stored in torques.
#[allow(clippy::too_many_arguments)]
pub fn adapt(
    dist: &super::LinearGaussian,
    terrain: &Arc<Terrain>,
    gait: crate::simbicon::Gait,
    sim: SimConfig,
    reward: RewardConfig,
    settings: &DdpSettings,
    prior: Option<PolicyPrior>,
    report: impl FnMut(&super::Iteration),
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
    let solution = super::solve_from(&problem, start, gains, &settings.solver, report)?;
    let dist = problem.distribution(&solution, settings.temperature)?;
    Ok(Optimized {
        dist,
        demo_return: start_return,
        history: solution.history,
    })
}

/// A terrain's distribution from the cache in `cache_dir` when it holds one for these
/// exact inputs, else from [`optimize`] (then cached). Returns the distribution, the
/// demonstration's return when DDP ran, and whether it came from the cache.
pub fn cached_distribution(
    terrain: &Arc<Terrain>,
    gait: crate::simbicon::Gait,
    sim: SimConfig,
    rollout: &RolloutConfig,
    settings: &DdpSettings,
    cache_dir: &std::path::Path,
    report: impl FnMut(&super::Iteration),
) -> Result<(super::LinearGaussian, Option<f64>, bool)> {
    let key = (
        ALGORITHM_VERSION,
        terrain.as_ref(),
        &gait,
        &sim,
        &rollout.reward,
        rollout.steps,
        settings,
    );
    let mut demo_return = None;
    let (dist, cached) = super::cache::get_or_compute(cache_dir, &terrain.name, &key, || {
        let result = optimize(
            terrain,
            gait,
            sim,
            rollout.reward,
            rollout.steps,
            settings,
            report,
        )?;
        demo_return = Some(result.demo_return);
        Ok(result.dist)
    })?;
    Ok((dist, demo_return, cached))
}

/// Draws guiding samples from a distribution under motor noise, in parallel; sample
/// `k` is trial `k` of `stream` (its motor noise and the distribution's draws).
pub fn guiding_samples(
    dist: &super::LinearGaussian,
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
            let mut controller =
                super::LinearGaussianController::new(dist, terrain, true, seeds::controller(seed));
            crate::rollout::run_trial(terrain, sim, &mut controller, rollout, seed)
        })
        .collect()
}

/// How far the distribution's expected trajectory is from what `policy` would do
/// along it: the mean `|u_t − μ(x_t)|`, N·m per joint and step.
pub fn policy_distance(
    dist: &super::LinearGaussian,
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
    dist: &super::LinearGaussian,
    terrain: &Arc<Terrain>,
    sim: &SimConfig,
    rollout: &RolloutConfig,
) -> Result<crate::rollout::Trajectory> {
    let quiet = SimConfig {
        motor_noise: 0.0,
        ..*sim
    };
    let mut controller = super::LinearGaussianController::new(dist, terrain, false, 0);
    crate::rollout::run_trial(terrain, &quiet, &mut controller, rollout, 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ddp::LinearGaussian;

    /// A policy whose mean is one fixed torque vector.
    struct Constant(Action);

    impl ActionPrior for Constant {
        fn initial_memory(&self) -> Vector {
            Vector::zeros(0)
        }
        fn mean(&self, _: &Features, _: &mut Vector) -> Action {
            self.0
        }
        fn torque_std(&self) -> Action {
            [10.0; ACTION_DIM]
        }
    }

    const HORIZON: usize = 60;

    fn short_problem() -> (Arc<Terrain>, crate::simbicon::Gait, DdpSettings) {
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let mut settings = DdpSettings {
            robust_trials: 0,
            ..DdpSettings::default()
        };
        settings.solver.iterations = 3;
        (
            terrain,
            crate::simbicon::Gait::committed().unwrap(),
            settings,
        )
    }

    fn adapted(dist: &LinearGaussian, prior: Option<PolicyPrior>) -> LinearGaussian {
        let (terrain, gait, settings) = short_problem();
        let reward = RewardConfig::default();
        adapt(
            dist,
            &terrain,
            gait,
            SimConfig::default(),
            reward,
            &settings,
            prior,
            |_| {},
        )
        .unwrap()
        .dist
    }

    fn distance_to(dist: &LinearGaussian, policy: &Constant) -> f64 {
        let (terrain, _, _) = short_problem();
        let rollout = RolloutConfig {
            steps: HORIZON,
            ..RolloutConfig::default()
        };
        policy_distance(dist, &terrain, &SimConfig::default(), &rollout, policy).unwrap()
    }

    fn start() -> LinearGaussian {
        let (terrain, gait, settings) = short_problem();
        let reward = RewardConfig::default();
        optimize(
            &terrain,
            gait,
            SimConfig::default(),
            reward,
            HORIZON,
            &settings,
            |_| {},
        )
        .unwrap()
        .dist
    }

    #[test]
    fn with_a_zero_weight_the_policy_term_leaves_ddp_exactly_as_it_is() {
        let dist = start();
        let prior = PolicyPrior {
            policy: Arc::new(Constant([40.0, -30.0, 20.0, -10.0, 30.0, -40.0])),
            weight: 0.0,
        };
        assert_eq!(adapted(&dist, Some(prior)), adapted(&dist, None));
    }

    #[test]
    fn with_a_positive_weight_ddp_moves_its_torques_toward_the_policys() {
        let dist = start();
        let policy = Constant([40.0, -30.0, 20.0, -10.0, 30.0, -40.0]);
        let target = Arc::new(Constant(policy.0));
        let plain = distance_to(&adapted(&dist, None), &policy);
        let distances: Vec<f64> = [0.3, 3.0]
            .iter()
            .map(|&weight| {
                let prior = PolicyPrior {
                    policy: target.clone(),
                    weight,
                };
                distance_to(&adapted(&dist, Some(prior)), &policy)
            })
            .collect();
        assert!(
            distances.iter().all(|&d| d < 0.95 * plain),
            "distance without the term {plain:.2} N·m, with λ = 0.3 and 3: {distances:?}"
        );
    }

    #[test]
    fn torque_distribution_adds_the_base_feedback_exactly() {
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let mut p = BipedProblem::new(terrain, SimConfig::default(), RewardConfig::default(), 2);
        let base_x: Vec<Vector> = (0..2)
            .map(|t| Vector::from_fn(STATE_DIM, |i, _| (i + t) as f64 * 0.1))
            .collect();
        let base_k: Vec<Matrix> = (0..2)
            .map(|t| {
                Matrix::from_fn(ACTION_DIM, STATE_DIM, |i, j| {
                    ((i * 7 + j * 3 + t) % 5) as f64 - 2.0
                })
            })
            .collect();
        p.base = Base::Linearized(BaseFeedback {
            states: base_x.clone(),
            gains: base_k.clone(),
        });
        let offsets = LinearGaussian {
            state_dim: STATE_DIM,
            action_dim: ACTION_DIM,
            states: (0..2).map(|t| vec![0.3 * t as f64; STATE_DIM]).collect(),
            actions: (0..2).map(|t| vec![1.0 + t as f64; ACTION_DIM]).collect(),
            gains: (0..2)
                .map(|t| {
                    (0..ACTION_DIM * STATE_DIM)
                        .map(|k| (k % 4) as f64 * 0.5 - t as f64)
                        .collect()
                })
                .collect(),
            cov_chol: (0..2)
                .map(|_| {
                    (0..36)
                        .map(|k| if k % 7 == 0 { 1.0 } else { 0.0 })
                        .collect()
                })
                .collect(),
            demonstrator: None,
        };
        // The nominal torques: the offset law plus the base feedback at the nominal state.
        let nominal: Vec<Vector> = (0..2)
            .map(|t| {
                let x_hat = Vector::from_column_slice(&offsets.states[t]);
                Vector::from_column_slice(&offsets.actions[t]) + &base_k[t] * (&x_hat - &base_x[t])
            })
            .collect();
        let torques = p.torque_distribution(offsets.clone(), &nominal);
        let x: Vec<f64> = (0..STATE_DIM).map(|i| (i as f64).sin()).collect();
        for t in 0..2 {
            let xv = Vector::from_column_slice(&x);
            // u = v(x) + K^s (x − x̄), computed directly.
            let direct = offsets.mean(t, &x) + &base_k[t] * (&xv - &base_x[t]);
            assert!((torques.mean(t, &x) - direct).amax() < 1e-12);
            assert_eq!(torques.mean(t, &offsets.states[t]), nominal[t]);
        }
    }
}
