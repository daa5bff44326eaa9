//! The C-step: the controller that most lowers the expected cost while its mean KL per
//! step to the policy's linearization stays at the bound ε, found by a search on the
//! dual variable η (Berkeley GPS's `traj_opt_lqr_python.py`, `update`), and the step
//! multiplier that sets ε from the last step's predicted and actual improvement
//! (`algorithm.py`, `_set_new_mult`).

use anyhow::{Result, ensure};
use nalgebra::{DMatrix, DVector};

use super::dynamics::LinearGaussianDynamics;
use super::lqg::{self, LinearGaussianPolicy, QuadraticCost};

/// The dual search's bracket and tolerance.
#[derive(Debug, Clone, Copy)]
pub struct DualSettings {
    pub eta_min: f64,
    pub eta_max: f64,
    /// Converged when `|KL − ε| < tolerance · ε`.
    pub tolerance: f64,
    pub max_tries: usize,
}

impl Default for DualSettings {
    fn default() -> Self {
        // Berkeley GPS's bracket, tolerance and tries.
        Self {
            eta_min: 1e-8,
            eta_max: 1e16,
            tolerance: 0.1,
            max_tries: 50,
        }
    }
}

/// What the C-step found: the controller, its η, its mean KL per step and whether that
/// KL met the bound to the tolerance (else the closest try within the bound, or the
/// policy's own linearization where none was).
#[derive(Debug, Clone)]
pub struct CStep {
    pub controller: LinearGaussianPolicy,
    pub eta: f64,
    pub kl: f64,
    pub converged: bool,
    pub tries: usize,
}

/// The controller minimizing the expected cost subject to a mean KL per step to `prior`
/// of at most `epsilon`, from `x_0 ~ N(x0_mean, x0_cov)`, starting the search at `eta`.
pub fn solve(
    dynamics: &LinearGaussianDynamics,
    cost: &QuadraticCost,
    prior: &LinearGaussianPolicy,
    (x0_mean, x0_cov): (&DVector<f64>, &DMatrix<f64>),
    epsilon: f64,
    eta: f64,
    settings: &DualSettings,
) -> Result<CStep> {
    ensure!(
        epsilon > 0.0 && epsilon.is_finite(),
        "the KL bound must be positive, got {epsilon}"
    );
    // The controller at η and its mean KL per step to the prior.
    let at = |eta: f64| -> Result<(LinearGaussianPolicy, f64)> {
        let controller = lqg::backward(dynamics, cost, prior, eta)?;
        let marginals = lqg::forward(dynamics, &controller, x0_mean, x0_cov);
        let kl = lqg::kl_per_step(&controller, prior, &marginals)?;
        Ok((controller, kl.iter().sum::<f64>() / kl.len().max(1) as f64))
    };
    let (mut low, mut high) = (settings.eta_min, settings.eta_max);
    let mut eta = eta.clamp(low, high);
    // The feasible try (KL ≤ ε) with the smallest η so far: the fallback.
    let mut best: Option<CStep> = None;
    for tries in 1..=settings.max_tries {
        let Ok((controller, kl)) = at(eta) else {
            // Q_uu not positive definite: η is too small.
            low = eta;
            eta = (low * high).sqrt().min(10.0 * low);
            continue;
        };
        let step = CStep {
            controller,
            eta,
            kl,
            converged: (kl - epsilon).abs() < settings.tolerance * epsilon,
            tries,
        };
        if step.converged {
            return Ok(step);
        }
        if kl < epsilon {
            // Too close to the prior: a smaller η moves further.
            high = eta;
            eta = (low * high).sqrt().max(0.1 * high);
            if best.as_ref().is_none_or(|b| step.eta < b.eta) {
                best = Some(step);
            }
        } else {
            low = eta;
            eta = (low * high).sqrt().min(10.0 * low);
        }
        if high / low < 1.0 + 1e-12 {
            break;
        }
    }
    match best {
        Some(step) => Ok(step),
        None => {
            // Nothing within the bound: the policy's linearization itself, all but.
            let eta = settings.eta_max;
            let (controller, kl) = at(eta)?;
            Ok(CStep {
                kl,
                controller,
                eta,
                converged: false,
                tries: settings.max_tries,
            })
        }
    }
}

