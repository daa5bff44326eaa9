//! The reward breakdown: where a controller's return goes, term by term, split by how
//! its trials ended (walked, fell, stopped), and the fall rate at which walking stops
//! paying against standing still or against stopping. `bench reward` prints it; it is
//! the measurement behind the failure-aware return (experiments/results/README.md,
//! "reward breakdown").

use std::sync::Arc;

use serde::Serialize;

use crate::biped::STATE_DIM;
use crate::rollout::Trajectory;
use crate::task::{self, Failure, RewardConfig, RewardTerms};
use crate::terrain::Terrain;

/// How a trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// All its steps, no failure: a success.
    Walked,
    /// A fall: body contact, trunk tilt or the hip too low.
    Fell,
    /// Too little progress over a window.
    Stopped,
}

impl Ending {
    pub fn of(trajectory: &Trajectory) -> Ending {
        match trajectory.outcome.failure {
            None => Ending::Walked,
            Some((Failure::NoProgress, _)) => Ending::Stopped,
            Some(_) => Ending::Fell,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Ending::Walked => "walked",
            Ending::Fell => "fell",
            Ending::Stopped => "stopped",
        }
    }
}

/// Sums of the reward's terms (as costs) over some steps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TermSums {
    pub steps: usize,
    pub torque: f64,
    pub speed: f64,
    pub height: f64,
}

impl TermSums {
    fn add(&mut self, t: RewardTerms) {
        self.steps += 1;
        self.torque += t.torque;
        self.speed += t.speed;
        self.height += t.height;
    }

    fn merge(&mut self, o: &TermSums) {
        self.steps += o.steps;
        self.torque += o.torque;
        self.speed += o.speed;
        self.height += o.height;
    }

    pub fn cost(&self) -> f64 {
        self.torque + self.speed + self.height
    }

    /// The mean cost per step (0 over no steps).
    pub fn per_step(&self) -> f64 {
        if self.steps == 0 {
            0.0
        } else {
            self.cost() / self.steps as f64
        }
    }
}

/// One trial's return, taken apart.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrialBreakdown {
    pub ending: Ending,
    /// The first failure's step (`None` for a walk).
    pub failure_step: Option<usize>,
    /// The reward's own terms over the steps before the first failure.
    pub before: TermSums,
    /// The reward's own terms over the steps from the failure on, whether or not the
    /// return counts them.
    pub after: TermSums,
    /// The steps whose reward is the fixed failure cost (failure-aware return).
    pub absorbed_steps: usize,
    /// The trial's return under the config: what its rewards sum to.
    pub total: f64,
}

impl TrialBreakdown {
    /// `trajectory`'s breakdown under `config`, its terms recomputed from its states and
    /// actions on `terrain`.
    pub fn of(config: &RewardConfig, trajectory: &Trajectory, terrain: &Terrain) -> Self {
        let failure_step = trajectory.outcome.failure.map(|(_, step)| step);
        let (mut before, mut after) = (TermSums::default(), TermSums::default());
        let mut absorbed_steps = 0;
        for t in 0..trajectory.len() {
            let terms = task::reward_terms(
                config,
                &trajectory.states[t],
                &trajectory.actions[t],
                terrain,
            );
            match failure_step {
                Some(f) if t >= f => {
                    after.add(terms);
                    absorbed_steps += usize::from(config.failure_aware);
                }
                _ => before.add(terms),
            }
        }
        TrialBreakdown {
            ending: Ending::of(trajectory),
            failure_step,
            before,
            after,
            absorbed_steps,
            total: trajectory.total_reward(),
        }
    }

    /// The return rebuilt from the terms: minus the costs the return counts.
    pub fn return_from_terms(&self, config: &RewardConfig) -> f64 {
        let after = if config.failure_aware {
            self.absorbed_steps as f64 * config.failure_cost
        } else {
            self.after.cost()
        };
        -(self.before.cost() + after)
    }
}

/// The trials of one ending, summed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Group {
    pub trials: usize,
    pub before: TermSums,
    pub after: TermSums,
    pub absorbed_steps: usize,
    pub total: f64,
}

impl Group {
    fn add(&mut self, t: &TrialBreakdown) {
        self.trials += 1;
        self.before.merge(&t.before);
        self.after.merge(&t.after);
        self.absorbed_steps += t.absorbed_steps;
        self.total += t.total;
    }

    /// Mean return per trial (`None` for no trial).
    pub fn mean_return(&self) -> Option<f64> {
        (self.trials > 0).then(|| self.total / self.trials as f64)
    }
}

/// A controller's trials, broken down.
#[derive(Debug, Clone, Serialize)]
pub struct Breakdown {
    pub reward: RewardConfig,
    pub walked: Group,
    pub fell: Group,
    pub stopped: Group,
    pub trials: Vec<TrialBreakdown>,
}

impl Breakdown {
    /// `trajectories[k]` ran on `terrains[terrain_of[k]]`.
    pub fn new(
        config: &RewardConfig,
        trajectories: &[Trajectory],
        terrains: &[Arc<Terrain>],
        terrain_of: &[usize],
    ) -> Self {
        let trials: Vec<TrialBreakdown> = trajectories
            .iter()
            .zip(terrain_of)
            .map(|(t, &g)| TrialBreakdown::of(config, t, &terrains[g]))
            .collect();
        let mut out = Breakdown {
            reward: *config,
            walked: Group::default(),
            fell: Group::default(),
            stopped: Group::default(),
            trials: Vec::new(),
        };
        for t in &trials {
            match t.ending {
                Ending::Walked => out.walked.add(t),
                Ending::Fell => out.fell.add(t),
                Ending::Stopped => out.stopped.add(t),
            }
        }
        out.trials = trials;
        out
    }

