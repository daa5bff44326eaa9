//! The sample set of GPS and the density it was drawn from.
//!
//! Every sample of a terrain is treated as drawn from the equal-count mixture of all
//! the distributions that produced samples there — the DDP distributions (the first
//! from the demonstration, then one per adaptive guiding step) and each policy sampled
//! so far:
//! `log q(ζ_{1:t}) = logsumexp_j(log n_j + log q_j(ζ_{1:t})) − log Σ_j n_j`.
//! Each sample keeps its cumulative log density under every source, so adding a source
//! costs one pass of it over the samples.

use std::ops::Range;
use std::sync::Arc;

use anyhow::{Result, ensure};
use burn::tensor::Device;
use rayon::prelude::*;

use super::objective::ImportanceBatch;
use crate::ddp::LinearGaussian;
use crate::policy::{Policy, TrajectoryBatch};
use crate::rollout::Trajectory;
use crate::terrain::Terrain;

/// Trajectories evaluated by a policy at once (bounds the memory of a forward pass).
const CHUNK: usize = 256;

/// What drew a source's samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// Each terrain's `g`-th DDP distribution ([`TerrainSamples::guiding`]).
    Guiding(usize),
    /// [`SampleSet::policies`]`[p]`, on every terrain.
    Policy(usize),
}

/// One terrain's samples.
pub struct TerrainSamples {
    pub terrain: Arc<Terrain>,
    /// The terrain's DDP distributions in the order they joined.
    pub guiding: Vec<LinearGaussian>,
    pub samples: Vec<Trajectory>,
    /// The source (index into [`SampleSet::sources`]) each sample was drawn from.
    pub source_of: Vec<usize>,
    /// How many samples each source drew here.
    pub counts: Vec<usize>,
    /// `cum_log_density[i][j][t]` = `log q_j(ζ^i_{1:t+1})`.
    cum_log_density: Vec<Vec<Vec<f64>>>,
}

fn cumulative(values: impl IntoIterator<Item = f64>) -> Vec<f64> {
    let mut acc = 0.0;
    values
        .into_iter()
        .map(|v| {
            acc += v;
            acc
        })
        .collect()
}

impl TerrainSamples {
    /// `log q(ζ^i_{1:t})` for every step of sample `i`.
    pub fn log_q(&self, i: usize) -> Vec<f64> {
        let total: usize = self.counts.iter().sum();
        let log_n: Vec<f64> = self.counts.iter().map(|&n| (n as f64).ln()).collect();
        let rows = &self.cum_log_density[i];
        let steps = rows[0].len();
        (0..steps)
            .map(|t| {
                let terms = rows
                    .iter()
                    .zip(&log_n)
                    .filter(|(_, ln)| ln.is_finite())
                    .map(|(r, ln)| r[t] + ln);
                log_sum_exp(terms) - (total as f64).ln()
            })
            .collect()
    }

    /// Cumulative log densities of trajectories under the terrain's `g`-th DDP
    /// distribution, in parallel.
    fn guiding_log_density(&self, g: usize, trajs: &[&Trajectory], steps: usize) -> Vec<Vec<f64>> {
        trajs
            .par_iter()
            .map(|traj| cumulative(self.guiding[g].log_density(traj, &self.terrain, steps)))
            .collect()
    }
}

fn log_sum_exp(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = values.clone().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + values.map(|v| (v - m).exp()).sum::<f64>().ln()
}

/// Cumulative `log π(u_{1:t} | x_{1:t})` of each trajectory under `policy`.
pub fn policy_log_density(
    policy: &Policy,
    trajectories: &[&Trajectory],
    steps: usize,
    device: &Device,
) -> Result<Vec<Vec<f64>>> {
    let mut out = Vec::with_capacity(trajectories.len());
    for chunk in trajectories.chunks(CHUNK) {
        let batch = TrajectoryBatch::new(chunk, steps, &policy.normalization, device)?;
        for row in policy.log_prob_values(&batch) {
            ensure!(
                row.iter().all(|v| v.is_finite()),
                "the policy's log-likelihood of a sample is not finite"
            );
            out.push(cumulative(row));
        }
    }
    Ok(out)
}

