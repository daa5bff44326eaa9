//! DDP's KL mode: the C-step applied to a trajectory distribution itself, SIMBICON's
//! offset law `u = S(x_{1:t}) + v_t(x_t) + noise` (`ddp --kl-rounds R`).
//!
//! DDP linearizes the simulator along one noise-free rollout, and under motor noise its
//! steps make the gait fragile: the noisy score rejects almost all of them
//! (`experiments/results/ddp/README.md`). This mode improves the law where it is used,
//! from its own noisy samples, one KL-bounded step at a time, as Berkeley GPS's LQR with
//! fitted models does (`algorithm_traj_opt.py`). Each round:
//!
//! 1. N noisy samples of the accepted law on fresh noise, and of the last round's
//!    candidate on the same noise (common random numbers make the comparison paired);
//! 2. the candidate is accepted when its samples walk at least as often and their paired
//!    gain in return is above one standard error; the bound ε halves when they walk less
//!    or gain nothing, and stays when the gain is unclear;
//! 3. from the accepted law's samples that walked: the dynamics in torques fitted with
//!    the pooled prior, the law's torques (SIMBICON's replayed along each sample, plus
//!    the offset's mean) linearized by regression, the return's expansion, and the
//!    C-step at ε; the candidate is the law with its offset's mean moved by the C-step's
//!    change of the torque law. Its covariance is kept: the step moves the mean only.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Result, ensure};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use super::iteration::{LocalModel, vectors};
use super::verdict::{Verdict, returns, verdict};
use crate::ddp::LinearGaussian;
use crate::ddp::biped::guiding_samples;
use crate::rollout::{RolloutConfig, Trajectory};
use crate::seeds;
use crate::simbicon::Simbicon;
use crate::simulator::SimConfig;
use crate::terrain::Terrain;

/// What the KL mode does.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Scoring rounds; the first has no candidate, so at most `rounds − 1` steps.
    pub rounds: usize,
    /// Noisy samples of each law per round.
    pub samples: usize,
    /// The C-step's mean KL bound per step, at the start.
    pub epsilon: f64,
    /// The dynamics' and the law's fits' prior strength, in samples.
    pub strength: f64,
    /// The torque weight of the C-step's cost (none: the return's own).
    pub cost_torque_weight: Option<f64>,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            rounds: 10,
            samples: 40,
            epsilon: 0.01,
            strength: 1.0,
            cost_torque_weight: None,
        }
    }
}

impl Settings {
    pub fn validate(&self) -> Result<()> {
        ensure!(self.rounds >= 2, "the KL mode needs at least 2 rounds");
        ensure!(self.samples >= 2, "the KL mode needs at least 2 samples");
        for (name, v) in [("epsilon", self.epsilon), ("strength", self.strength)] {
            ensure!(
                v > 0.0 && v.is_finite(),
                "the KL mode's {name} must be positive"
            );
        }
        if let Some(w) = self.cost_torque_weight {
            ensure!(
                w >= 0.0 && w.is_finite(),
                "the KL mode's torque weight must be at least 0"
            );
        }
        Ok(())
    }
}

/// A law's samples in one round: how many walked and their mean return.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Scored {
    pub walked: usize,
    pub mean_return: f64,
}

impl Scored {
    fn of(samples: &[Trajectory]) -> Self {
        Self {
            walked: samples.iter().filter(|s| s.outcome.success).count(),
            mean_return: samples.iter().map(Trajectory::total_reward).sum::<f64>()
                / samples.len().max(1) as f64,
        }
    }
}

/// One round.
#[derive(Debug, Clone, Serialize)]
pub struct Round {
    pub round: usize,
    pub incumbent: Scored,
    pub candidate: Option<Scored>,
    pub accepted: bool,
    /// The bound the next candidate was solved at, and what the C-step found (none in
    /// the last round, or where fewer than 2 samples walked).
    pub epsilon: f64,
    pub eta: Option<f64>,
    pub kl: Option<f64>,
    pub predicted_gain: Option<f64>,
    pub seconds: f64,
}

/// The improved law and its rounds.
pub struct Improved {
    pub dist: LinearGaussian,
    pub rounds: Vec<Round>,
}

impl Improved {
    /// The steps taken.
    pub fn accepted(&self) -> usize {
        self.rounds.iter().filter(|r| r.accepted).count()
    }
}

