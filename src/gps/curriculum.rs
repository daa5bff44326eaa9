//! Incremental training over terrains (`[gps.curriculum]`), the paper's first proposal
//! against local optima: "starting with a few easy tasks and progressing to larger and
//! larger numbers of training domains".
//!
//! # What it does
//!
//! - **The order**: the training terrains, easiest first, by training information alone:
//!   the share of DDP's guiding samples that walk on each, then their mean return, then
//!   the name. It is computed once, from the guiding samples, and committed with the run
//!   state, so a resume uses the same order.
//! - **Stages**: stage `s` trains on the first `stages[s]` terrains of that order; the
//!   last stage on all of them. The supervised initialization θ⁰ imitates the first
//!   stage's guiding samples (all terrains' with `fit_all_terrains`); each GPS iteration's working set, Φ, candidate estimates
//!   and on-policy samples cover the active terrains only. θ*, w_r and every sample
//!   drawn so far carry into the next stage (a terrain added later starts with its
//!   guiding samples; the policies sampled before it joined have none there).
//! - **A stage ends** after `stage_iterations[s]` GPS iterations, or earlier, with
//!   `advance_at_success`, once the iteration's candidate walks that share of its
//!   on-policy samples. The last stage runs the rest of `gps.iterations`.
//! - **The same budget as the baseline**: the same number of GPS iterations, and every
//!   draw of on-policy samples draws `on_policy_samples × (all training terrains)`
//!   trials, spread evenly over the active terrains (the first of them in the run's
//!   terrain order get the remainder).
//! - **One step of the run state**: the stage changes in the commit of the iteration
//!   that ends it, and every sampled source records how many terrains were active when
//!   it drew, so a run killed at any instant resumes to the same result.
//!
//! Evaluation always covers all the training terrains, as the baseline's does.

use anyhow::{Result, ensure};
use serde::{Deserialize, Serialize};

use super::samples::SampleSet;

/// `[gps.curriculum]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Curriculum {
    /// Active training terrains in each stage: increasing, the last all of them.
    pub stages: Vec<usize>,
    /// GPS iterations of each stage but the last (which runs the rest).
    pub stage_iterations: Vec<usize>,
    /// End a stage early once the candidate's on-policy samples walk this share.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub advance_at_success: Option<f64>,
    /// θ⁰ imitates every training terrain's guiding samples, and only GPS is staged
    /// (default: θ⁰ imitates the first stage's terrains).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub fit_all_terrains: bool,
}

/// Where a run with a curriculum stands (in `state.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurriculumState {
    /// The training terrains' names, easiest first.
    pub order: Vec<String>,
    /// The current stage.
    pub stage: usize,
    /// The GPS iterations completed when it began.
    pub stage_start: usize,
}

impl Curriculum {
    /// Checked before any work, against the run's `terrains` training terrains and
    /// `iterations` GPS iterations.
    pub fn validate(
        &self,
        terrains: usize,
        iterations: usize,
        adaptive_guiding: bool,
    ) -> Result<()> {
        let s = &self.stages;
        ensure!(
            s.len() >= 2,
            "gps.curriculum.stages needs at least two stages, got {s:?}"
        );
        ensure!(
            s[0] >= 1 && s.windows(2).all(|w| w[0] < w[1]),
            "gps.curriculum.stages must increase from at least 1 terrain, got {s:?}"
        );
        ensure!(
            *s.last().expect("two stages") == terrains,
            "gps.curriculum.stages must end with all {terrains} training terrains, got {s:?}"
        );
        ensure!(
            self.stage_iterations.len() == s.len() - 1,
            "gps.curriculum.stage_iterations needs one count per stage but the last ({}), got {:?}",
            s.len() - 1,
            self.stage_iterations
        );
        ensure!(
            self.stage_iterations.iter().all(|&k| k >= 1),
            "gps.curriculum.stage_iterations must each be at least 1, got {:?}",
            self.stage_iterations
        );
        let before_last: usize = self.stage_iterations.iter().sum();
        ensure!(
            before_last < iterations,
            "gps.curriculum.stage_iterations sum to {before_last}, which leaves none of the {iterations} GPS iterations to the last stage"
        );
        if let Some(p) = self.advance_at_success {
            ensure!(
                p.is_finite() && p > 0.0 && p <= 1.0,
                "gps.curriculum.advance_at_success must be in (0, 1], got {p}"
            );
        }
        ensure!(
            !adaptive_guiding,
            "gps.curriculum does not work with gps.adaptive_guiding (a terrain added later would lack the adapted distributions)"
        );
        Ok(())
    }

    /// The first stage, with the easy-first order of `set`'s terrains.
    pub fn start(&self, set: &SampleSet) -> CurriculumState {
        CurriculumState {
            order: easy_first(set),
            stage: 0,
            stage_start: 0,
        }
    }

    /// Whether the stage ends after GPS iteration `k`, whose candidate walked
    /// `on_policy_success` of its samples.
    pub fn stage_ends(&self, state: &CurriculumState, k: usize, on_policy_success: f64) -> bool {
        let Some(&length) = self.stage_iterations.get(state.stage) else {
            return false; // the last stage
        };
        k - state.stage_start >= length
            || self
                .advance_at_success
                .is_some_and(|p| on_policy_success >= p)
    }
}

impl CurriculumState {
    /// The terrains active in this stage, of `curriculum`.
    pub fn active(&self, curriculum: &Curriculum) -> &[String] {
        &self.order[..curriculum.stages[self.stage]]
    }

