//! The S-step's loss: the network's mean regressed onto the C-step's controllers' means
//! at every sample's state, each step weighted by its controller's precision (Berkeley
//! GPS's `policy_opt`: `Σ (μ_θ(o) − μ*)ᵀ P (μ_θ(o) − μ*)`). No importance weights: a
//! plain supervised loss, which Burn's autodiff takes through any network, and through
//! time for a recurrent one.
//!
//! The network works in normalized torques (`u = m + s ⊙ ũ`), so a precision `P_t` in
//! N·m⁻² is `S P_t S` there (`S = diag(s)`), applied as its Cholesky factor `L_t`:
//! `dᵀ S P_t S d = ‖Lᵀ_t d‖²`.

use anyhow::{Result, bail, ensure};
use burn::tensor::{DType, Device, Tensor, TensorData};
use nalgebra::DMatrix;

/// `L_t` (lower triangular, `L_t L_tᵀ = S P_t S`) for each step's precision `P_t` in
/// torque units, as one `[T, A, A]` tensor.
pub fn precision_factors(
    precisions: &[DMatrix<f64>],
    action_std: &[f64],
    (device, dtype): (&Device, DType),
) -> Result<Tensor<3>> {
    let a = action_std.len();
    ensure!(!precisions.is_empty(), "no precisions");
    let mut values = Vec::with_capacity(precisions.len() * a * a);
    for (t, p) in precisions.iter().enumerate() {
        ensure!(p.shape() == (a, a), "precision {t} is not {a} × {a}");
        let scaled = DMatrix::from_fn(a, a, |i, j| action_std[i] * p[(i, j)] * action_std[j]);
        let Some(chol) = scaled.cholesky() else {
            bail!("the precision at step {t} is not positive definite");
        };
        let l = chol.l();
        values.extend(
            (0..a)
                .flat_map(|i| (0..a).map(move |j| (i, j)))
                .map(|(i, j)| l[(i, j)]),
        );
    }
    Ok(Tensor::from_data(
        TensorData::new(values, [precisions.len(), a, a]),
        (device, dtype),
    ))
}

/// `½ Σ_{t,n} ‖Lᵀ_t (mean − target)_{t,n}‖²` over the real steps (`mask`, `[T, N]`),
/// divided by their count. `mean` and `target` are `[T, N, A]`, normalized; `factors`
/// is [`precision_factors`]' `[T, A, A]`.
pub fn precision_weighted_loss(
    mean: Tensor<3>,
    target: Tensor<3>,
    factors: Tensor<3>,
    mask: Option<&Tensor<2>>,
) -> Tensor<1> {
    let [t_len, n, _] = mean.dims();
    // Row vectors d times L: (Lᵀ d)ᵀ, batched over the steps.
    let projected = (mean - target).matmul(factors);
    let per_step = (projected.clone() * projected)
        .sum_dim(2)
        .reshape([t_len, n]);
    match mask {
        None => per_step.mean().mul_scalar(0.5),
        Some(m) => {
            let count = m.clone().sum();
            (per_step * m.clone()).sum().div(count).mul_scalar(0.5)
        }
    }
}

/// What the S-step regresses: the network's inputs `[T, N, F]`, the controllers' means
/// `[T, N, A]` (both normalized), their precisions' factors ([`precision_factors`]) and
/// which steps are real.
pub struct Regression {
    pub features: Tensor<3>,
    pub targets: Tensor<3>,
    pub factors: Tensor<3>,
    pub mask: Option<Tensor<2>>,
}

impl Regression {
    /// The loss of `net`'s mean. The noise's log-stds stay in the graph with a zero
    /// gradient (the optimizers expect one per parameter): the S-step leaves the noise
    /// as it is.
    pub fn loss(&self, net: &crate::policy::PolicyNet) -> Tensor<1> {
        precision_weighted_loss(
            net.forward(self.features.clone()),
            self.targets.clone(),
            self.factors.clone(),
            self.mask.as_ref(),
        ) + net.log_std.val().sum().mul_scalar(0.0)
    }
}

