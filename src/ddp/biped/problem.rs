//! The biped on one terrain as a DDP [`Problem`]: rollouts through the shared rollout
//! path, the noisy score of a line-search candidate, the torque of an offset on its base
//! (and the base's gains), and the reward's quadratic model with the prior's expansion.

use std::sync::Arc;

use anyhow::Result;
use rayon::prelude::*;

use crate::biped::{ACTION_DIM, STATE_DIM};
use crate::ddp::{
    Feedback, Linearization, Matrix, Problem, QuadraticReward, Rollout, Vector, central_differences,
};
use crate::rollout::{Controller, Observation, RolloutConfig, rollout_observed};
use crate::seeds::{self, Purpose};
use crate::simbicon::Simbicon;
use crate::simulator::{SimConfig, Simulator};
use crate::task::{self, RewardConfig};
use crate::terrain::Terrain;

use super::base::{Base, BaseFeedback, BaseLaw, FeedbackController, Recording};
use super::prior::PolicyPrior;
use super::steps::{Steps, action_of, state_of};

/// How the dynamics are linearized around a nominal trajectory.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DynamicsModel {
    /// Central differences through the simulator from each step's snapshot.
    FiniteDifferences,
    /// One-sided differences from the same snapshots, `(f(x + ε e_j) − f(x)) / ε`: 25
    /// simulator steps per time step instead of 48, first-order accurate.
    ForwardDifferences,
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

    pub(super) fn simulator(&self) -> Result<Simulator> {
        let mut sim = Simulator::new(self.terrain.clone(), self.sim, 0)?;
        sim.set_state(&task::initial_state(&self.terrain));
        Ok(sim)
    }

    /// The problem on a fixed terrain (`train-00`, or a terrain file) with the default
    /// simulator, return, horizon and DDP settings, and the committed SIMBICON gait's
    /// demonstration it starts from: what the DDP benchmarks and tests run.
    pub fn on_terrain(name: &str) -> Result<(Self, Rollout<Steps>)> {
        let terrain = Arc::new(crate::terrain::resolve(name)?);
        let rollout = RolloutConfig::default();
        let mut problem = Self::new(
            terrain.clone(),
            SimConfig::default(),
            rollout.reward,
            rollout.steps,
        )
        .with_settings(&super::DdpSettings::default());
        let gait = crate::simbicon::Gait::committed()?;
        let demo = problem.demonstration(Simbicon::new(gait, terrain))?;
        Ok((problem, demo))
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
        mut dist: crate::ddp::LinearGaussian,
        torques: &[Vector],
    ) -> crate::ddp::LinearGaussian {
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
    pub(super) fn distribution(
        &self,
        solution: &crate::ddp::Solution<Steps>,
        temperature: f64,
    ) -> Result<crate::ddp::LinearGaussian> {
        let offsets = crate::ddp::LinearGaussian::from_solution(
            &solution.rollout,
            &solution.gains,
            temperature,
        )?;
        Ok(self.torque_distribution(offsets, &solution.rollout.aux.torques))
    }

    /// The return and success of the scoring trials `indices` of round `round` (each
    /// trial's noise is its index's, so any split of the trials gives the same ones).
    fn scoring_trials(
        &self,
        policy: &Feedback,
        indices: std::ops::Range<usize>,
        round: usize,
    ) -> Result<Vec<(f64, bool)>> {
        let stream = seeds::stream(seeds::DDP_SEED, Purpose::DdpScoring, round as u64);
        Ok(self
            .noisy_rollouts_indexed(policy, indices, stream)?
            .iter()
            .map(|t| (self.total_reward(t), t.outcome.success))
            .collect())
    }

    /// Trials of a feedback law (on top of the base feedback) under the problem's motor
    /// noise, trial `k` seeded with [`seeds::indexed`]`(stream, k)`, in parallel.
    pub fn noisy_rollouts(
        &self,
        policy: &Feedback,
        count: usize,
        stream: u64,
    ) -> Result<Vec<crate::rollout::Trajectory>> {
        self.noisy_rollouts_indexed(policy, 0..count, stream)
    }

    /// [`Self::noisy_rollouts`] for the trials `indices` alone.
    fn noisy_rollouts_indexed(
        &self,
        policy: &Feedback,
        indices: std::ops::Range<usize>,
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
        indices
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
            DynamicsModel::FiniteDifferences => self.finite_differences(rollout, false),
            DynamicsModel::ForwardDifferences => self.finite_differences(rollout, true),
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
    ) -> Result<crate::ddp::Score> {
        if self.robust_trials == 0 {
            return Ok(crate::ddp::Score {
                value: rollout.total_reward(),
                successes: 0,
            });
        }
        let trials = self.scoring_trials(policy, 0..self.robust_trials, round)?;
        Ok(crate::ddp::Score::of_trials(&trials))
    }

    /// The trials in batches of one per thread, stopping after the batch in which the
    /// candidate's failures exceed what `to_beat`'s successes allow. The line search's
    /// candidates mostly fall (on `train-01` they kept 0–20 of 32 against the nominal's
    /// 32), so most are rejected within the first batch.
    fn score_if_better(
        &self,
        policy: &Feedback,
        rollout: &Rollout<Steps>,
        round: usize,
        to_beat: &crate::ddp::Score,
    ) -> Result<crate::ddp::Verdict> {
        let verdict = |score: crate::ddp::Score, complete: bool| crate::ddp::Verdict {
            better: complete && score.improves_on(to_beat),
            score,
            complete,
        };
        if self.robust_trials == 0 {
            return Ok(verdict(self.score(policy, rollout, round)?, true));
        }
        let allowed_failures = self.robust_trials.saturating_sub(to_beat.successes);
        let batch = rayon::current_num_threads().max(1);
        let mut trials = Vec::with_capacity(self.robust_trials);
        let mut failures = 0;
        while trials.len() < self.robust_trials {
            let next = trials.len()..(trials.len() + batch).min(self.robust_trials);
            let done = self.scoring_trials(policy, next, round)?;
            failures += done.iter().filter(|t| !t.1).count();
            trials.extend(done);
            if failures > allowed_failures {
                return Ok(verdict(crate::ddp::Score::of_trials(&trials), false));
            }
        }
        Ok(verdict(crate::ddp::Score::of_trials(&trials), true))
    }

    fn quadratize(&self, rollout: &Rollout<Steps>) -> Vec<QuadraticReward> {
        let w = &self.reward;
        let base_gains = self.base_gains(rollout);
        let mut quad: Vec<QuadraticReward> = (0..rollout.actions.len())
            .map(|t| {
                let task::RewardExpansion { rx, ru, rxx, ruu } = task::reward_expansion(
                    w,
                    &state_of(&rollout.states[t]),
                    &action_of(&rollout.aux.torques[t]),
                    &self.terrain,
                );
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
    pub(super) fn total_reward(&self, trajectory: &crate::rollout::Trajectory) -> f64 {
        let prior = self.prior.as_ref().map_or(0.0, |p| {
            p.rewards(&trajectory.features, &trajectory.actions)
                .iter()
                .sum()
        });
        trajectory.total_reward() + prior
    }
}

impl BipedProblem {
    /// The torque of offset `v` at state `x` and step `t` of `rollout`: the base's
    /// feedback (SIMBICON's machine as it was at that step) plus `v`.
    pub(super) fn torque(
        &self,
        rollout: &Rollout<Steps>,
        t: usize,
        x: &Vector,
        v: &Vector,
    ) -> Vector {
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
    pub(super) fn base_gains(&self, rollout: &Rollout<Steps>) -> Option<Vec<Matrix>> {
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
}

impl BipedProblem {
    /// Adds `λ log π(u | x)`'s expansion in the offsets to `quad`: with
    /// `e = S(x) + v − μ(x)`, `J = ∂e/∂x = K^s − ∂μ/∂x` and `P = λ Σ_π⁻¹`,
    /// `r_v = −P e`, `r_x = −Jᵀ P e`, `r_vv = −P`, `r_xx ≈ −Jᵀ P J`, `r_vx = −P J`.
    pub(super) fn add_prior_expansion(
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
}
