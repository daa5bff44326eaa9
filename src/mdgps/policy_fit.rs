//! The policy's linearization π̄_t(u | x) = N(K_t x + k_t, S_t), by regression of the
//! network's mean action on the state at each step of the samples (Berkeley GPS's
//! `_update_policy_fit`), under the same pooled prior as the dynamics.
//!
//! A regression, not a derivative: the network's inputs include contact flags, in which
//! it is not differentiable, and a recurrent network's mean depends on its hidden state,
//! whose variation from sample to sample goes into `S_t` (a noisier Markov policy). `S_t`
//! is the regression's residual plus the policy's own action noise.

use anyhow::{Result, ensure};
use nalgebra::{DMatrix, DVector};

use super::dynamics::conditional_fits;
use super::lqg::LinearGaussianPolicy;

/// One sample's states `x_t` and the network's mean actions `μ_θ` at them.
pub struct PolicySample<'a> {
    pub states: &'a [DVector<f64>],
    pub means: &'a [DVector<f64>],
}

/// π̄ fitted to `samples` (at least 2, all of one length) with a prior of `strength`
/// pseudo-samples, for a policy that acts with Gaussian noise of covariance
/// `action_cov` about its mean.
pub fn fit(
    samples: &[PolicySample],
    strength: f64,
    action_cov: &DMatrix<f64>,
) -> Result<LinearGaussianPolicy> {
    ensure!(samples.len() >= 2, "a policy fit needs at least 2 samples");
    ensure!(
        strength.is_finite() && strength > 0.0,
        "the prior's strength must be positive, got {strength}"
    );
    let steps = samples[0].means.len();
    ensure!(steps >= 1, "the samples have no steps");
    for s in samples {
        ensure!(
            s.means.len() == steps && s.states.len() >= steps,
            "every sample needs {steps} states and mean actions"
        );
    }
    let n = samples[0].states[0].len();
    let m = samples[0].means[0].len();
    ensure!(
        action_cov.shape() == (m, m),
        "the action noise must be {m} × {m}"
    );
    let per_step: Vec<Vec<DVector<f64>>> = (0..steps)
        .map(|t| {
            samples
                .iter()
                .map(|s| {
                    DVector::from_iterator(
                        n + m,
                        s.states[t].iter().chain(s.means[t].iter()).copied(),
                    )
                })
                .collect()
        })
        .collect();
    let fits = conditional_fits(&per_step, n, strength)?;
    Ok(LinearGaussianPolicy {
        gains: fits.iter().map(|c| c.map.clone()).collect(),
        offsets: fits.iter().map(|c| c.offset.clone()).collect(),
        cov: fits.into_iter().map(|c| c.cov + action_cov).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand_distr::{Distribution, StandardNormal};

    /// Each sample's states and the means at them.
    type Data = Vec<(Vec<DVector<f64>>, Vec<DVector<f64>>)>;

    /// States of `count` samples over `steps` steps (4 dimensions), scattered about a
    /// drifting mean, and a known time-varying linear policy's means at them, plus
    /// `wobble` of noise that the linear law does not explain.
    fn data(
        count: usize,
        steps: usize,
        wobble: f64,
    ) -> (Data, Vec<DMatrix<f64>>, Vec<DVector<f64>>) {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let mut normal =
            |k: usize| DVector::<f64>::from_fn(k, |_, _| StandardNormal.sample(&mut rng));
        let gains: Vec<DMatrix<f64>> = (0..steps)
            .map(|t| {
                let p = (t as f64 * 0.3).cos();
                DMatrix::from_row_slice(2, 4, &[0.5, -0.2 * p, 0.1, 0.0, 0.0, 0.3, -0.4, 0.2 * p])
            })
            .collect();
        let offsets: Vec<DVector<f64>> = (0..steps)
            .map(|t| DVector::from_vec(vec![0.1 * t as f64, -0.3]))
            .collect();
        let samples = (0..count)
            .map(|_| {
                let states: Vec<DVector<f64>> = (0..steps)
                    .map(|t| normal(4) + DVector::from_element(4, 0.05 * t as f64))
                    .collect();
                let means = states
                    .iter()
                    .enumerate()
                    .map(|(t, x)| &gains[t] * x + &offsets[t] + normal(2) * wobble)
                    .collect();
                (states, means)
            })
            .collect();
        (samples, gains, offsets)
    }

    fn policy_samples(d: &Data) -> Vec<PolicySample<'_>> {
        d.iter()
            .map(|(states, means)| PolicySample { states, means })
            .collect()
    }

    #[test]
    fn a_linear_policy_is_recovered_and_its_noise_added() {
        let (d, gains, offsets) = data(30, 6, 0.0);
        let noise = DMatrix::identity(2, 2) * 0.01;
        let fitted = fit(&policy_samples(&d), 1e-6, &noise).unwrap();
        for t in 0..6 {
            assert!((&fitted.gains[t] - &gains[t]).amax() < 1e-5, "step {t}");
            assert!((&fitted.offsets[t] - &offsets[t]).amax() < 1e-5, "step {t}");
            // An exactly linear mean leaves only the action noise.
            assert!(
                (&fitted.cov[t] - &noise).amax() < 1e-6,
                "step {t}: {}",
                fitted.cov[t]
            );
        }
    }

    #[test]
    fn what_the_linear_law_does_not_explain_goes_into_the_covariance() {
        let (d, gains, _) = data(400, 3, 0.2);
        let fitted = fit(&policy_samples(&d), 1e-3, &DMatrix::zeros(2, 2)).unwrap();
        for (t, gain) in gains.iter().enumerate() {
            assert!((&fitted.gains[t] - gain).amax() < 0.05, "step {t}");
            for i in 0..2 {
                let v = fitted.cov[t][(i, i)];
                assert!((v / 0.04 - 1.0).abs() < 0.25, "step {t}: variance {v}");
            }
        }
    }

    #[test]
    fn bad_input_is_refused() {
        let (d, _, _) = data(3, 2, 0.0);
        let s = policy_samples(&d);
        let noise = DMatrix::identity(2, 2);
        assert!(fit(&s[..1], 1.0, &noise).is_err());
        assert!(fit(&s, 0.0, &noise).is_err());
        assert!(fit(&s, 1.0, &DMatrix::identity(3, 3)).is_err());
    }
}
