//! The simulator's verdict on a step: the candidate and the incumbent drawn on the same
//! noise (common random numbers), their returns compared trial by trial. A local model's
//! predicted gain overstates what a step delivers about tenfold
//! (`experiments/results/ddp/README.md#kl-mode`), so a step is taken only where the
//! simulator shows it: DDP's KL mode takes its rounds by it, and MDGPS with
//! `mdgps.verify` its iterations.

use crate::rollout::Trajectory;

/// The verdict on a candidate against the incumbent, from their samples on the same
/// noise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    /// It walks at least as often and its paired gain in return is above one standard
    /// error: taken.
    Better,
    /// Neither shown better nor worse: the incumbent is kept at the same bound.
    Unclear,
    /// It walks less often, or its paired gain is not above 0: the bound halves.
    Worse,
}

/// The mean and standard error of `after − before`, trial by trial: the paired gain of
/// two laws' returns drawn on the same noise.
pub fn paired_gain(after: &[f64], before: &[f64]) -> (f64, f64) {
    let d: Vec<f64> = after.iter().zip(before).map(|(a, b)| a - b).collect();
    let n = d.len() as f64;
    let mean = d.iter().sum::<f64>() / n;
    let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, (var / n).sqrt())
}

/// The verdict on `candidate`'s returns against `incumbent`'s, trial by trial, with
/// `walked` = [the candidate's, the incumbent's] count of trials that walked.
pub fn verdict(candidate: &[f64], incumbent: &[f64], walked: [usize; 2]) -> Verdict {
    let (mean, standard_error) = paired_gain(candidate, incumbent);
    if walked[0] < walked[1] || mean <= 0.0 {
        Verdict::Worse
    } else if mean > standard_error {
        Verdict::Better
    } else {
        Verdict::Unclear
    }
}

/// Each sample's return.
pub fn returns(samples: &[Trajectory]) -> Vec<f64> {
    samples.iter().map(Trajectory::total_reward).collect()
}

/// Trials' returns, in the order they were drawn, and how many of them walked.
#[derive(Debug, Clone, Default)]
pub struct Scores {
    pub returns: Vec<f64>,
    pub walked: usize,
}

impl Scores {
    pub fn of<'a>(samples: impl IntoIterator<Item = &'a Trajectory>) -> Self {
        let mut scores = Self::default();
        for s in samples {
            scores.returns.push(s.total_reward());
            scores.walked += usize::from(s.outcome.success);
        }
        scores
    }

    /// The verdict on these trials against `incumbent`'s, drawn on the same noise.
    pub fn judged_against(&self, incumbent: &Scores) -> Verdict {
        verdict(
            &self.returns,
            &incumbent.returns,
            [self.walked, incumbent.walked],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_candidate_must_walk_as_often_and_gain_beyond_a_standard_error() {
        let incumbent = [-5000.0, -5100.0, -4900.0, -5050.0];
        // Differences 10, 12, 8, 10: mean 10, standard error 0.8.
        let steady = [-4990.0, -5088.0, -4892.0, -5040.0];
        let (mean, se) = paired_gain(&steady, &incumbent);
        // Sample variance of 10, 12, 8, 10: 8/3; standard error √(8/3 / 4).
        assert!((mean - 10.0).abs() < 1e-9 && (se - (2.0f64 / 3.0).sqrt()).abs() < 1e-9);
        assert_eq!(verdict(&steady, &incumbent, [4, 4]), Verdict::Better);
        // One more fall, however much it gains.
        assert_eq!(verdict(&steady, &incumbent, [3, 4]), Verdict::Worse);
        // Differences 100, −90, 95, −85: mean 5, standard error about 54.
        let noisy = [-4900.0, -5190.0, -4805.0, -5135.0];
        assert_eq!(verdict(&noisy, &incumbent, [4, 4]), Verdict::Unclear);
        assert_eq!(verdict(&incumbent, &incumbent, [4, 4]), Verdict::Worse);
        assert_eq!(verdict(&incumbent, &steady, [4, 4]), Verdict::Worse);
    }
}
