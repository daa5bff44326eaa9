//! Linear-Gaussian control on fitted dynamics: the pieces of mirror-descent GPS's C-step
//! (Berkeley GPS's `traj_opt_lqr_python.py` and `traj_opt_utils.py`).
//!
//! Everything is in absolute coordinates and in the cost convention (lower is better:
//! the C-step's cost is the return's negated expansion). A controller is
//! `u_t ~ N(K_t x_t + k_t, S_t)`, the same form as the policy's linearization π̄ it is
//! kept near.
//!
//! - [`backward`]: the controller minimizing `E[ℓ]/η − E[log π̄] − H`, that is
//!   `E[ℓ] + η KL(p ‖ π̄)` up to a constant: an LQR on the cost `ℓ/η − log π̄`, whose
//!   optimal conditional covariance is `Q_uu⁻¹` (maximum entropy).
//! - [`forward`]: the state–action marginals a controller induces under the dynamics.
//! - [`kl_per_step`]: `E_{x ~ p_t}[KL(p(u|x) ‖ π̄(u|x))]` at each step.
//! - [`expected_cost`]: the cost under those marginals (the Laplace estimate the step
//!   rule compares).

use anyhow::{Result, bail, ensure};
use nalgebra::{DMatrix, DVector};

use super::dynamics::LinearGaussianDynamics;

/// `u_t ~ N(gains[t] x_t + offsets[t], cov[t])`, per step.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGaussianPolicy {
    pub gains: Vec<DMatrix<f64>>,
    pub offsets: Vec<DVector<f64>>,
    pub cov: Vec<DMatrix<f64>>,
}

impl LinearGaussianPolicy {
    pub fn steps(&self) -> usize {
        self.gains.len()
    }

    /// The mean action at `x` on step `t`.
    pub fn mean(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        &self.gains[t] * x + &self.offsets[t]
    }
}

/// A quadratic cost per step in `z = [x; u]`: `ℓ_t(z) = ½ zᵀ C_t z + zᵀ c_t` (+ a
/// constant that no decision depends on).
#[derive(Debug, Clone)]
pub struct QuadraticCost {
    pub cm: Vec<DMatrix<f64>>,
    pub cv: Vec<DVector<f64>>,
}

/// The Gaussian state–action marginals `z_t = [x_t; u_t] ~ N(mean[t], cov[t])`.
#[derive(Debug, Clone)]
pub struct Marginals {
    pub mean: Vec<DVector<f64>>,
    pub cov: Vec<DMatrix<f64>>,
}

/// `−log π̄(u | x)` as a quadratic in `[x; u]` (its constant dropped): `(PKLm, PKLv)`.
fn negative_log_policy(
    prior: &LinearGaussianPolicy,
    t: usize,
) -> Result<(DMatrix<f64>, DVector<f64>)> {
    let (k, kv) = (&prior.gains[t], &prior.offsets[t]);
    let (m, n) = k.shape();
    let Some(chol) = prior.cov[t].clone().cholesky() else {
        bail!("the policy's linearization at step {t} has no positive definite covariance");
    };
    let inv = chol.inverse();
    let mut pm = DMatrix::zeros(n + m, n + m);
    pm.view_mut((0, 0), (n, n))
        .copy_from(&(k.transpose() * &inv * k));
    let cross = -(&inv * k);
    pm.view_mut((n, 0), (m, n)).copy_from(&cross);
    pm.view_mut((0, n), (n, m)).copy_from(&cross.transpose());
    pm.view_mut((n, n), (m, m)).copy_from(&inv);
    let mut pv = DVector::zeros(n + m);
    pv.rows_mut(0, n).copy_from(&(k.transpose() * &inv * kv));
    pv.rows_mut(n, m).copy_from(&(-(&inv * kv)));
    Ok((pm, pv))
}