    /// The next stage, beginning after GPS iteration `k`.
    pub fn advance(&mut self, k: usize) {
        self.stage += 1;
        self.stage_start = k;
    }
}

/// The terrains of `set` by the share of guiding samples that walk (most first), then
/// their mean return (highest first), then name.
fn easy_first(set: &SampleSet) -> Vec<String> {
    let scored: Vec<(f64, f64, String)> = set
        .terrains
        .iter()
        .map(|ts| {
            let guiding: Vec<_> = (0..ts.samples.len())
                .filter(|&i| set.is_guiding(ts, i))
                .map(|i| &ts.samples[i])
                .collect();
            let n = guiding.len().max(1) as f64;
            let walked = guiding.iter().filter(|t| t.outcome.success).count() as f64 / n;
            let ret = guiding
                .iter()
                .map(|t| t.rewards.iter().sum::<f64>())
                .sum::<f64>()
                / n;
            (walked, ret, ts.terrain.name.clone())
        })
        .collect();
    order(scored)
}

/// Names by (share walked, mean return), both highest first, then name.
fn order(mut scored: Vec<(f64, f64, String)>) -> Vec<String> {
    scored.sort_by(|a, b| {
        b.0.total_cmp(&a.0)
            .then(b.1.total_cmp(&a.1))
            .then(a.2.cmp(&b.2))
    });
    scored.into_iter().map(|s| s.2).collect()
}

/// `total` trials spread over the terrains marked `active`: the same count on each,
/// the remainder one more on the first ones; 0 on the others.
pub fn spread(total: usize, active: &[bool]) -> Vec<usize> {
    let n = active.iter().filter(|&&a| a).count().max(1);
    let (each, extra) = (total / n, total % n);
    let mut rank = 0;
    active
        .iter()
        .map(|&a| {
            if !a {
                return 0;
            }
            rank += 1;
            each + usize::from(rank <= extra)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curriculum(stages: &[usize], iterations: &[usize]) -> Curriculum {
        Curriculum {
            stages: stages.to_vec(),
            stage_iterations: iterations.to_vec(),
            advance_at_success: None,
            fit_all_terrains: false,
        }
    }

    #[test]
    fn bad_schedules_are_refused_naming_the_key() {
        assert!(
            curriculum(&[2, 5, 10], &[2, 3])
                .validate(10, 10, false)
                .is_ok()
        );
        for (c, terrains, iterations, needle) in [
            (curriculum(&[10], &[]), 10, 10, "at least two"),
            (curriculum(&[5, 5, 10], &[1, 1]), 10, 10, "increase"),
            (curriculum(&[0, 10], &[1]), 10, 10, "increase"),
            (curriculum(&[2, 5], &[1]), 10, 10, "end with all 10"),
            (curriculum(&[2, 10], &[1, 1]), 10, 10, "one count per stage"),
            (curriculum(&[2, 10], &[0]), 10, 10, "at least 1"),
            (curriculum(&[2, 10], &[10]), 10, 10, "leaves none"),
        ] {
            let err = format!("{:#}", c.validate(terrains, iterations, false).unwrap_err());
            assert!(err.contains(needle), "{err}");
            assert!(err.contains("gps.curriculum"), "{err}");
        }
        let mut c = curriculum(&[2, 10], &[3]);
        c.advance_at_success = Some(1.5);
        assert!(c.validate(10, 10, false).is_err());
        c.advance_at_success = Some(0.8);
        assert!(c.validate(10, 10, true).is_err());
    }

    #[test]
    fn a_stage_ends_after_its_iterations_or_at_its_success() {
        let mut c = curriculum(&[1, 3, 6], &[2, 3]);
        let mut state = CurriculumState {
            order: (0..6).map(|k| format!("t{k}")).collect(),
            stage: 0,
            stage_start: 0,
        };
        assert_eq!(state.active(&c), ["t0"]);
        assert!(!c.stage_ends(&state, 1, 1.0));
        assert!(c.stage_ends(&state, 2, 0.0));
        state.advance(2);
        assert_eq!(state.active(&c).len(), 3);
        assert!(!c.stage_ends(&state, 4, 0.9));
        c.advance_at_success = Some(0.9);
        assert!(c.stage_ends(&state, 4, 0.9));
        assert!(!c.stage_ends(&state, 4, 0.89));
        state.advance(4);
        // The last stage never ends.
        assert!(!c.stage_ends(&state, 100, 1.0));
    }

    #[test]
    fn the_easiest_terrains_are_those_whose_guiding_samples_walk_most_then_score_best() {
        let scored = vec![
            (0.9, -100.0, "c".to_string()),
            (1.0, -300.0, "b".to_string()),
            (1.0, -200.0, "d".to_string()),
            (0.9, -100.0, "a".to_string()),
        ];
        assert_eq!(order(scored), ["d", "b", "a", "c"]);
    }

    #[test]
    fn trials_spread_evenly_over_the_active_terrains() {
        let mut active = vec![false; 10];
        for k in [2, 4, 7] {
            active[k] = true;
        }
        let counts = spread(100, &active);
        assert_eq!(counts.iter().sum::<usize>(), 100);
        assert_eq!((counts[2], counts[4], counts[7]), (34, 33, 33));
        assert_eq!(counts.iter().filter(|&&c| c == 0).count(), 7);
        assert_eq!(spread(100, &[true; 10]), vec![10; 10]);
    }
}