/// One terrain's DDP distribution and the guiding samples drawn from it.
pub type Guiding = (Arc<Terrain>, LinearGaussian, Vec<Trajectory>);

/// All samples of a GPS run, terrain by terrain, with the sources that drew them.
pub struct SampleSet {
    pub terrains: Vec<TerrainSamples>,
    /// Every source in the order it joined (source 0 is DDP from the demonstrations).
    pub sources: Vec<Source>,
    /// The sampled policies, in order.
    pub policies: Vec<Policy>,
    pub steps: usize,
    /// The terrains GPS trains on now (all of them but in a curriculum's early stages,
    /// [`super::curriculum`]): the working set, Φ, the estimates and new on-policy
    /// samples cover these.
    pub active: Vec<bool>,
    /// Whether a failure absorbs (the failure-aware return): from a sample's first
    /// failure on its rewards are the fixed failure cost, so its importance weight stops
    /// there too ([`ImportanceBatch::live`]).
    pub absorbing_failures: bool,
}

impl SampleSet {
    /// The set after the guiding samples: one DDP source per terrain.
    pub fn new(guiding: Vec<Guiding>, steps: usize) -> Self {
        let terrains: Vec<TerrainSamples> = guiding
            .into_iter()
            .map(|(terrain, ddp, samples)| {
                let mut ts = TerrainSamples {
                    terrain,
                    guiding: vec![ddp],
                    counts: vec![samples.len()],
                    source_of: vec![0; samples.len()],
                    cum_log_density: Vec::new(),
                    samples: Vec::new(),
                };
                let refs: Vec<&Trajectory> = samples.iter().collect();
                ts.cum_log_density = ts
                    .guiding_log_density(0, &refs, steps)
                    .into_iter()
                    .map(|row| vec![row])
                    .collect();
                ts.samples = samples;
                ts
            })
            .collect();
        let active = vec![true; terrains.len()];
        Self {
            terrains,
            sources: vec![Source::Guiding(0)],
            policies: Vec::new(),
            steps,
            active,
            absorbing_failures: false,
        }
    }

    /// The set with failures absorbing or not ([`Self::absorbing_failures`]).
    pub fn with_absorbing_failures(mut self, absorbing: bool) -> Self {
        self.absorbing_failures = absorbing;
        self
    }

    /// Makes the terrains named in `names` the active ones (all others inactive).
    pub fn activate(&mut self, names: &[String]) -> Result<()> {
        for name in names {
            ensure!(
                self.terrains.iter().any(|t| &t.terrain.name == name),
                "the curriculum names {name}, which is not a training terrain of this run"
            );
        }
        self.active = self
            .terrains
            .iter()
            .map(|t| names.contains(&t.terrain.name))
            .collect();
        Ok(())
    }

    /// The active terrains' samples, in terrain order.
    pub fn active_terrains(&self) -> impl Iterator<Item = &TerrainSamples> {
        self.terrains
            .iter()
            .zip(&self.active)
            .filter(|(_, a)| **a)
            .map(|(t, _)| t)
    }

    /// On-policy samples in the set, over all terrains.
    pub fn on_policy_count(&self) -> usize {
        self.terrains
            .iter()
            .map(|ts| {
                (0..ts.samples.len())
                    .filter(|&i| !self.is_guiding(ts, i))
                    .count()
            })
            .sum()
    }

