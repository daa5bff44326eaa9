//! Every random stream of the project, derived in one place.
//!
//! A stream is named by the run's seed, its [`Purpose`] and an index (the GPS iteration,
//! the DAgger round, the DDP round, …); one trial of a stream on a terrain gets its
//! motor-noise seed from the stream, the terrain's name and the trial's number, and a
//! stochastic controller in that trial draws from [`controller`] of that seed. Every
//! derivation goes through SplitMix64's finalizer, so streams of different purposes,
//! indices or run seeds share no structure.
//!
//! Evaluation is the one exception on purpose: its trials do not depend on the run
//! (every controller, trained by any run, meets the same noise on the same trial, so
//! their success rates are comparable), and [`evaluation_trial`] keeps the formula the
//! committed results were measured with. The tests show it shares no seed with any
//! training stream.
//!
//! # What the scheme covers
//!
//! Every random stream — guiding samples, on-policy samples, θ*'s resamples,
//! working sets, DAgger trials, minibatches, network initialization, DDP's scoring
//! trials and its least-squares rollouts — is derived here from (run seed,
//! purpose, index) through SplitMix64, and each trial's motor noise from its stream, the
//! terrain and the trial number. Evaluation trials depend on none of that, so every
//! controller meets the same noise on the same trial; a test enumerates 2.6 million
//! training seeds (4 run seeds, every purpose, 12 indices, 30 terrains, 100 trials) and
//! finds none of them among the evaluation seeds.

/// What a random stream is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Purpose {
    /// Guiding samples drawn from DDP's distributions (index 0).
    GuidingSamples,
    /// On-policy samples of the policy sampled `index`-th time: 0 the initialization,
    /// `k` the candidate of GPS iteration `k`.
    OnPolicySamples,
    /// Samples of θ* after GPS iteration `index` was rejected.
    ResampleBest,
    /// The working set S_k of GPS iteration `index`.
    WorkingSet,
    /// The trials DAgger's network drives before round `index` (`rounds + 1`: the check
    /// of the last round's network).
    DaggerTrials,
    /// The minibatches of a supervised fit: index 0 the initialization, `r` DAgger
    /// round `r`.
    Minibatches,
    /// The network's initial weights (index 0).
    NetworkInit,
    /// DDP's noisy scoring trials of round `index` (run seed [`DDP_SEED`]).
    DdpScoring,
    /// The noisy rollouts a least-squares dynamics model is fitted to (index 0, run
    /// seed [`DDP_SEED`]; index 1: `bench dynamics`'s held-out rollouts).
    DdpDynamicsFit,
    /// Dropout's masks in the optimization of Φ in GPS iteration `index` (0: a
    /// supervised fit by LBFGS on the whole batch).
    Dropout,
    /// The samples of DDP's KL mode in round `index` (run seed [`DDP_SEED`]).
    DdpKlRounds,
}

impl Purpose {
    pub const ALL: [Purpose; 11] = [
        Purpose::GuidingSamples,
        Purpose::OnPolicySamples,
        Purpose::ResampleBest,
        Purpose::WorkingSet,
        Purpose::DaggerTrials,
        Purpose::Minibatches,
        Purpose::NetworkInit,
        Purpose::DdpScoring,
        Purpose::DdpDynamicsFit,
        Purpose::Dropout,
        Purpose::DdpKlRounds,
    ];

    fn tag(self) -> u64 {
        fnv1a(match self {
            Purpose::GuidingSamples => "guiding-samples",
            Purpose::OnPolicySamples => "on-policy-samples",
            Purpose::ResampleBest => "resample-best",
            Purpose::WorkingSet => "working-set",
            Purpose::DaggerTrials => "dagger-trials",
            Purpose::Minibatches => "minibatches",
            Purpose::NetworkInit => "network-init",
            Purpose::DdpScoring => "ddp-scoring",
            Purpose::DdpDynamicsFit => "ddp-dynamics-fit",
            Purpose::Dropout => "dropout",
            Purpose::DdpKlRounds => "ddp-kl-rounds",
        })
    }
}

/// DDP's distributions belong to a terrain, not to a run (every run reuses them from
/// the cache), so their streams have a seed of their own.
pub const DDP_SEED: u64 = 0;

/// The seed of stream (`run`, `purpose`, `index`).
pub fn stream(run: u64, purpose: Purpose, index: u64) -> u64 {
    mix(mix(mix(0x6770_735f_6269_7064, run), purpose.tag()), index)
}

/// The motor-noise seed of trial `trial` of `stream` on terrain `terrain`.
pub fn trial(stream: u64, terrain: &str, trial: usize) -> u64 {
    mix(mix(stream, fnv1a(terrain)), trial as u64)
}

/// The seed of `index`-th draw of a stream that needs no terrain (DDP's rollouts on its
/// own terrain, a minibatch generator).
pub fn indexed(stream: u64, index: u64) -> u64 {
    mix(stream, index)
}

/// The seed of a stochastic controller's own draws in the trial whose motor noise is
/// seeded with `trial_seed`.
pub fn controller(trial_seed: u64) -> u64 {
    mix(trial_seed, 0x636f_6e74_726f_6c6c)
}