    /// All trials together.
    pub fn all(&self) -> Group {
        let mut g = Group::default();
        for t in &self.trials {
            g.add(t);
        }
        g
    }

    /// The mean return of a trial that failed (fell or stopped), if any did.
    pub fn failed_mean_return(&self) -> Option<f64> {
        let n = self.fell.trials + self.stopped.trials;
        (n > 0).then(|| (self.fell.total + self.stopped.total) / n as f64)
    }
}

/// The largest fraction `p` of failed trials at which a walker still scores at least
/// `reference` per trial: `(1 − p)·walked + p·failed ≥ reference`. `Some(0)` when even
/// always walking scores below it, `Some(1)` when even always failing scores above it.
pub fn break_even_fall_rate(walked: f64, failed: f64, reference: f64) -> Option<f64> {
    if walked < reference {
        return Some(0.0);
    }
    if failed >= reference {
        return Some(1.0);
    }
    let p = (walked - reference) / (walked - failed);
    p.is_finite().then_some(p)
}

/// The trial of a body at rest in the start posture for `steps` steps with no torque: its
/// return under `config`, from its one repeated state (speed 0, the start's head
/// height). Under the failure-aware return, standing is a stop after one progress
/// window. Torque held at 0, so a lower bound on standing's cost.
pub fn standing_still(
    config: &RewardConfig,
    terrain: &Terrain,
    steps: usize,
    dt: f64,
) -> (RewardTerms, f64) {
    let mut state = task::initial_state(terrain);
    state[crate::biped::NQ..STATE_DIM].fill(0.0);
    let terms = task::reward_terms(config, &state, &task::ZERO_ACTION, terrain);
    let window = (task::SuccessCriterion::default().progress_window / dt).round() as usize;
    let total = if config.failure_aware {
        let live = window.min(steps);
        -(terms.cost() * live as f64 + config.failure_cost * (steps - live) as f64)
    } else {
        -terms.cost() * steps as f64
    };
    (terms, total)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::{Controller, Observation, RolloutConfig, run_trial};
    use crate::simulator::SimConfig;
    use crate::terrain::TerrainSpec;

    struct Flail;
    impl Controller for Flail {
        fn act(&mut self, _: &Observation) -> crate::biped::Action {
            [50.0, -30.0, 0.0, 500.0, 0.0, -250.0]
        }
    }

    fn flailing_trial(config: RewardConfig) -> (Trajectory, Arc<Terrain>) {
        let terrain = Arc::new(Terrain::generate("t", 3, TerrainSpec::default()));
        let rollout = RolloutConfig {
            steps: 300,
            reward: config,
            ..RolloutConfig::default()
        };
        let t = run_trial(&terrain, &SimConfig::default(), &mut Flail, &rollout, 1).unwrap();
        (t, terrain)
    }

    #[test]
    fn the_terms_sum_to_the_return_under_each_return() {
        for config in [
            RewardConfig::default(),
            RewardConfig {
                failure_aware: true,
                failure_cost: 25.0,
                ..RewardConfig::default()
            },
            RewardConfig {
                torque: task::TorqueTerm::Clamped,
                ..RewardConfig::default()
            },
        ] {
            let (t, terrain) = flailing_trial(config);
            let b = TrialBreakdown::of(&config, &t, &terrain);
            assert_eq!(b.ending, Ending::Fell, "{:?}", t.outcome);
            let f = b.failure_step.unwrap();
            assert_eq!(b.before.steps, f);
            assert_eq!(b.before.steps + b.after.steps, t.len());
            let rebuilt = b.return_from_terms(&config);
            assert!(
                (rebuilt - b.total).abs() < 1e-9 * b.total.abs(),
                "{}: {rebuilt} vs {}",
                config.name(),
                b.total
            );
        }
    }

    #[test]
    fn break_even_is_where_the_mixture_meets_the_reference() {
        // Walking −5000, failing −50 000, standing −7000: p = 2000 / 45 000.
        let p = break_even_fall_rate(-5000.0, -50_000.0, -7000.0).unwrap();
        assert!((p - 2000.0 / 45_000.0).abs() < 1e-15);
        let mix = (1.0 - p) * -5000.0 + p * -50_000.0;
        assert!((mix + 7000.0).abs() < 1e-9);
        assert_eq!(break_even_fall_rate(-8000.0, -50_000.0, -7000.0), Some(0.0));
        assert_eq!(break_even_fall_rate(-5000.0, -6000.0, -7000.0), Some(1.0));
    }

    #[test]
    fn standing_still_costs_the_speed_error_and_then_the_failure_cost() {
        let terrain = Terrain::generate("t", 3, TerrainSpec::default());
        let paper = RewardConfig::default();
        let (terms, total) = standing_still(&paper, &terrain, 700, 0.01);
        assert!((terms.speed - 1.44).abs() < 1e-12, "{}", terms.speed);
        assert_eq!(terms.torque, 0.0);
        assert!((total + 700.0 * terms.cost()).abs() < 1e-9);
        let aware = RewardConfig {
            failure_aware: true,
            ..paper
        };
        let (_, total) = standing_still(&aware, &terrain, 700, 0.01);
        let expected = -(100.0 * terms.cost() + 600.0 * aware.failure_cost);
        assert!((total - expected).abs() < 1e-9, "{total} vs {expected}");
    }
}