/// The controller minimizing `E[ℓ] + η KL(p ‖ π̄)` (per step, under the dynamics), for
/// `η > 0`. Fails where `Q_uu` is not positive definite (η too small for the cost's
/// curvature): the dual then raises η.
pub fn backward(
    dynamics: &LinearGaussianDynamics,
    cost: &QuadraticCost,
    prior: &LinearGaussianPolicy,
    eta: f64,
) -> Result<LinearGaussianPolicy> {
    ensure!(
        eta > 0.0 && eta.is_finite(),
        "η must be positive, got {eta}"
    );
    let steps = dynamics.fxu.len();
    ensure!(
        cost.cm.len() == steps && prior.steps() == steps,
        "the dynamics, the cost and the policy's linearization need one entry per step"
    );
    let n = dynamics.f.first().map_or(0, |f| f.len());
    let m = prior.gains.first().map_or(0, |k| k.nrows());
    let mut vxx = DMatrix::<f64>::zeros(n, n);
    let mut vx = DVector::<f64>::zeros(n);
    let mut out = LinearGaussianPolicy {
        gains: vec![DMatrix::zeros(m, n); steps],
        offsets: vec![DVector::zeros(m); steps],
        cov: vec![DMatrix::zeros(m, m); steps],
    };
    for t in (0..steps).rev() {
        let (pm, pv) = negative_log_policy(prior, t)?;
        let fm = &dynamics.fxu[t];
        let qtt = &cost.cm[t] / eta + pm + fm.transpose() * &vxx * fm;
        let qtt = (&qtt + qtt.transpose()) * 0.5;
        let qt = &cost.cv[t] / eta + pv + fm.transpose() * (&vx + &vxx * &dynamics.f[t]);
        let quu = qtt.view((n, n), (m, m)).clone_owned();
        let qux = qtt.view((n, 0), (m, n)).clone_owned();
        let Some(chol) = quu.cholesky() else {
            bail!("Q_uu is not positive definite at step {t} (η = {eta:.3e})");
        };
        let cov = chol.inverse();
        let gain = -chol.solve(&qux);
        let offset = -chol.solve(&qt.rows(n, m).clone_owned());
        let qxu = qux.transpose();
        vxx = qtt.view((0, 0), (n, n)).clone_owned() + &qxu * &gain;
        vxx = (&vxx + vxx.transpose()) * 0.5;
        vx = qt.rows(0, n).clone_owned() + &qxu * &offset;
        out.cov[t] = (&cov + cov.transpose()) * 0.5;
        out.gains[t] = gain;
        out.offsets[t] = offset;
    }
    Ok(out)
}

/// The marginals of `[x_t; u_t]` from `x_0 ~ N(x0_mean, x0_cov)` under `policy` and
/// `dynamics`.
pub fn forward(
    dynamics: &LinearGaussianDynamics,
    policy: &LinearGaussianPolicy,
    x0_mean: &DVector<f64>,
    x0_cov: &DMatrix<f64>,
) -> Marginals {
    let (n, m) = (x0_mean.len(), policy.offsets.first().map_or(0, |k| k.len()));
    let (mut mx, mut sx) = (x0_mean.clone(), x0_cov.clone());
    let mut out = Marginals {
        mean: Vec::with_capacity(policy.steps()),
        cov: Vec::with_capacity(policy.steps()),
    };
    for t in 0..policy.steps() {
        let k = &policy.gains[t];
        let mut mean = DVector::zeros(n + m);
        mean.rows_mut(0, n).copy_from(&mx);
        mean.rows_mut(n, m).copy_from(&policy.mean(t, &mx));
        let mut cov = DMatrix::zeros(n + m, n + m);
        let sxk = &sx * k.transpose();
        cov.view_mut((0, 0), (n, n)).copy_from(&sx);
        cov.view_mut((0, n), (n, m)).copy_from(&sxk);
        cov.view_mut((n, 0), (m, n)).copy_from(&sxk.transpose());
        cov.view_mut((n, n), (m, m))
            .copy_from(&(k * &sxk + &policy.cov[t]));
        let fm = &dynamics.fxu[t];
        mx = fm * &mean + &dynamics.f[t];
        sx = fm * &cov * fm.transpose() + &dynamics.cov[t];
        sx = (&sx + sx.transpose()) * 0.5;
        out.mean.push(mean);
        out.cov.push(cov);
    }
    out
}

/// `E_{x ~ p_t}[KL(p_t(u|x) ‖ π̄_t(u|x))]` for each step, with p's state marginals.
pub fn kl_per_step(
    policy: &LinearGaussianPolicy,
    prior: &LinearGaussianPolicy,
    marginals: &Marginals,
) -> Result<Vec<f64>> {
    (0..policy.steps())
        .map(|t| {
            let (m, n) = policy.gains[t].shape();
            let Some(prior_chol) = prior.cov[t].clone().cholesky() else {
                bail!("the policy's linearization at step {t} has no positive definite covariance");
            };
            let Some(chol) = policy.cov[t].clone().cholesky() else {
                bail!("the controller at step {t} has no positive definite covariance");
            };
            let log_det = |c: &nalgebra::Cholesky<f64, nalgebra::Dyn>| {
                2.0 * c.l_dirty().diagonal().iter().map(|d| d.ln()).sum::<f64>()
            };
            let prior_inv = prior_chol.inverse();
            let dk = &policy.gains[t] - &prior.gains[t];
            let mx = marginals.mean[t].rows(0, n);
            let sx = marginals.cov[t].view((0, 0), (n, n));
            let dmean = &dk * mx + (&policy.offsets[t] - &prior.offsets[t]);
            let quadratic = (dmean.transpose() * &prior_inv * &dmean)[(0, 0)]
                + (dk.transpose() * &prior_inv * &dk * sx).trace();
            Ok(0.5
                * ((&prior_inv * &policy.cov[t]).trace() + quadratic - m as f64
                    + log_det(&prior_chol)
                    - log_det(&chol)))
        })
        .collect()
}