/// The motor-noise seed of evaluation trial `trial` on terrain `terrain`, from the
/// evaluation's base seed (0 in `train`, `eval` and `demo` unless `--seed` says
/// otherwise). Fixed, so every evaluation of every controller sees the same noise on the
/// same trial.
pub fn evaluation_trial(base: u64, terrain: &str, trial: usize) -> u64 {
    fnv1a(terrain)
        ^ base.wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (trial as u64).wrapping_mul(0xbf58_476d_1ce4_e5b9)
}

/// SplitMix64's finalizer of `a` combined with `b`.
fn mix(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_mul(0x9e37_79b9_7f4a_7c15).rotate_left(29);
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// FNV-1a over a string's bytes ([`crate::io::fnv1a`]).
fn fnv1a(text: &str) -> u64 {
    crate::io::fnv1a(text.as_bytes())
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;
    use crate::terrain::{TerrainSet, set_names};

    /// Every seed the training streams of runs `0..runs` draw at up to `indices`
    /// indices and `trials` trials per terrain, with its controller seed.
    fn training_seeds(runs: u64, indices: u64, trials: usize) -> HashSet<u64> {
        let terrains = set_names(TerrainSet::All);
        let mut seeds = HashSet::new();
        for run in (0..runs).chain([DDP_SEED]) {
            for purpose in Purpose::ALL {
                for index in 0..indices {
                    let s = stream(run, purpose, index);
                    seeds.insert(s);
                    for k in 0..trials as u64 {
                        seeds.insert(indexed(s, k));
                        seeds.insert(controller(indexed(s, k)));
                    }
                    for name in &terrains {
                        for k in 0..trials {
                            let t = trial(s, name, k);
                            seeds.insert(t);
                            seeds.insert(controller(t));
                        }
                    }
                }
            }
        }
        seeds
    }

    #[test]
    fn evaluation_trials_share_no_seed_with_any_training_stream() {
        // 4 run seeds × 9 purposes × 12 indices × 30 terrains × 100 trials (and the
        // controllers' seeds): about 2.6 million training seeds.
        let training = training_seeds(4, 12, 100);
        assert!(training.len() > 2_000_000, "{}", training.len());
        for base in 0..4 {
            for name in set_names(TerrainSet::All) {
                for k in 0..100 {
                    let s = evaluation_trial(base, &name, k);
                    assert!(
                        !training.contains(&s),
                        "evaluation trial {k} on {name} (base {base}) reuses a training seed"
                    );
                }
            }
        }
    }

    #[test]
    fn the_mixers_are_splitmix64_and_fnv1a_and_the_streams_keep_their_values() {
        // Published values: SplitMix64's first output from state 0, FNV-1a's test vectors.
        assert_eq!(mix(0, 0), 0xe220_a839_7b1d_cdaf);
        assert_eq!(fnv1a(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a("a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a("foobar"), 0x8594_4171_f739_67e8);
        // The seeds every committed result was drawn with (computed by an independent
        // implementation of the formulas); a change here changes every run.
        let s = stream(0, Purpose::GuidingSamples, 0);
        assert_eq!(s, 0x6239_9cdf_cd32_693f);
        assert_eq!(
            stream(3, Purpose::OnPolicySamples, 7),
            0xdc02_fe5b_f51c_0493
        );
        assert_eq!(trial(s, "train-00", 0), 0x985f_5174_9cc6_d2ab);
        assert_eq!(trial(s, "train-01", 4), 0xfb93_d6ef_cb33_d33e);
        assert_eq!(controller(trial(s, "train-00", 0)), 0xfced_b777_e8c9_9ced);
        assert_eq!(evaluation_trial(0, "test-03", 0), 0x75ae_77b6_2d08_9471);
        assert_eq!(evaluation_trial(2, "val-09", 4), 0xfb81_d708_8b45_1dde);
    }

    #[test]
    fn streams_differ_by_run_purpose_and_index() {
        let mut seen = HashSet::new();
        for run in 0..20 {
            for purpose in Purpose::ALL {
                for index in 0..50 {
                    assert!(seen.insert(stream(run, purpose, index)));
                }
            }
        }
        // Trials differ by terrain and number.
        let s = stream(0, Purpose::GuidingSamples, 0);
        assert_ne!(trial(s, "train-00", 0), trial(s, "train-01", 0));
        assert_ne!(trial(s, "train-00", 0), trial(s, "train-00", 1));
    }

    #[test]
    fn evaluation_trials_differ_by_terrain_trial_and_base() {
        let mut seen = HashSet::new();
        for base in 0..3 {
            for name in set_names(TerrainSet::All) {
                for k in 0..20 {
                    assert!(seen.insert(evaluation_trial(base, &name, k)));
                }
            }
        }
    }

    #[test]
    fn the_evaluation_formula_is_the_one_the_committed_results_used() {
        // FNV-1a of "test-00", then the base and trial mixed in, written out here.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in b"test-00" {
            h = (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
        }
        assert_eq!(evaluation_trial(0, "test-00", 0), h);
        assert_eq!(
            evaluation_trial(2, "test-00", 3),
            h ^ 2u64.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 3u64.wrapping_mul(0xbf58_476d_1ce4_e5b9)
        );
    }
}