/// The law's mean torques along a sample: SIMBICON's, replayed on it (none without a
/// demonstrator), plus the offset's mean.
fn law_means(
    dist: &LinearGaussian,
    terrain: &Arc<Terrain>,
    sample: &Trajectory,
) -> Vec<DVector<f64>> {
    let steps = dist.horizon().min(sample.len());
    let base = dist
        .demonstrator
        .map(|gait| Simbicon::replay(gait, terrain.clone(), sample, steps));
    (0..steps)
        .map(|t| {
            let s = base.as_ref().map_or(DVector::zeros(dist.action_dim), |b| {
                DVector::from_column_slice(&b[t][..dist.action_dim])
            });
            s + dist.mean(t, &sample.states[t])
        })
        .collect()
}

/// The candidate from the law's samples: the C-step at `epsilon` on the models fitted to
/// those that walked (none if fewer than 2 did), with its η, KL and predicted gain.
fn step(
    dist: &LinearGaussian,
    samples: &[Trajectory],
    (terrain, cost_rollout): (&Arc<Terrain>, &RolloutConfig),
    settings: &Settings,
    epsilon: f64,
) -> Result<Option<(LinearGaussian, f64, f64, f64)>> {
    let walked: Vec<&Trajectory> = samples
        .iter()
        .filter(|s| s.outcome.success && s.len() >= dist.horizon())
        .collect();
    if walked.len() < 2 {
        return Ok(None);
    }
    let means = walked.iter().map(|s| law_means(dist, terrain, s)).collect();
    let states = walked.iter().map(|s| vectors(&s.states)).collect();
    let local = LocalModel::from_means(
        &walked,
        (states, means),
        (cost_rollout, terrain),
        settings.strength,
        &|t| dist.cov(t),
    )?;
    let (solved, _) = local.c_step(epsilon)?;
    // The gain of the step the law takes: the C-step's mean with the law's own
    // covariance (the C-step's narrower one is not applied).
    let moved = super::lqg::LinearGaussianPolicy {
        cov: local.prior.cov.clone(),
        ..solved.controller.clone()
    };
    let gain = local.expected_cost(&local.prior) - local.expected_cost(&moved);
    let change: Vec<(DMatrix<f64>, DVector<f64>)> = (0..dist.horizon())
        .map(|t| {
            (
                &solved.controller.gains[t] - &local.prior.gains[t],
                &solved.controller.offsets[t] - &local.prior.offsets[t],
            )
        })
        .collect();
    Ok(Some((
        dist.with_mean_change(&change)?,
        solved.eta,
        solved.kl,
        gain,
    )))
}

