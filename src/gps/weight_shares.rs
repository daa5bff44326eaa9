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

/// What drew a sample, as [`WeightShares`] counts it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Drawn {
    Guiding,
    Earlier,
    Newest,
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
        let terrains: Vec<(&str, Vec<Drawn>)> = set
            .active_terrains()
            .map(|ts| {
                let drawn = ts
                    .source_of
                    .iter()
                    .map(|&s| match set.sources[s] {
                        Source::Guiding(_) => Drawn::Guiding,
                        Source::Policy(p) if Some(p) == newest => Drawn::Newest,
                        Source::Policy(_) => Drawn::Earlier,
                    })
                    .collect();
                (ts.terrain.name.as_str(), drawn)
            })
            .collect();
        Self::from_weights(w, steps, n, groups, &terrains)
    }

    /// The shares of the weights `w` (`[steps, n]`, row-major) of the samples in
    /// `groups`, one group per terrain, named and with each sample's source as
    /// `terrains` gives them.
    fn from_weights(
        w: &[f64],
        steps: usize,
        n: usize,
        groups: &[Range<usize>],
        terrains: &[(&str, Vec<Drawn>)],
    ) -> Self {
        let mut out = WeightShares {
            guiding_by_time: vec![0.0; TIME_BINS],
            earlier_by_time: vec![0.0; TIME_BINS],
            newest_by_time: vec![0.0; TIME_BINS],
            ..Default::default()
        };
        let mut per_bin = vec![0usize; TIME_BINS];
        for (group, (name, drawn)) in groups.iter().zip(terrains) {
            let mut ess = 0.0;
            for t in 0..steps {
                let bin = t * TIME_BINS / steps;
                per_bin[bin] += 1;
                let row = &w[t * n + group.start..t * n + group.end];
                ess += 1.0 / row.iter().map(|v| v * v).sum::<f64>();
                for (i, &v) in row.iter().enumerate() {
                    let (total, by_time) = match drawn[i] {
                        Drawn::Guiding => (&mut out.guiding, &mut out.guiding_by_time),
                        Drawn::Newest => (&mut out.newest, &mut out.newest_by_time),
                        Drawn::Earlier => (&mut out.earlier, &mut out.earlier_by_time),
                    };
                    *total += v;
                    by_time[bin] += v;
                }
            }
            out.effective_per_terrain
                .insert(name.to_string(), ess / steps as f64);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_and_effective_samples_are_the_hand_computed_ones() {
        // Two terrains over 20 steps (two per tenth). Terrain a: a guiding sample, an
        // earlier policy's and the newest's, weighted 0.5 / 0.25 / 0.25 in the first half
        // and 0 / 0 / 1 after; terrain b: the newest's two samples, 0.5 each throughout.
        let steps = 20;
        let n = 5;
        let mut w = vec![0.0; steps * n];
        for t in 0..steps {
            let a = if t < 10 {
                [0.5, 0.25, 0.25]
            } else {
                [0.0, 0.0, 1.0]
            };
            w[t * n..t * n + 3].copy_from_slice(&a);
            w[t * n + 3] = 0.5;
            w[t * n + 4] = 0.5;
        }
        use Drawn::*;
        let terrains = [
            ("a", vec![Guiding, Earlier, Newest]),
            ("b", vec![Newest, Newest]),
        ];
        let s = WeightShares::from_weights(&w, steps, n, &[0..3, 3..5], &terrains);
        // Averaged over 40 (terrain, step) cells: guiding 10 × 0.5, earlier 10 × 0.25.
        assert!((s.guiding - 5.0 / 40.0).abs() < 1e-12, "{s:?}");
        assert!((s.earlier - 2.5 / 40.0).abs() < 1e-12, "{s:?}");
        assert!((s.newest - 32.5 / 40.0).abs() < 1e-12, "{s:?}");
        // By tenth: the first five tenths average a's (0.5, 0.25, 0.25) with b's (0, 0, 1).
        for bin in 0..TIME_BINS {
            let (g, e, nw) = if bin < 5 {
                (0.25, 0.125, 0.625)
            } else {
                (0.0, 0.0, 1.0)
            };
            assert!(
                (s.guiding_by_time[bin] - g).abs() < 1e-12,
                "bin {bin}: {s:?}"
            );
            assert!(
                (s.earlier_by_time[bin] - e).abs() < 1e-12,
                "bin {bin}: {s:?}"
            );
            assert!(
                (s.newest_by_time[bin] - nw).abs() < 1e-12,
                "bin {bin}: {s:?}"
            );
        }
        // 1 / Σw²: a's first half 1 / 0.375 = 8/3, its second half 1; b's 2.
        let a = (10.0 * 8.0 / 3.0 + 10.0) / 20.0;
        assert!((s.effective_per_terrain["a"] - a).abs() < 1e-12, "{s:?}");
        assert!((s.effective_per_terrain["b"] - 2.0).abs() < 1e-12, "{s:?}");
        assert!(
            (s.effective_samples - (a + 2.0) / 2.0).abs() < 1e-12,
            "{s:?}"
        );
    }
}
