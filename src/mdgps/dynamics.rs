//! Dynamics fitted to samples: `x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Σ_t)` for every step t,
//! from N sampled trajectories, as mirror-descent GPS's C-step needs them.
//!
//! With N samples per step and a state and action of 24 dimensions, the per-step joint
//! Gaussian of `[x_t; u_t; x_{t+1}]` is rank-deficient unless N exceeds 42, so each step's
//! fit is the maximum a posteriori estimate under a normal-inverse-Wishart prior whose
//! mean and scatter are those of the tuples of every step and sample pooled (Berkeley
//! GPS's `gauss_fit_joint_prior`, with a single Gaussian for the prior instead of its
//! mixture). The prior counts as `strength` samples; `strength → 0` is the per-step
//! maximum likelihood fit, `strength → ∞` one time-invariant model for all steps.

use anyhow::{Result, ensure};
use nalgebra::{DMatrix, DVector};

/// One sampled trajectory: `states` has one more entry than `actions`.
pub struct Sample<'a> {
    pub states: &'a [DVector<f64>],
    pub actions: &'a [DVector<f64>],
}

/// `x_{t+1} ~ N(fxu[t] [x_t; u_t] + f[t], cov[t])`.
#[derive(Debug, Clone)]
pub struct LinearGaussianDynamics {
    pub fxu: Vec<DMatrix<f64>>,
    pub f: Vec<DVector<f64>>,
    pub cov: Vec<DMatrix<f64>>,
}

