//! The paper's evaluation protocol: several noisy trials of a controller on each
//! terrain, scored by the fraction of trials that succeed.
//!
//! # The protocol
//!
//! Each terrain gets 5 trials with fixed, different motor-noise seeds
//! ([`crate::seeds::evaluation_trial`]); the score is the fraction that succeed under
//! [`crate::task::SuccessCriterion`]. The paper reports training and test terrains; here a
//! third set, 10 validation terrains, is where every setting is chosen, so the test
//! terrains only report.
//!
//! `eval --set train|val|test` scores a checkpoint by the paper's
//! protocol; `--set train` is the run's own training terrains, read from its
//! `policy.json`. Its JSON carries the seed, the motor noise and the steps, and per
//! terrain the successes and each failed trial's number, reason (`body_contact`,
//! `trunk_tilt`, `hip_too_low`, `no_progress`), step and time.

use std::sync::Arc;

use anyhow::Result;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::rollout::{Controller, RolloutConfig, Trajectory, run_trial};
use crate::simulator::SimConfig;
use crate::task::Failure;
use crate::terrain::Terrain;

/// Success rates on the training, validation and test terrains.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Success {
    pub train: f64,
    pub val: f64,
    pub test: f64,
}

/// The most noisy trials per terrain any command runs (the paper's protocol has 5).
pub const MAX_TRIALS: usize = 1000;

/// A trial count checked before any work: at least one, at most [`MAX_TRIALS`].
pub fn check_trials(trials: usize) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=MAX_TRIALS).contains(&trials),
        "trials per terrain must be between 1 and {MAX_TRIALS}, got {trials}"
    );
    Ok(())
}

/// Results on one terrain.
#[derive(Debug, Clone, Serialize)]
pub struct TerrainReport {
    pub name: String,
    pub successes: usize,
    pub trials: usize,
    /// Mean forward speed over the successful trials, m/s (0 if none).
    pub mean_speed: f64,
    pub mean_return: f64,
    /// Each failed trial: its number, why (the first failure) and when.
    pub failures: Vec<FailedTrial>,
}

/// A trial that failed, and how.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FailedTrial {
    pub trial: usize,
    pub reason: Failure,
    pub step: usize,
    /// Seconds into the trial.
    pub time: f64,
}

/// Results over a set of terrains.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub per_terrain: Vec<TerrainReport>,
    pub success_rate: f64,
    pub trials: usize,
    /// Mean forward speed over all successful trials, m/s.
    pub mean_speed: f64,
    pub mean_return: f64,
    /// Mean of the reward's `p_y` (head height above the ground) over the steps of the
    /// successful trials, m.
    pub mean_head_height: f64,
}

impl Report {
    /// `trajectories` terrain-major, `trials` per terrain: trajectory `k` ran on
    /// `terrains[k / trials]` (by index, as two terrains may share a name).
    fn new(
        per_terrain: Vec<TerrainReport>,
        trajectories: &[Trajectory],
        terrains: &[Arc<Terrain>],
        trials_per_terrain: usize,
    ) -> Self {
        let trials = trajectories.len();
        let successes: Vec<&Trajectory> =
            trajectories.iter().filter(|t| t.outcome.success).collect();
        let mean = |xs: &mut dyn Iterator<Item = f64>, n: usize| {
            if n == 0 {
                0.0
            } else {
                xs.sum::<f64>() / n as f64
            }
        };
        Self {
            per_terrain,
            success_rate: successes.len() as f64 / trials.max(1) as f64,
            trials,
            mean_speed: mean(
                &mut successes.iter().map(|t| t.outcome.mean_speed),
                successes.len(),
            ),
            mean_return: mean(
                &mut trajectories.iter().map(Trajectory::total_reward),
                trials,
            ),
            mean_head_height: {
                let heights: Vec<f64> = trajectories
                    .iter()
                    .enumerate()
                    .filter(|(_, t)| t.outcome.success)
                    .flat_map(|(k, t)| {
                        let terrain = &terrains[k / trials_per_terrain.max(1)];
                        t.states
                            .iter()
                            .map(|s| crate::task::head_height(s, terrain))
                    })
                    .collect();
                mean(&mut heights.iter().copied(), heights.len())
            },
        }
    }