    /// The plain mean of `value` over the samples drawn by policies `a` and over those
    /// drawn by policies `b` (indices into [`Self::policies`]): per active terrain where
    /// both drew, the mean over each one's samples, then the mean over those terrains.
    /// `None` when no terrain has samples of both.
    pub fn own_means(
        &self,
        a: &[usize],
        b: &[usize],
        value: impl Fn(&Trajectory) -> f64,
    ) -> Option<(f64, f64)> {
        let mean_of = |ts: &TerrainSamples, policies: &[usize]| {
            let values: Vec<f64> = (0..ts.samples.len())
                .filter(|&i| {
                    matches!(self.sources[ts.source_of[i]], Source::Policy(p) if policies.contains(&p))
                })
                .map(|i| value(&ts.samples[i]))
                .collect();
            (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
        };
        let pairs: Vec<(f64, f64)> = self
            .active_terrains()
            .filter_map(|ts| Some((mean_of(ts, a)?, mean_of(ts, b)?)))
            .collect();
        let n = pairs.len() as f64;
        (!pairs.is_empty()).then(|| {
            let (sa, sb) = pairs
                .iter()
                .fold((0.0, 0.0), |(x, y), (pa, pb)| (x + pa, y + pb));
            (sa / n, sb / n)
        })
    }

    /// How many terrains are active.
    pub fn active_count(&self) -> usize {
        self.active.iter().filter(|a| **a).count()
    }

    pub fn len(&self) -> usize {
        self.terrains.iter().map(|t| t.samples.len()).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether sample `i` of terrain `ts` came from a DDP distribution.
    pub fn is_guiding(&self, ts: &TerrainSamples, i: usize) -> bool {
        matches!(self.sources[ts.source_of[i]], Source::Guiding(_))
    }

    /// Adds `policy` as a new mixture source with the samples it drew on each terrain
    /// (`new_samples[g]` for terrain `g`), and recomputes every density it touches.
    pub fn add_policy(
        &mut self,
        policy: Policy,
        new_samples: Vec<Vec<Trajectory>>,
        device: &Device,
    ) -> Result<()> {
        self.check_terrains(&new_samples)?;
        // The new source's density of every existing sample.
        let existing: Vec<&Trajectory> = self
            .terrains
            .iter()
            .flat_map(|t| t.samples.iter())
            .collect();
        let mut rows = policy_log_density(&policy, &existing, self.steps, device)?.into_iter();
        for ts in &mut self.terrains {
            for cum in &mut ts.cum_log_density {
                cum.push(rows.next().expect("one row per sample"));
            }
        }
        self.sources.push(Source::Policy(self.policies.len()));
        self.policies.push(policy);
        self.append(new_samples, device)
    }

    /// Adds each terrain's new DDP distribution (`distributions[g]` for terrain `g`) as
    /// one new mixture source, with the guiding samples it drew there.
    pub fn add_guiding(
        &mut self,
        distributions: Vec<LinearGaussian>,
        new_samples: Vec<Vec<Trajectory>>,
        device: &Device,
    ) -> Result<()> {
        self.check_terrains(&new_samples)?;
        ensure!(
            distributions.len() == self.terrains.len(),
            "{} distributions for {} terrains",
            distributions.len(),
            self.terrains.len()
        );
        let g = self.terrains[0].guiding.len();
        let steps = self.steps;
        for (ts, dist) in self.terrains.iter_mut().zip(distributions) {
            ts.guiding.push(dist);
            let existing: Vec<&Trajectory> = ts.samples.iter().collect();
            let rows = ts.guiding_log_density(g, &existing, steps);
            for (cum, row) in ts.cum_log_density.iter_mut().zip(rows) {
                cum.push(row);
            }
        }
        self.sources.push(Source::Guiding(g));
        self.append(new_samples, device)
    }

    fn check_terrains(&self, new_samples: &[Vec<Trajectory>]) -> Result<()> {
        ensure!(
            new_samples.len() == self.terrains.len(),
            "new samples for {} terrains, the set has {}",
            new_samples.len(),
            self.terrains.len()
        );
        Ok(())
    }

    /// Appends the newest source's samples with their densities under every source.
    fn append(&mut self, new_samples: Vec<Vec<Trajectory>>, device: &Device) -> Result<()> {
        let steps = self.steps;
        let source = self.sources.len() - 1;
        let fresh: Vec<&Trajectory> = new_samples.iter().flatten().collect();
        let mut per_policy: Vec<std::vec::IntoIter<Vec<f64>>> = self
            .policies
            .iter()
            .map(|p| policy_log_density(p, &fresh, steps, device).map(Vec::into_iter))
            .collect::<Result<_>>()?;
        for (ts, samples) in self.terrains.iter_mut().zip(new_samples) {
            ts.counts.push(samples.len());
            let refs: Vec<&Trajectory> = samples.iter().collect();
            let mut guiding: Vec<std::vec::IntoIter<Vec<f64>>> = (0..ts.guiding.len())
                .map(|g| ts.guiding_log_density(g, &refs, steps).into_iter())
                .collect();
            for s in samples {
                let rows = self
                    .sources
                    .iter()
                    .map(|src| match *src {
                        Source::Guiding(g) => guiding[g].next().expect("row"),
                        Source::Policy(p) => per_policy[p].next().expect("row"),
                    })
                    .collect();
                ts.cum_log_density.push(rows);
                ts.samples.push(s);
                ts.source_of.push(source);
            }
        }
        Ok(())
    }

    /// The samples `selection[g]` of each terrain `g`, in the order of their columns,
    /// and the importance-sampling inputs of the objective.
    pub fn importance(
        &self,
        selection: &[Vec<usize>],
        device: &Device,
    ) -> Result<(Vec<&Trajectory>, ImportanceBatch)> {
        let mut trajectories = Vec::new();
        let mut log_q = Vec::new();
        let mut rewards = Vec::new();
        let mut live_steps = Vec::new();
        let mut groups: Vec<Range<usize>> = Vec::new();
        for (ts, chosen) in self.terrains.iter().zip(selection) {
            let start = trajectories.len();
            for &i in chosen {
                let sample = &ts.samples[i];
                let mut row = ts.log_q(i);
                let live = self.live_steps(sample);
                // After an absorbing failure the sample's density stops growing: the
                // actions taken in the absorbing state do not change its return.
                if live < row.len() {
                    let frozen = row[live - 1];
                    row[live..].fill(frozen);
                }
                trajectories.push(sample);
                log_q.push(row);
                rewards.push(sample.rewards.as_slice());
                live_steps.push(live);
            }
            if trajectories.len() > start {
                groups.push(start..trajectories.len());
            }
        }
        let mut importance = ImportanceBatch::new(&log_q, &rewards, self.steps, groups, device)?;
        if self.absorbing_failures {
            importance = importance.with_live_steps(&live_steps, device);
        }
        Ok((trajectories, importance))
    }

    /// The steps of `sample` whose actions its return depends on: up to and including
    /// the one that led to its first failure when failures absorb, else all of them.
    pub fn live_steps(&self, sample: &Trajectory) -> usize {
        match sample.outcome.failure {
            Some((_, step)) if self.absorbing_failures => step.clamp(1, self.steps),
            _ => self.steps,
        }
    }

    /// [`Self::importance`] with the samples as one network batch.
    pub fn batch(
        &self,
        selection: &[Vec<usize>],
        policy: &Policy,
        device: &Device,
    ) -> Result<(TrajectoryBatch, ImportanceBatch)> {
        let (trajectories, importance) = self.importance(selection, device)?;
        let batch = TrajectoryBatch::new(&trajectories, self.steps, &policy.normalization, device)?;
        Ok((batch, importance))
    }

    /// [`Self::importance`] with each terrain's samples as a network batch cut into
    /// `parts` ([`TrajectoryBatch::split`]), one terrain after another: the whole batch
    /// never exists at once.
    pub fn terrain_batches(
        &self,
        selection: &[Vec<usize>],
        policy: &Policy,
        parts: usize,
        device: &Device,
    ) -> Result<(Vec<Vec<TrajectoryBatch>>, ImportanceBatch)> {
        let (trajectories, importance) = self.importance(selection, device)?;
        let batches = importance
            .groups
            .iter()
            .map(|g| {
                let terrain = &trajectories[g.clone()];
                let batch =
                    TrajectoryBatch::new(terrain, self.steps, &policy.normalization, device)?;
                Ok(batch.split(parts))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok((batches, importance))
    }

    /// Every sample of every active terrain (none of the others).
    pub fn everything(&self) -> Vec<Vec<usize>> {
        self.terrains
            .iter()
            .zip(&self.active)
            .map(|(t, &a)| {
                if a {
                    (0..t.samples.len()).collect()
                } else {
                    Vec::new()
                }
            })
            .collect()
    }
}