impl LinearGaussianDynamics {
    /// The mean next state.
    pub fn predict(&self, t: usize, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64> {
        let xu = DVector::from_iterator(x.len() + u.len(), x.iter().chain(u.iter()).copied());
        &self.fxu[t] * xu + &self.f[t]
    }
}

/// The tuple `[x_t; u_t; x_{t+1}]` of sample `s` at step `t`.
fn tuple(s: &Sample, t: usize) -> DVector<f64> {
    let (x, u, next) = (&s.states[t], &s.actions[t], &s.states[t + 1]);
    DVector::from_iterator(
        x.len() + u.len() + next.len(),
        x.iter().chain(u.iter()).chain(next.iter()).copied(),
    )
}

/// Mean and scatter (sum of outer products about the mean) of `ys`.
fn moments(ys: &[DVector<f64>]) -> (DVector<f64>, DMatrix<f64>) {
    let d = ys[0].len();
    let mean = ys.iter().fold(DVector::zeros(d), |a, y| a + y) / ys.len() as f64;
    let scatter = ys.iter().fold(DMatrix::zeros(d, d), |a, y| {
        let e = y - &mean;
        a + &e * e.transpose()
    });
    (mean, scatter)
}

/// Fits the dynamics to `samples` (at least 2, all of one length) with a prior of
/// `strength` pseudo-samples (> 0).
pub fn fit(samples: &[Sample], strength: f64) -> Result<LinearGaussianDynamics> {
    ensure!(
        samples.len() >= 2,
        "a dynamics fit needs at least 2 samples"
    );
    ensure!(
        strength.is_finite() && strength > 0.0,
        "the prior's strength must be positive, got {strength}"
    );
    let steps = samples[0].actions.len();
    ensure!(steps >= 1, "the samples have no steps");
    for s in samples {
        ensure!(
            s.actions.len() == steps && s.states.len() == steps + 1,
            "every sample needs {steps} actions and {} states",
            steps + 1
        );
    }
    let n = samples[0].states[0].len();
    let m = samples[0].actions[0].len();
    let per_step: Vec<Vec<DVector<f64>>> = (0..steps)
        .map(|t| samples.iter().map(|s| tuple(s, t)).collect())
        .collect();
    let fits = conditional_fits(&per_step, n + m, strength)?;
    Ok(LinearGaussianDynamics {
        fxu: fits.iter().map(|c| c.map.clone()).collect(),
        f: fits.iter().map(|c| c.offset.clone()).collect(),
        cov: fits.into_iter().map(|c| c.cov).collect(),
    })
}

/// `y ~ N(map · z + offset, cov)`: one step's fitted conditional Gaussian.
#[derive(Debug, Clone)]
pub(super) struct ConditionalGaussian {
    pub map: DMatrix<f64>,
    pub offset: DVector<f64>,
    pub cov: DMatrix<f64>,
}

/// For each step's tuples `[z; y]` (`z` the first `inputs` entries), the MAP joint
/// Gaussian under the prior pooled over every step (`strength` pseudo-samples),
/// conditioned on `z`.
pub(super) fn conditional_fits(
    per_step: &[Vec<DVector<f64>>],
    inputs: usize,
    strength: f64,
) -> Result<Vec<ConditionalGaussian>> {
    let pooled: Vec<DVector<f64>> = per_step.iter().flatten().cloned().collect();
    let (mu0, scatter0) = moments(&pooled);
    let sigma0 = scatter0 / pooled.len() as f64;
    let (k, outputs) = (inputs, mu0.len() - inputs);
    per_step
        .iter()
        .map(|ys| {
            let count = ys.len() as f64;
            let (mu, scatter) = moments(ys);
            // The MAP joint Gaussian: the prior's scatter counts as `strength` samples,
            // and the step's mean is shrunk toward the pooled one by the same count.
            let d = &mu - &mu0;
            let shrink = count * strength / (count + strength);
            let sigma =
                (scatter + &sigma0 * strength + &d * d.transpose() * shrink) / (count + strength);
            let mean = (mu * count + &mu0 * strength) / (count + strength);
            let s_in = sigma.view((0, 0), (k, k)).clone_owned();
            let s_out_in = sigma.view((k, 0), (outputs, k)).clone_owned();
            let s_out = sigma.view((k, k), (outputs, outputs)).clone_owned();
            let chol = s_in.clone().cholesky().ok_or_else(|| {
                anyhow::anyhow!("the fitted joint covariance is not positive definite")
            })?;
            let map = chol.solve(&s_out_in.transpose()).transpose();
            let offset = mean.rows(k, outputs) - &map * mean.rows(0, k);
            let cov = s_out - &map * &s_in * map.transpose();
            Ok(ConditionalGaussian {
                cov: (&cov + cov.transpose()) * 0.5,
                map,
                offset,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand_distr::{Distribution, StandardNormal};

    /// A trajectory's states and actions.
    type Trajectory = (Vec<DVector<f64>>, Vec<DVector<f64>>);

    /// A time-varying linear-Gaussian system with 3 states and 2 actions, and N
    /// trajectories of it under random actions from random starts.
    struct Known {
        a: Vec<DMatrix<f64>>,
        b: Vec<DMatrix<f64>>,
        c: Vec<DVector<f64>>,
        noise: f64,
    }

    impl Known {
        fn new(steps: usize, varying: bool) -> Self {
            let phase = |t: usize| if varying { (t as f64 * 0.4).sin() } else { 0.0 };
            Self {
                a: (0..steps)
                    .map(|t| {
                        let p = phase(t);
                        DMatrix::from_row_slice(
                            3,
                            3,
                            &[0.9, 0.1 + 0.1 * p, 0.0, -0.2, 0.8, 0.1, 0.05 * p, 0.0, 0.95],
                        )
                    })
                    .collect(),
                b: (0..steps)
                    .map(|t| {
                        let p = phase(t);
                        DMatrix::from_row_slice(3, 2, &[0.5, 0.0, 0.1 * p, 0.4, 0.0, 0.3])
                    })
                    .collect(),
                c: (0..steps)
                    .map(|t| DVector::from_vec(vec![0.1, -0.05 * phase(t), 0.02]))
                    .collect(),
                noise: 0.01,
            }
        }

        fn sample(&self, count: usize, seed: u64) -> Vec<Trajectory> {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            let mut normal = |k: usize| DVector::from_fn(k, |_, _| StandardNormal.sample(&mut rng));
            (0..count)
                .map(|_| {
                    let mut x = normal(3);
                    let (mut xs, mut us) = (vec![x.clone()], vec![]);
                    for t in 0..self.a.len() {
                        let u = normal(2);
                        x = &self.a[t] * &x + &self.b[t] * &u + &self.c[t] + normal(3) * self.noise;
                        xs.push(x.clone());
                        us.push(u);
                    }
                    (xs, us)
                })
                .collect()
        }
    }

    fn samples_of(data: &[Trajectory]) -> Vec<Sample<'_>> {
        data.iter()
            .map(|(xs, us)| Sample {
                states: xs,
                actions: us,
            })
            .collect()
    }

    fn fit_of(data: &[Trajectory], strength: f64) -> LinearGaussianDynamics {
        fit(&samples_of(data), strength).unwrap()
    }

    #[test]
    fn many_samples_recover_a_known_time_varying_system() {
        // A prior of a thousandth of a sample: the per-step maximum likelihood fit, whose
        // map, offset and noise are the system's to within their sampling error.
        let known = Known::new(12, true);
        let fitted = fit_of(&known.sample(400, 1), 1e-3);
        for t in 0..12 {
            let mut truth = DMatrix::zeros(3, 5);
            truth.view_mut((0, 0), (3, 3)).copy_from(&known.a[t]);
            truth.view_mut((0, 3), (3, 2)).copy_from(&known.b[t]);
            assert!(
                (&fitted.fxu[t] - truth).amax() < 0.01,
                "step {t}: {}",
                fitted.fxu[t]
            );
            assert!((&fitted.f[t] - &known.c[t]).amax() < 0.01, "step {t}");
            // The noise: 0.01² on the diagonal, within its sampling error.
            for i in 0..3 {
                let v = fitted.cov[t][(i, i)];
                assert!((v / 1e-4 - 1.0).abs() < 0.25, "step {t}: variance {v}");
            }
        }
    }

    #[test]
    fn the_prior_makes_four_samples_a_good_fit_of_a_time_invariant_system() {
        // 4 samples per step cannot determine the 5 × 3 map alone (the step's joint
        // covariance has rank 3 in 8 dimensions); the pooled prior can, and predicts a
        // held-out trajectory's next states to near the noise.
        let known = Known::new(30, false);
        let fitted = fit_of(&known.sample(4, 2), 4.0);
        let held_out = known.sample(1, 3);
        let (xs, us) = &held_out[0];
        let mut worst: f64 = 0.0;
        for t in 0..30 {
            let predicted = fitted.predict(t, &xs[t], &us[t]);
            let exact = &known.a[t] * &xs[t] + &known.b[t] * &us[t] + &known.c[t];
            worst = worst.max((predicted - exact).amax());
            assert!(fitted.cov[t].iter().all(|v| v.is_finite()));
        }
        assert!(worst < 0.1, "worst prediction error {worst}");
    }

    #[test]
    fn bad_input_is_refused() {
        let known = Known::new(3, false);
        let data = known.sample(2, 4);
        let samples = samples_of(&data);
        assert!(fit(&samples[..1], 1.0).is_err());
        assert!(fit(&samples, 0.0).is_err());
        assert!(fit(&samples, f64::NAN).is_err());
        let short = Sample {
            states: &data[1].0[..3],
            actions: &data[1].1,
        };
        assert!(
            fit(
                &[
                    Sample {
                        states: &data[0].0,
                        actions: &data[0].1
                    },
                    short
                ],
                1.0
            )
            .is_err()
        );
    }
}