    /// The protocol's JSON report as `eval` prints it, less the model's own fields: the
    /// success rate, every terrain's results, the means, and the settings the trials ran
    /// with.
    pub fn json(
        &self,
        seed: u64,
        motor_noise: f64,
        steps: usize,
        flush_denormals: bool,
    ) -> serde_json::Map<String, serde_json::Value> {
        let serde_json::Value::Object(map) = serde_json::json!({
            "success_rate": self.success_rate,
            "trials": self.trials,
            "per_terrain": self.per_terrain,
            "mean_return": self.mean_return,
            "mean_speed": self.mean_speed,
            "mean_head_height": self.mean_head_height,
            "terrains": self.per_terrain.len(),
            "seed": seed,
            "motor_noise": motor_noise,
            "steps": steps,
            "flush_denormals": flush_denormals,
        }) else {
            unreachable!("a JSON object")
        };
        map
    }

    /// A fixed-width table, one line per terrain.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{:<12} {:>9} {:>10} {:>11}  {}\n",
            "terrain", "success", "speed m/s", "return", "failures (kind@step)"
        );
        for t in &self.per_terrain {
            let failures: Vec<String> = t
                .failures
                .iter()
                .map(|f| format!("{:?}@{}", f.reason, f.step))
                .collect();
            out += &format!(
                "{:<12} {:>5}/{:<3} {:>10.3} {:>11.1}  {}\n",
                t.name,
                t.successes,
                t.trials,
                t.mean_speed,
                t.mean_return,
                failures.join(" ")
            );
        }
        out += &format!(
            "{:<12} {:>8.1}% {:>10.3} {:>11.1}\n",
            "all",
            100.0 * self.success_rate,
            self.mean_speed,
            self.mean_return
        );
        out
    }
}

