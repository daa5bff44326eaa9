//! The sample set of GPS and the density it was drawn from.
//!
//! Every sample of a terrain is treated as drawn from the equal-count mixture of all
//! the distributions that produced samples there — the DDP distribution and each
//! policy sampled so far:
//! `log q(ζ_{1:t}) = logsumexp_j(log n_j + log q_j(ζ_{1:t})) − log Σ_j n_j`.
//! Each sample keeps its cumulative log density under every source, so adding a source
//! costs one pass of the new policy over the samples.

use std::ops::Range;
use std::sync::Arc;

use anyhow::{Result, ensure};
use burn::tensor::Device;

use super::objective::ImportanceBatch;
use crate::ddp::LinearGaussian;
use crate::policy::{Policy, TrajectoryBatch};
use crate::rollout::Trajectory;
use crate::terrain::Terrain;

/// Trajectories evaluated by a policy at once (bounds the memory of a forward pass).
const CHUNK: usize = 256;

/// One terrain's samples.
pub struct TerrainSamples {
    pub terrain: Arc<Terrain>,
    pub ddp: LinearGaussian,
    pub samples: Vec<Trajectory>,
    /// How many samples each source drew here (source 0 is DDP, source k the k-th
    /// sampled policy).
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

    fn ddp_log_density(&self, traj: &Trajectory, steps: usize) -> Vec<f64> {
        cumulative(self.ddp.log_density(traj, &self.terrain, steps))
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

/// All samples of a GPS run, terrain by terrain, with the policies that drew them.
pub struct SampleSet {
    pub terrains: Vec<TerrainSamples>,
    /// The sampled policies, in order (source `k + 1` is `policies[k]`).
    pub policies: Vec<Policy>,
    pub steps: usize,
}

impl SampleSet {
    /// The set after the guiding samples: one DDP source per terrain.
    pub fn new(
        guiding: Vec<(Arc<Terrain>, LinearGaussian, Vec<Trajectory>)>,
        steps: usize,
    ) -> Self {
        let terrains = guiding
            .into_iter()
            .map(|(terrain, ddp, samples)| {
                let mut ts = TerrainSamples {
                    terrain,
                    ddp,
                    counts: vec![samples.len()],
                    cum_log_density: Vec::new(),
                    samples: Vec::new(),
                };
                ts.cum_log_density = samples
                    .iter()
                    .map(|s| vec![ts.ddp_log_density(s, steps)])
                    .collect();
                ts.samples = samples;
                ts
            })
            .collect();
        Self {
            terrains,
            policies: Vec::new(),
            steps,
        }
    }

    pub fn len(&self) -> usize {
        self.terrains.iter().map(|t| t.samples.len()).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Adds `policy` as a new mixture source with the samples it drew on each terrain
    /// (`new_samples[g]` for terrain `g`), and recomputes every density it touches.
    pub fn add_policy(
        &mut self,
        policy: Policy,
        new_samples: Vec<Vec<Trajectory>>,
        device: &Device,
    ) -> Result<()> {
        ensure!(
            new_samples.len() == self.terrains.len(),
            "new samples for {} terrains, the set has {}",
            new_samples.len(),
            self.terrains.len()
        );
        let steps = self.steps;
        // The new source's density of every existing sample.
        let existing: Vec<&Trajectory> = self
            .terrains
            .iter()
            .flat_map(|t| t.samples.iter())
            .collect();
        let mut new_rows = policy_log_density(&policy, &existing, steps, device)?.into_iter();
        for ts in &mut self.terrains {
            for rows in &mut ts.cum_log_density {
                rows.push(new_rows.next().expect("one row per sample"));
            }
        }
        // Every source's density of the new samples.
        let fresh: Vec<&Trajectory> = new_samples.iter().flatten().collect();
        let mut per_policy: Vec<std::vec::IntoIter<Vec<f64>>> = self
            .policies
            .iter()
            .chain(std::iter::once(&policy))
            .map(|p| policy_log_density(p, &fresh, steps, device).map(Vec::into_iter))
            .collect::<Result<_>>()?;
        for (ts, samples) in self.terrains.iter_mut().zip(new_samples) {
            ts.counts.push(samples.len());
            for s in samples {
                let mut rows = vec![ts.ddp_log_density(&s, steps)];
                rows.extend(per_policy.iter_mut().map(|it| it.next().expect("row")));
                ts.cum_log_density.push(rows);
                ts.samples.push(s);
            }
        }
        self.policies.push(policy);
        Ok(())
    }

    /// The samples `selection[g]` of each terrain `g` as a network batch and the
    /// importance-sampling inputs of the objective.
    pub fn batch(
        &self,
        selection: &[Vec<usize>],
        policy: &Policy,
        device: &Device,
    ) -> Result<(TrajectoryBatch, ImportanceBatch)> {
        let mut trajectories = Vec::new();
        let mut log_q = Vec::new();
        let mut rewards = Vec::new();
        let mut groups: Vec<Range<usize>> = Vec::new();
        for (ts, chosen) in self.terrains.iter().zip(selection) {
            let start = trajectories.len();
            for &i in chosen {
                trajectories.push(&ts.samples[i]);
                log_q.push(ts.log_q(i));
                rewards.push(ts.samples[i].rewards.clone());
            }
            if trajectories.len() > start {
                groups.push(start..trajectories.len());
            }
        }
        let batch = TrajectoryBatch::new(&trajectories, self.steps, &policy.normalization, device)?;
        let importance = ImportanceBatch::new(&log_q, &rewards, self.steps, groups, device)?;
        Ok((batch, importance))
    }

    /// Every sample of every terrain.
    pub fn everything(&self) -> Vec<Vec<usize>> {
        self.terrains
            .iter()
            .map(|t| (0..t.samples.len()).collect())
            .collect()
    }
}