/// The KL mode from `dist` on `terrain`, `report` called after every round.
pub fn improve(
    dist: &LinearGaussian,
    terrain: &Arc<Terrain>,
    (sim, rollout): (&SimConfig, &RolloutConfig),
    settings: &Settings,
    report: &mut dyn FnMut(&Round),
) -> Result<Improved> {
    settings.validate()?;
    ensure!(
        dist.horizon() == rollout.steps,
        "the law has {} steps and the rollout {}",
        dist.horizon(),
        rollout.steps
    );
    let mut cost_rollout = *rollout;
    if let Some(w) = settings.cost_torque_weight {
        cost_rollout.reward.torque_weight = w;
    }
    let mut accepted = dist.clone();
    let mut candidate: Option<LinearGaussian> = None;
    let mut epsilon = settings.epsilon;
    let mut rounds = Vec::new();
    for r in 0..settings.rounds {
        let clock = Instant::now();
        let stream = seeds::stream(seeds::DDP_SEED, seeds::Purpose::DdpKlRounds, r as u64);
        let draw = |law: &LinearGaussian| {
            guiding_samples(law, terrain, sim, rollout, settings.samples, stream)
        };
        let mut basis = draw(&accepted)?;
        let incumbent = Scored::of(&basis);
        let mut round = Round {
            round: r,
            incumbent,
            candidate: None,
            accepted: false,
            epsilon,
            eta: None,
            kl: None,
            predicted_gain: None,
            seconds: 0.0,
        };
        if let Some(c) = candidate.take() {
            let samples = draw(&c)?;
            let scored = Scored::of(&samples);
            round.candidate = Some(scored);
            match verdict(
                &returns(&samples),
                &returns(&basis),
                [scored.walked, incumbent.walked],
            ) {
                Verdict::Better => {
                    round.accepted = true;
                    accepted = c;
                    basis = samples;
                }
                Verdict::Unclear => {}
                Verdict::Worse => epsilon /= 2.0,
            }
        }
        round.epsilon = epsilon;
        if r + 1 < settings.rounds
            && let Some((next, eta, kl, gain)) = step(
                &accepted,
                &basis,
                (terrain, &cost_rollout),
                settings,
                epsilon,
            )?
        {
            candidate = Some(next);
            (round.eta, round.kl, round.predicted_gain) = (Some(eta), Some(kl), Some(gain));
        }
        round.seconds = clock.elapsed().as_secs_f64();
        report(&round);
        rounds.push(round);
    }
    Ok(Improved {
        dist: accepted,
        rounds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::biped::{ACTION_DIM, STATE_DIM};
    use crate::simbicon::Gait;

    /// SIMBICON's offset law over `h` steps with small time-varying offsets, no
    /// feedback and a noise of `std` N·m on every joint.
    fn offset_law(h: usize, std: f64) -> LinearGaussian {
        let (n, m) = (STATE_DIM, ACTION_DIM);
        LinearGaussian {
            state_dim: n,
            action_dim: m,
            states: vec![vec![0.0; n]; h],
            actions: (0..h)
                .map(|t| {
                    (0..m)
                        .map(|i| 0.5 * (((t + 3 * i) % 5) as f64 - 2.0))
                        .collect()
                })
                .collect(),
            gains: vec![vec![0.0; m * n]; h],
            cov_chol: (0..h)
                .map(|_| {
                    let mut l = vec![0.0; m * m];
                    for i in 0..m {
                        l[i * m + i] = std;
                    }
                    l
                })
                .collect(),
            demonstrator: Some(Gait::committed().unwrap()),
        }
    }

    #[test]
    fn the_laws_mean_torques_are_those_its_controller_commands_without_noise() {
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let dist = offset_law(80, 1.0);
        let rollout = RolloutConfig {
            steps: 80,
            ..RolloutConfig::default()
        };
        let played =
            crate::ddp::biped::mean_trajectory(&dist, &terrain, &SimConfig::default(), &rollout)
                .unwrap();
        assert_eq!(played.len(), 80);
        let means = law_means(&dist, &terrain, &played);
        for (t, u) in means.iter().enumerate() {
            for i in 0..ACTION_DIM {
                assert!(
                    (u[i] - played.actions[t][i]).abs() < 1e-9,
                    "step {t}, joint {i}: {} against {}",
                    u[i],
                    played.actions[t][i]
                );
            }
        }
    }

    #[test]
    fn a_round_steps_within_its_bound_and_moves_the_mean_only() {
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let h = 60;
        let dist = offset_law(h, 5.0);
        let rollout = RolloutConfig {
            steps: h,
            ..RolloutConfig::default()
        };
        let settings = Settings {
            rounds: 3,
            samples: 6,
            ..Settings::default()
        };
        let run = || {
            let mut seen = Vec::new();
            let improved = improve(
                &dist,
                &terrain,
                (&SimConfig::default(), &rollout),
                &settings,
                &mut |r| seen.push(r.round),
            )
            .unwrap();
            (improved, seen)
        };
        let (improved, seen) = run();
        assert_eq!(seen, vec![0, 1, 2]);
        let first = &improved.rounds[0];
        let kl = first.kl.expect("these short trials walk, so round 0 steps");
        assert!(
            (kl - settings.epsilon).abs() < 0.1 * settings.epsilon,
            "KL {kl}"
        );
        assert!(first.candidate.is_none() && !first.accepted);
        assert!(
            improved.rounds[2].kl.is_none(),
            "the last round solves nothing"
        );
        for t in 0..h {
            assert_eq!(improved.dist.cov(t), dist.cov(t));
            assert_eq!(improved.dist.states[t], dist.states[t]);
        }
        // Seeded: the same rounds again.
        let (again, _) = run();
        assert_eq!(again.dist, improved.dist);
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(Settings::default().validate().is_ok());
        let bad = [
            Settings {
                rounds: 1,
                ..Settings::default()
            },
            Settings {
                samples: 1,
                ..Settings::default()
            },
            Settings {
                epsilon: 0.0,
                ..Settings::default()
            },
            Settings {
                strength: f64::NAN,
                ..Settings::default()
            },
            Settings {
                cost_torque_weight: Some(-1.0),
                ..Settings::default()
            },
        ];
        for s in bad {
            assert!(s.validate().is_err(), "{s:?}");
        }
    }
}