/// `Σ_t E[ℓ_t(z_t)]` under the marginals: `½ tr(C Σ) + ½ μᵀ C μ + μᵀ c` per step.
pub fn expected_cost(cost: &QuadraticCost, marginals: &Marginals) -> f64 {
    (0..marginals.mean.len())
        .map(|t| {
            let (mu, sigma) = (&marginals.mean[t], &marginals.cov[t]);
            0.5 * (&cost.cm[t] * sigma).trace()
                + 0.5 * (mu.transpose() * &cost.cm[t] * mu)[(0, 0)]
                + mu.dot(&cost.cv[t])
        })
        .sum()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand_distr::{Distribution, StandardNormal};

    /// A small linear system (3 states, 2 actions, `steps` steps), a convex quadratic
    /// cost and a policy linearization, each a little different per step.
    pub(crate) struct Problem {
        pub dynamics: LinearGaussianDynamics,
        pub cost: QuadraticCost,
        pub prior: LinearGaussianPolicy,
        pub x0_mean: DVector<f64>,
        pub x0_cov: DMatrix<f64>,
    }

    pub(crate) fn problem(steps: usize, noise: f64) -> Problem {
        let (n, m) = (3, 2);
        let p = |t: usize| (t as f64 * 0.7).sin();
        let dynamics = LinearGaussianDynamics {
            fxu: (0..steps)
                .map(|t| {
                    DMatrix::from_row_slice(
                        n,
                        n + m,
                        &[
                            0.95,
                            0.1,
                            0.0,
                            0.3,
                            0.0, //
                            -0.1 * p(t),
                            0.9,
                            0.1,
                            0.0,
                            0.4, //
                            0.0,
                            0.05,
                            1.0,
                            0.1,
                            0.1,
                        ],
                    )
                })
                .collect(),
            f: (0..steps)
                .map(|t| DVector::from_vec(vec![0.05, -0.02 * p(t), 0.01]))
                .collect(),
            cov: vec![DMatrix::identity(n, n) * noise * noise; steps],
        };
        let cost = QuadraticCost {
            cm: (0..steps)
                .map(|t| {
                    let mut c = DMatrix::zeros(n + m, n + m);
                    c.view_mut((0, 0), (n, n))
                        .copy_from(&(DMatrix::identity(n, n) * (1.0 + 0.2 * p(t))));
                    c[(0, 1)] = 0.2;
                    c[(1, 0)] = 0.2;
                    c.view_mut((n, n), (m, m))
                        .copy_from(&(DMatrix::identity(m, m) * 0.5));
                    c[(3, 0)] = 0.1;
                    c[(0, 3)] = 0.1;
                    c
                })
                .collect(),
            cv: (0..steps)
                .map(|t| DVector::from_vec(vec![-1.0, 0.5 * p(t), 0.2, 0.1, -0.3]))
                .collect(),
        };
        let prior = LinearGaussianPolicy {
            gains: (0..steps)
                .map(|t| DMatrix::from_row_slice(m, n, &[-0.2, 0.1 * p(t), 0.0, 0.0, -0.3, 0.1]))
                .collect(),
            offsets: (0..steps)
                .map(|t| DVector::from_vec(vec![0.1 * p(t), -0.2]))
                .collect(),
            cov: (0..steps)
                .map(|t| DMatrix::from_row_slice(m, m, &[0.3 + 0.05 * p(t), 0.05, 0.05, 0.2]))
                .collect(),
        };
        Problem {
            dynamics,
            cost,
            prior,
            x0_mean: DVector::from_vec(vec![1.0, -0.5, 0.3]),
            x0_cov: DMatrix::from_row_slice(
                3,
                3,
                &[0.2, 0.02, 0.0, 0.02, 0.1, 0.01, 0.0, 0.01, 0.15],
            ),
        }
    }

    /// With deterministic dynamics, the controller that minimizes `E[ℓ] + η KL(p ‖ π̄)`
    /// is the conditional `p(u_t | x_t)` of the Gaussian over the whole trajectory
    /// `p(τ) ∝ p(x_0) Π_t π̄(u_t | x_t) exp(−ℓ_t / η)`. Built here densely, as one
    /// Gaussian over `(x_0, u_0, …, u_{T−1})` with every `x_t` linear in it, and
    /// conditioned step by step: no Riccati recursion anywhere.
    fn dense_conditionals(p: &Problem, eta: f64) -> LinearGaussianPolicy {
        let steps = p.prior.steps();
        let (n, m) = (3, 2);
        let dim = n + steps * m;
        // x_t = a[t] v + b[t] for v = (x_0, u_0, …).
        let mut a = vec![DMatrix::zeros(n, dim)];
        a[0].view_mut((0, 0), (n, n))
            .copy_from(&DMatrix::identity(n, n));
        let mut b = vec![DVector::zeros(n)];
        // [x_t; u_t] = z[t] v + zb[t].
        let (mut z, mut zb) = (Vec::new(), Vec::new());
        for t in 0..steps {
            let mut zt = DMatrix::zeros(n + m, dim);
            zt.view_mut((0, 0), (n, dim)).copy_from(&a[t]);
            zt.view_mut((n, n + t * m), (m, m))
                .copy_from(&DMatrix::identity(m, m));
            let mut zbt = DVector::zeros(n + m);
            zbt.rows_mut(0, n).copy_from(&b[t]);
            a.push(&p.dynamics.fxu[t] * &zt);
            b.push(&p.dynamics.fxu[t] * &zbt + &p.dynamics.f[t]);
            z.push(zt);
            zb.push(zbt);
        }
        // The log density's precision and linear term in v.
        let x0_inv = p.x0_cov.clone().try_inverse().unwrap();
        let mut precision = DMatrix::zeros(dim, dim);
        precision.view_mut((0, 0), (n, n)).copy_from(&x0_inv);
        let mut linear = DVector::zeros(dim);
        linear.rows_mut(0, n).copy_from(&(&x0_inv * &p.x0_mean));
        for t in 0..steps {
            let (pm, pv) = negative_log_policy(&p.prior, t).unwrap();
            let c = &p.cost.cm[t] / eta + pm;
            let cv = &p.cost.cv[t] / eta + pv;
            // ½ (Zv + zb)ᵀ C (Zv + zb) + (Zv + zb)ᵀ cv.
            precision += z[t].transpose() * &c * &z[t];
            linear -= z[t].transpose() * (&c * &zb[t] + cv);
        }
        let cov = precision.try_inverse().unwrap();
        let mean = &cov * linear;
        let mut out = LinearGaussianPolicy {
            gains: vec![],
            offsets: vec![],
            cov: vec![],
        };
        for t in 0..steps {
            let mu = &z[t] * &mean + &zb[t];
            let s = &z[t] * &cov * z[t].transpose();
            let sxx_inv = s.view((0, 0), (n, n)).clone_owned().try_inverse().unwrap();
            let sux = s.view((n, 0), (m, n)).clone_owned();
            let gain = &sux * &sxx_inv;
            out.offsets.push(mu.rows(n, m) - &gain * mu.rows(0, n));
            out.cov
                .push(s.view((n, n), (m, m)) - &gain * sux.transpose());
            out.gains.push(gain);
        }
        out
    }

    #[test]
    fn the_lqr_with_the_kl_term_is_the_dense_gaussian_conditioning() {
        for eta in [0.05, 1.0, 20.0] {
            let p = problem(6, 0.0);
            let lqr = backward(&p.dynamics, &p.cost, &p.prior, eta).unwrap();
            let dense = dense_conditionals(&p, eta);
            for t in 0..6 {
                for (what, got, want) in [
                    ("gain", &lqr.gains[t], &dense.gains[t]),
                    ("covariance", &lqr.cov[t], &dense.cov[t]),
                ] {
                    assert!(
                        (got - want).amax() < 1e-8,
                        "η {eta}, step {t}: {what} {got} vs {want}"
                    );
                }
                assert!(
                    (&lqr.offsets[t] - &dense.offsets[t]).amax() < 1e-8,
                    "η {eta}, step {t}"
                );
            }
        }
    }

    #[test]
    fn a_large_eta_returns_the_policy_linearization_and_kl_goes_to_zero() {
        let p = problem(5, 0.05);
        let lqr = backward(&p.dynamics, &p.cost, &p.prior, 1e9).unwrap();
        for t in 0..5 {
            assert!((&lqr.gains[t] - &p.prior.gains[t]).amax() < 1e-6);
            assert!((&lqr.offsets[t] - &p.prior.offsets[t]).amax() < 1e-6);
            assert!((&lqr.cov[t] - &p.prior.cov[t]).amax() < 1e-6);
        }
        let marginals = forward(&p.dynamics, &lqr, &p.x0_mean, &p.x0_cov);
        let kl = kl_per_step(&lqr, &p.prior, &marginals).unwrap();
        assert!(kl.iter().all(|&k| k.abs() < 1e-9), "{kl:?}");
    }

    /// Draws `count` trajectories of `policy` under `dynamics`.
    fn rollouts(
        p: &Problem,
        policy: &LinearGaussianPolicy,
        count: usize,
    ) -> Vec<Vec<DVector<f64>>> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let mut normal = |k: usize| DVector::from_fn(k, |_, _| StandardNormal.sample(&mut rng));
        let chol = |c: &DMatrix<f64>| c.clone().cholesky().unwrap().l();
        (0..count)
            .map(|_| {
                let mut x = &p.x0_mean + chol(&p.x0_cov) * normal(3);
                let mut zs = vec![];
                for t in 0..policy.steps() {
                    let u = policy.mean(t, &x) + chol(&policy.cov[t]) * normal(2);
                    let mut z = DVector::zeros(5);
                    z.rows_mut(0, 3).copy_from(&x);
                    z.rows_mut(3, 2).copy_from(&u);
                    x = &p.dynamics.fxu[t] * &z
                        + &p.dynamics.f[t]
                        + chol(&p.dynamics.cov[t]) * normal(3);
                    zs.push(z);
                }
                zs
            })
            .collect()
    }

    #[test]
    fn the_marginals_the_kl_and_the_expected_cost_match_monte_carlo() {
        let p = problem(5, 0.1);
        let policy = backward(&p.dynamics, &p.cost, &p.prior, 0.5).unwrap();
        let marginals = forward(&p.dynamics, &policy, &p.x0_mean, &p.x0_cov);
        let kl = kl_per_step(&policy, &p.prior, &marginals).unwrap();
        let draws = rollouts(&p, &policy, 20_000);
        let gauss_log = |u: &DVector<f64>, mean: DVector<f64>, cov: &DMatrix<f64>| {
            let chol = cov.clone().cholesky().unwrap();
            let e = u - mean;
            let log_det = 2.0 * chol.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
            -0.5 * (e.dot(&chol.solve(&e))
                + log_det
                + e.len() as f64 * (2.0 * std::f64::consts::PI).ln())
        };
        let mut cost = 0.0;
        for t in 0..5 {
            let mean: DVector<f64> =
                draws.iter().fold(DVector::zeros(5), |a, d| a + &d[t]) / draws.len() as f64;
            assert!(
                (&mean - &marginals.mean[t]).amax() < 0.03,
                "step {t}: {mean} vs {}",
                marginals.mean[t]
            );
            // KL as the mean log ratio of the draws' actions.
            let log_ratio = draws
                .iter()
                .map(|d| {
                    let (x, u) = (d[t].rows(0, 3).clone_owned(), d[t].rows(3, 2).clone_owned());
                    gauss_log(&u, policy.mean(t, &x), &policy.cov[t])
                        - gauss_log(&u, p.prior.mean(t, &x), &p.prior.cov[t])
                })
                .sum::<f64>()
                / draws.len() as f64;
            assert!(
                (log_ratio - kl[t]).abs() < 0.03 * kl[t].max(0.3),
                "step {t}: {log_ratio} vs {}",
                kl[t]
            );
            cost += draws
                .iter()
                .map(|d| {
                    0.5 * (d[t].transpose() * &p.cost.cm[t] * &d[t])[(0, 0)]
                        + d[t].dot(&p.cost.cv[t])
                })
                .sum::<f64>()
                / draws.len() as f64;
        }
        let want = expected_cost(&p.cost, &marginals);
        assert!(
            (cost - want).abs() < 0.02 * want.abs().max(1.0),
            "{cost} vs {want}"
        );
    }

    #[test]
    fn a_non_convex_cost_at_a_small_eta_is_refused_not_solved() {
        let mut p = problem(3, 0.0);
        for c in &mut p.cost.cm {
            c[(3, 3)] = -50.0;
        }
        assert!(backward(&p.dynamics, &p.cost, &p.prior, 0.01).is_err());
        assert!(backward(&p.dynamics, &p.cost, &p.prior, 1e3).is_ok());
        assert!(backward(&p.dynamics, &p.cost, &p.prior, 0.0).is_err());
    }
}