/// The step multiplier's bounds, as the Berkeley MDGPS example sets them.
#[derive(Debug, Clone, Copy)]
pub struct StepRule {
    pub min: f64,
    pub max: f64,
}

impl Default for StepRule {
    fn default() -> Self {
        Self { min: 0.5, max: 3.0 }
    }
}

impl StepRule {
    /// The next multiplier from the last step's predicted and actual cost decrease: the
    /// improvement is modelled as quadratic in the step, so the multiplier that
    /// maximizes it is `pred / (2 (pred − actual))`; its change is held to [0.1, 5]
    /// and the result to [min, max].
    pub fn next(&self, multiplier: f64, predicted: f64, actual: f64) -> f64 {
        let change = (predicted / (2.0 * (predicted - actual).max(1e-4))).clamp(0.1, 5.0);
        (multiplier * change).clamp(self.min, self.max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mdgps::lqg::tests::{Problem, problem};

    fn solve_at(p: &Problem, epsilon: f64, start: f64) -> Result<CStep> {
        solve(
            &p.dynamics,
            &p.cost,
            &p.prior,
            (&p.x0_mean, &p.x0_cov),
            epsilon,
            start,
            &DualSettings::default(),
        )
    }

    #[test]
    fn the_dual_meets_the_kl_bound_to_within_ten_percent() {
        let p = problem(8, 0.05);
        for epsilon in [0.01, 0.1, 1.0, 5.0] {
            for start in [1e-3, 1.0, 1e4] {
                let step = solve_at(&p, epsilon, start).unwrap();
                assert!(step.converged, "ε {epsilon} from η {start}: KL {}", step.kl);
                assert!(
                    (step.kl - epsilon).abs() < 0.1 * epsilon,
                    "ε {epsilon}: KL {}",
                    step.kl
                );
                // The KL is measured again here, from the returned controller.
                let m = lqg::forward(&p.dynamics, &step.controller, &p.x0_mean, &p.x0_cov);
                let kl = lqg::kl_per_step(&step.controller, &p.prior, &m).unwrap();
                let mean = kl.iter().sum::<f64>() / kl.len() as f64;
                assert!((mean - step.kl).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_larger_bound_buys_a_lower_expected_cost() {
        let p = problem(8, 0.05);
        let cost_at = |epsilon: f64| {
            let step = solve_at(&p, epsilon, 1.0).unwrap();
            let m = lqg::forward(&p.dynamics, &step.controller, &p.x0_mean, &p.x0_cov);
            lqg::expected_cost(&p.cost, &m)
        };
        let prior_marginals = lqg::forward(&p.dynamics, &p.prior, &p.x0_mean, &p.x0_cov);
        let costs: Vec<f64> = [0.01, 0.1, 1.0].into_iter().map(cost_at).collect();
        let start = lqg::expected_cost(&p.cost, &prior_marginals);
        assert!(
            start > costs[0] && costs[0] > costs[1] && costs[1] > costs[2],
            "{start} {costs:?}"
        );
    }

    #[test]
    fn the_step_rule_grows_a_step_that_delivered_and_shrinks_one_that_did_not() {
        let rule = StepRule::default();
        // Delivered all it predicted: the change is at its cap of 5, then the bound.
        assert_eq!(rule.next(1.0, 10.0, 10.0), 3.0);
        // Delivered three quarters: 10 / (2 · 2.5) = 2.
        assert!((rule.next(1.0, 10.0, 7.5) - 2.0).abs() < 1e-12);
        // Delivered nothing: halved; made things worse: shrunk further, to the bound.
        assert!((rule.next(1.0, 10.0, 0.0) - 0.5).abs() < 1e-12);
        assert_eq!(rule.next(0.6, 10.0, -30.0), 0.5);
    }

    #[test]
    fn a_bad_bound_is_refused() {
        let p = problem(2, 0.05);
        for epsilon in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(solve_at(&p, epsilon, 1.0).is_err(), "ε {epsilon}");
        }
    }
}