/// The S-step: `net` (warm-started: the current policy) fitted to `data` by the
/// optimizer `config` says, on the whole batch.
pub fn fit(
    net: crate::policy::PolicyNet,
    data: &Regression,
    config: &crate::gps::OptimizerConfig,
) -> Result<(
    crate::policy::PolicyNet,
    crate::gps::optimizer::OptimizeReport,
)> {
    crate::gps::optimizer::minimize(config, net, |m| data.loss(m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::tests::noise;
    use crate::policy::{PolicyConfig, PolicyNet};

    const A: usize = crate::biped::ACTION_DIM;

    fn precisions(steps: usize) -> Vec<DMatrix<f64>> {
        (0..steps)
            .map(|t| {
                let b = DMatrix::from_fn(A, A, |i, j| noise(t * 1000 + i * 10 + j));
                &b * b.transpose() + DMatrix::identity(A, A) * 0.5
            })
            .collect()
    }

    fn tensor3(values: Vec<f64>, shape: [usize; 3], device: &Device) -> Tensor<3> {
        Tensor::from_data(TensorData::new(values, shape), (device, DType::F64))
    }

    #[test]
    fn the_loss_is_the_precision_weighted_squared_error_in_torques() {
        let device = Device::flex();
        let (t_len, n) = (4, 3);
        let std: Vec<f64> = (0..A).map(|k| 20.0 + 30.0 * k as f64).collect();
        let p = precisions(t_len);
        let len = t_len * n * A;
        let mean: Vec<f64> = (0..len).map(|k| noise(k + 5)).collect();
        let target: Vec<f64> = (0..len).map(|k| noise(k + 90_001)).collect();
        let mask: Vec<f64> = (0..t_len * n)
            .map(|k| if k % 4 == 1 { 0.0 } else { 1.0 })
            .collect();
        // By hand: the difference in N·m, its quadratic form with P_t, over real steps.
        let (mut sum, mut count) = (0.0, 0.0);
        for t in 0..t_len {
            for i in 0..n {
                let at = (t * n + i) * A;
                let d =
                    nalgebra::DVector::from_fn(A, |k, _| (mean[at + k] - target[at + k]) * std[k]);
                sum += mask[t * n + i] * (d.transpose() * &p[t] * &d)[(0, 0)];
                count += mask[t * n + i];
            }
        }
        let want = 0.5 * sum / count;
        let factors = precision_factors(&p, &std, (&device, DType::F64)).unwrap();
        let mask_t =
            Tensor::<2>::from_data(TensorData::new(mask, [t_len, n]), (&device, DType::F64));
        let got = precision_weighted_loss(
            tensor3(mean, [t_len, n, A], &device),
            tensor3(target, [t_len, n, A], &device),
            factors,
            Some(&mask_t),
        )
        .into_scalar::<f64>();
        assert!((got - want).abs() < 1e-9 * want.abs(), "{got} vs {want}");
    }

    #[test]
    fn the_recurrent_s_steps_gradient_matches_finite_differences() {
        let device = Device::flex().autodiff();
        let (t_len, n) = (12, 3);
        let features = tensor3(
            (0..t_len * n * crate::task::FEATURE_DIM)
                .map(|k| noise(k + 77))
                .collect(),
            [t_len, n, crate::task::FEATURE_DIM],
            &device,
        );
        let target = tensor3(
            (0..t_len * n * A)
                .map(|k| 0.5 * noise(k + 31_337))
                .collect(),
            [t_len, n, A],
            &device,
        );
        let std = vec![1.0; A];
        let factors = precision_factors(&precisions(t_len), &std, (&device, DType::F64)).unwrap();
        let loss = |net: &PolicyNet| {
            precision_weighted_loss(
                net.forward(features.clone()),
                target.clone(),
                factors.clone(),
                None,
            )
        };
        for preset in ["rnn20", "deep20"] {
            crate::gps::tests::check_gradient(
                PolicyConfig::preset(preset).unwrap(),
                &loss,
                &device,
                "the S-step's loss",
            );
        }
    }

    /// Inputs on a device, and a linear law's actions at them (normalized units) with
    /// `wobble` of noise on action 0 and action 1 alike.
    fn linear_teacher(
        t_len: usize,
        n: usize,
        wobble: f64,
        device: &Device,
    ) -> (Tensor<3>, Tensor<3>) {
        let f = crate::task::FEATURE_DIM;
        let x: Vec<f64> = (0..t_len * n * f).map(|k| noise(k + 3)).collect();
        let gain = |a: usize, j: usize| 0.3 * noise(50_000 + a * 100 + j);
        let u: Vec<f64> = (0..t_len * n)
            .flat_map(|r| {
                let x = &x[r * f..(r + 1) * f];
                (0..A)
                    .map(|a| {
                        let linear: f64 = (0..f).map(|j| gain(a, j) * x[j]).sum();
                        let extra = if a < 2 {
                            wobble * noise(90_000 + r * 7 + a)
                        } else {
                            0.0
                        };
                        linear + 0.1 * a as f64 + extra
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        (
            tensor3(x, [t_len, n, f], device),
            tensor3(u, [t_len, n, A], device),
        )
    }

    fn lbfgs(iterations: usize) -> crate::gps::OptimizerConfig {
        crate::gps::OptimizerConfig {
            iterations,
            ..crate::gps::OptimizerConfig::default()
        }
    }

    #[test]
    fn the_s_step_recovers_a_linear_controller_it_is_fed() {
        let device = Device::flex().autodiff();
        let (t_len, n) = (10, 8);
        let (features, targets) = linear_teacher(t_len, n, 0.0, &device);
        let identity = vec![DMatrix::identity(A, A); t_len];
        let data = Regression {
            features,
            targets: targets.clone(),
            factors: precision_factors(&identity, &[1.0; A], (&device, DType::F64)).unwrap(),
            mask: None,
        };
        let net = PolicyConfig::preset("deep20").unwrap().init_net(&device);
        let values = net.flat_parameters();
        let net = net.with_flat_parameters(&values, DType::F64);
        let before = data.loss(&net).into_scalar::<f64>();
        let (net, _) = fit(net, &data, &lbfgs(400)).unwrap();
        let after = data.loss(&net).into_scalar::<f64>();
        // The teacher's actions vary by about 1 (their mean square about their mean):
        // the fit leaves under a hundredth of that.
        let spread = (targets.clone() - targets.mean_dim(1))
            .powi_scalar(2)
            .mean()
            .into_scalar::<f64>();
        assert!(
            after < 0.01 * 0.5 * spread,
            "loss {before} → {after}, spread {spread}"
        );
    }

    #[test]
    fn a_precise_action_is_fitted_more_tightly_than_a_vague_one() {
        // Noise on actions 0 and 1 alike, which 200 iterations do not fit to zero;
        // action 0's precision is 100 times action 1's, so its residual ends smaller
        // (with equal precisions the two end alike: 1.9e-4 and 1.2e-4).
        let device = Device::flex().autodiff();
        let (t_len, n) = (10, 8);
        let (features, targets) = linear_teacher(t_len, n, 0.5, &device);
        let mut precision = DMatrix::identity(A, A);
        precision[(0, 0)] = 100.0;
        let data = Regression {
            features: features.clone(),
            targets: targets.clone(),
            factors: precision_factors(&vec![precision; t_len], &[1.0; A], (&device, DType::F64))
                .unwrap(),
            mask: None,
        };
        let net = PolicyConfig::preset("shallow50").unwrap().init_net(&device);
        let values = net.flat_parameters();
        let net = net.with_flat_parameters(&values, DType::F64);
        let (net, _) = fit(net, &data, &lbfgs(200)).unwrap();
        let residual = (net.forward(features) - targets)
            .powi_scalar(2)
            .mean_dim(0)
            .mean_dim(1);
        let r: Vec<f64> = residual
            .into_data()
            .convert::<f64>()
            .try_to_vec::<f64>()
            .unwrap();
        assert!(r[0] < 0.5 * r[1], "mean squared residuals by action: {r:?}");
    }

    #[test]
    fn a_precision_that_is_not_positive_definite_is_refused() {
        let device = Device::flex();
        let mut p = precisions(2);
        p[1][(0, 0)] = -100.0;
        assert!(precision_factors(&p, &[1.0; A], (&device, DType::F32)).is_err());
        assert!(precision_factors(&p[..1], &[1.0; 3], (&device, DType::F32)).is_err());
    }
}