/// Runs `trials` noisy trials of a controller from `make` on every terrain, in
/// parallel, and returns the report with every trajectory (terrain-major order).
/// `make` gets the terrain: a demonstrator or a trajectory distribution may be
/// terrain-specific, a learned policy ignores it.
pub fn evaluate<C, F>(
    terrains: &[Arc<Terrain>],
    make: F,
    trials: usize,
    sim: &SimConfig,
    rollout: &RolloutConfig,
    base_seed: u64,
) -> Result<(Report, Vec<Trajectory>)>
where
    C: Controller,
    F: Fn(&Arc<Terrain>) -> C + Sync,
{
    check_trials(trials)?;
    crate::rollout::check_steps(rollout.steps)?;
    anyhow::ensure!(!terrains.is_empty(), "no terrain to evaluate on");
    let jobs: Vec<(usize, usize)> = (0..terrains.len())
        .flat_map(|t| (0..trials).map(move |k| (t, k)))
        .collect();
    let trajectories: Vec<Trajectory> = jobs
        .par_iter()
        .map(|&(t, k)| {
            let terrain = &terrains[t];
            let mut controller = make(terrain);
            run_trial(
                terrain,
                sim,
                &mut controller,
                rollout,
                crate::seeds::evaluation_trial(base_seed, &terrain.name, k),
            )
        })
        .collect::<Result<_>>()?;
    let per_terrain = terrains
        .iter()
        .enumerate()
        .map(|(t, terrain)| {
            let mine = &trajectories[t * trials..(t + 1) * trials];
            let ok: Vec<&Trajectory> = mine.iter().filter(|x| x.outcome.success).collect();
            TerrainReport {
                name: terrain.name.clone(),
                successes: ok.len(),
                trials,
                mean_speed: if ok.is_empty() {
                    0.0
                } else {
                    ok.iter().map(|x| x.outcome.mean_speed).sum::<f64>() / ok.len() as f64
                },
                mean_return: mine.iter().map(Trajectory::total_reward).sum::<f64>()
                    / trials.max(1) as f64,
                failures: mine
                    .iter()
                    .enumerate()
                    .filter_map(|(trial, x)| {
                        x.outcome.failure.map(|(reason, step)| FailedTrial {
                            trial,
                            reason,
                            step,
                            time: step as f64 * x.control_dt,
                        })
                    })
                    .collect(),
            }
        })
        .collect();
    Ok((
        Report::new(per_terrain, &trajectories, terrains, trials),
        trajectories,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simbicon::{Gait, Simbicon};
    use crate::terrain::TerrainSpec;

    /// The protocol's trials on `threads` threads: SIMBICON on two generated terrains,
    /// three noisy trials each, 150 steps.
    fn trials_on(threads: usize) -> Vec<Trajectory> {
        let terrains: Vec<Arc<Terrain>> = [11, 12]
            .map(|s| {
                Arc::new(Terrain::generate(
                    format!("t{s}"),
                    s,
                    TerrainSpec::default(),
                ))
            })
            .to_vec();
        let gait = Gait::committed().unwrap();
        let rollout = RolloutConfig {
            steps: 150,
            ..RolloutConfig::default()
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            evaluate(
                &terrains,
                |t| Simbicon::new(gait, t.clone()),
                3,
                &SimConfig::default(),
                &rollout,
                7,
            )
            .unwrap()
            .1
        })
    }

    #[test]
    fn two_terrains_of_one_name_each_give_their_own_head_heights() {
        // Two generated terrains, both named "same": the report's mean head height is
        // each trial's own terrain's, by hand.
        let terrains: Vec<Arc<Terrain>> = [21, 22]
            .map(|s| Arc::new(Terrain::generate("same", s, TerrainSpec::default())))
            .to_vec();
        assert_ne!(terrains[0].height(2.5), terrains[1].height(2.5));
        let gait = Gait::committed().unwrap();
        // 3 s: past the flat run-up, where the two terrains differ.
        let rollout = RolloutConfig {
            steps: 300,
            ..RolloutConfig::default()
        };
        let (report, trials) = evaluate(
            &terrains,
            |t| Simbicon::new(gait, t.clone()),
            2,
            &SimConfig::default(),
            &rollout,
            3,
        )
        .unwrap();
        let heights: Vec<f64> = trials
            .iter()
            .enumerate()
            .filter(|(_, t)| t.outcome.success)
            .flat_map(|(k, t)| {
                let terrain = &terrains[k / 2];
                t.states
                    .iter()
                    .map(|s| crate::task::head_height(s, terrain))
                    .collect::<Vec<_>>()
            })
            .collect();
        assert!(trials[2..].iter().any(|t| t.outcome.success));
        let want = heights.iter().sum::<f64>() / heights.len() as f64;
        assert_eq!(report.mean_head_height, want);
    }

    #[test]
    fn parallel_trials_are_the_serial_trials_bit_for_bit_on_any_number_of_threads() {
        // The trials run in parallel; each is one trial of its own terrain and seed, so
        // one thread, two threads and plain serial calls give the same trajectories.
        let (one, two) = (trials_on(1), trials_on(2));
        assert_eq!(one, two);
        let gait = Gait::committed().unwrap();
        let rollout = RolloutConfig {
            steps: 150,
            ..RolloutConfig::default()
        };
        for (k, traj) in one.iter().enumerate() {
            let seed = [11, 12][k / 3];
            let terrain = Arc::new(Terrain::generate(
                format!("t{seed}"),
                seed,
                TerrainSpec::default(),
            ));
            let serial = run_trial(
                &terrain,
                &SimConfig::default(),
                &mut Simbicon::new(gait, terrain.clone()),
                &rollout,
                crate::seeds::evaluation_trial(7, &terrain.name, k % 3),
            )
            .unwrap();
            assert_eq!(&serial, traj, "trial {k}");
        }
        // The trials differ from one another (the noise seeds do their work).
        assert_ne!(one[0].states, one[1].states);
    }
}
