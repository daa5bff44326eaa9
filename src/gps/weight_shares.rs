//! Where a policy's importance weights lie (issue 28's diagnosis of why GPS stays near
//! θ⁰): the share on the guiding samples, on earlier policies' samples and on the newest
//! policy's own, over the trajectory's tenths, and the effective number of samples per
//! terrain. Logged every iteration to TensorBoard, `metrics.jsonl` and `plot`.

use std::collections::BTreeMap;
use std::ops::Range;

use super::samples::{SampleSet, Source};

/// Where a policy's normalized importance weights `w_t^i` lie: on which samples, over
/// which steps, and how many samples effectively carry them. This is the diagnosis of
/// how close GPS stays to an on-policy search: a share near 1 on the newest policy's
/// own samples means the guiding samples no longer steer it.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeightShares {
    /// `1 / Σ_i (w_t^i)²` averaged over the steps and terrains (1: all weight on one
    /// sample).
    pub effective_samples: f64,
    /// The same per training terrain (by name), averaged over the steps.
    pub effective_per_terrain: BTreeMap<String, f64>,
    /// The share of the weight on the guiding samples, on the samples of the policies
    /// sampled before the newest, and on the newest policy's own samples, averaged over
    /// the steps and terrains (the three sum to 1).
    pub guiding: f64,
    pub earlier: f64,
    pub newest: f64,
    /// The three shares in each tenth of the trajectory's steps, in order.
    pub guiding_by_time: Vec<f64>,
    pub earlier_by_time: Vec<f64>,
    pub newest_by_time: Vec<f64>,
}

/// Tenths of a trajectory in [`WeightShares`]'s time profile.
pub const TIME_BINS: usize = 10;

impl WeightShares {
    /// Their names in TensorBoard and `metrics.jsonl`: `weights/{guiding,earlier,newest}`,
    /// `weights/{…}_by_time/{0..9}` (tenths of the trajectory) and
    /// `weights/effective_samples/<terrain>`.
    pub fn metrics(&self) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        for (name, total, by_time) in [
            ("guiding", self.guiding, &self.guiding_by_time),
            ("earlier", self.earlier, &self.earlier_by_time),
            ("newest", self.newest, &self.newest_by_time),
        ] {
            out.push((format!("weights/{name}"), total));
            for (bin, &v) in by_time.iter().enumerate() {
                out.push((format!("weights/{name}_by_time/{bin}"), v));
            }
        }
        for (terrain, &v) in &self.effective_per_terrain {
            out.push((format!("weights/effective_samples/{terrain}"), v));
        }
        out
    }

    /// From the weights `w` (`[steps, n]`, row-major) of the samples in `groups` (one per
    /// active terrain of `set`, all its samples in order).
    pub(super) fn of(
        w: &[f64],
        steps: usize,
        n: usize,
        groups: &[Range<usize>],
        set: &SampleSet,
    ) -> Self {
        let newest = set.policies.len().checked_sub(1);
        let mut out = WeightShares {
            guiding_by_time: vec![0.0; TIME_BINS],
            earlier_by_time: vec![0.0; TIME_BINS],
            newest_by_time: vec![0.0; TIME_BINS],
            ..Default::default()
        };
        let mut per_bin = vec![0usize; TIME_BINS];
        for (group, ts) in groups.iter().zip(set.active_terrains()) {
            let mut ess = 0.0;
            for t in 0..steps {
                let bin = t * TIME_BINS / steps;
                per_bin[bin] += 1;
                let row = &w[t * n + group.start..t * n + group.end];
                ess += 1.0 / row.iter().map(|v| v * v).sum::<f64>();
                for (i, &v) in row.iter().enumerate() {
                    let (total, by_time) = match set.sources[ts.source_of[i]] {
                        Source::Guiding(_) => (&mut out.guiding, &mut out.guiding_by_time),
                        Source::Policy(p) if Some(p) == newest => {
                            (&mut out.newest, &mut out.newest_by_time)
                        }
                        Source::Policy(_) => (&mut out.earlier, &mut out.earlier_by_time),
                    };
                    *total += v;
                    by_time[bin] += v;
                }
            }
            out.effective_per_terrain
                .insert(ts.terrain.name.clone(), ess / steps as f64);
            out.effective_samples += ess;
        }
        let cells = (steps * groups.len()) as f64;
        out.effective_samples /= cells;
        for share in [&mut out.guiding, &mut out.earlier, &mut out.newest] {
            *share /= cells;
        }
        for by_time in [
            &mut out.guiding_by_time,
            &mut out.earlier_by_time,
            &mut out.newest_by_time,
        ] {
            for (v, &count) in by_time.iter_mut().zip(&per_bin) {
                *v /= count.max(1) as f64;
            }
        }
        out
    }
}
