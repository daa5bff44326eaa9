//! Tests of the GPS losses against independent truths: normalized weights, invariance
//! to the scale of q, the plain sum of rewards, finite-difference gradients through
//! every architecture (in f64), and LBFGS fitting a known teacher.

use burn::optim::GradientsParams;
use burn::tensor::{DType, Device, Tensor};

use super::objective::{ImportanceBatch, gps_objective, normalized_weights, supervised_loss};
use super::optimizer::{Method, OptimizerConfig, flat_gradient, minimize};
use super::samples::SampleSet;
use crate::policy::tests::{noise, presets, trajectories};
use crate::policy::{
    Activation, InferencePolicy, Normalization, PolicyConfig, PolicyNet, TrajectoryBatch,
};
use crate::rollout::Trajectory;

fn importance(
    n: usize,
    steps: usize,
    groups: usize,
    shift: f64,
    device: &Device,
) -> ImportanceBatch {
    let log_q: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            let mut acc = 0.0;
            (0..steps)
                .map(|t| {
                    acc += -8.0 + 3.0 * noise(1000 + i * 1000 + t);
                    acc + shift
                })
                .collect()
        })
        .collect();
    let rewards: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..steps)
                .map(|t| -10.0 + 4.0 * noise(77 + i * 999 + t))
                .collect()
        })
        .collect();
    let per = n / groups;
    let ranges = (0..groups)
        .map(|g| g * per..if g + 1 == groups { n } else { (g + 1) * per })
        .collect();
    ImportanceBatch::new(&log_q, &rewards, steps, ranges, device).unwrap()
}

fn log_pi(n: usize, steps: usize, device: &Device) -> Tensor<2> {
    let v: Vec<f32> = (0..n * steps)
        .map(|k| (-8.0 + 3.0 * noise(k)) as f32)
        .collect();
    Tensor::from_data(burn::tensor::TensorData::new(v, [steps, n]), device)
}

#[test]
fn weights_sum_to_one_at_every_step_and_terrain() {
    let device = Device::flex();
    let (n, steps) = (12, 40);
    let batch = importance(n, steps, 3, 0.0, &device);
    let w = normalized_weights(log_pi(n, steps, &device), &batch)
        .into_data()
        .convert::<f64>();
    let w = w.as_slice::<f64>().unwrap();
    for t in 0..steps {
        for g in &batch.groups {
            let s: f64 = g.clone().map(|i| w[t * n + i]).sum();
            assert!((s - 1.0).abs() < 1e-5, "step {t} group {g:?}: {s}");
        }
    }
}

#[test]
fn a_constant_in_log_q_leaves_the_estimate_and_shifts_phi_by_the_regularizer_only() {
    // Φ's log Z_t shifts by −c at every step and terrain; the estimate is unchanged.
    let device = Device::flex();
    let (n, steps, groups, c, wr) = (10, 30, 2, 5.0, 0.3);
    let a = gps_objective(
        log_pi(n, steps, &device),
        &importance(n, steps, groups, 0.0, &device),
        wr,
    );
    let b = gps_objective(
        log_pi(n, steps, &device),
        &importance(n, steps, groups, c, &device),
        wr,
    );
    let (ea, eb) = (
        a.estimate.into_scalar::<f64>(),
        b.estimate.into_scalar::<f64>(),
    );
    assert!((ea - eb).abs() < 1e-4 * ea.abs(), "{ea} vs {eb}");
    let (pa, pb) = (a.phi.into_scalar::<f64>(), b.phi.into_scalar::<f64>());
    let expected = pa - wr * (steps * groups) as f64 * c;
    assert!(
        (pb - expected).abs() < 1e-4 * expected.abs(),
        "{pb} vs {expected}"
    );
}

#[test]
fn with_one_sample_per_terrain_and_no_regularizer_phi_is_the_sum_of_rewards() {
    let device = Device::flex();
    let (n, steps) = (3, 25);
    let batch = importance(n, steps, 3, 0.0, &device);
    let phi = gps_objective(log_pi(n, steps, &device), &batch, 0.0)
        .phi
        .into_scalar::<f64>();
    let rewards = batch.rewards.clone().sum().into_scalar::<f64>();
    assert!(
        (phi - rewards).abs() < 1e-4 * rewards.abs(),
        "{phi} vs {rewards}"
    );
}

#[test]
fn an_absorbed_samples_weight_ignores_the_policy_after_its_failure() {
    // Sample 1 of 4 (one terrain) fails at step 12 of 30: with its last 18 steps absorbed,
    // any change of log π there leaves the weights and the estimate as they were, while
    // a change before the failure moves them. Every step live is the unmasked batch,
    // bit for bit.
    let device = Device::flex();
    let (n, steps, failure) = (4, 30, 12);
    let batch = || importance(n, steps, 1, 0.0, &device);
    let all_live = batch().with_live_steps(&[steps; 4], &device);
    let read = |t: Tensor<2>| t.into_data().convert::<f64>().try_to_vec::<f64>().unwrap();
    let plain = read(normalized_weights(log_pi(n, steps, &device), &batch()));
    assert_eq!(
        plain,
        read(normalized_weights(log_pi(n, steps, &device), &all_live))
    );
    let absorbed = batch().with_live_steps(&[steps, failure, steps, steps], &device);
    let bump = |from: usize| {
        let mut v = read(log_pi(n, steps, &device).cast(DType::F64));
        for t in from..steps {
            v[t * n + 1] -= 3.0;
        }
        Tensor::<2>::from_data(
            burn::tensor::TensorData::new(v, [steps, n]),
            (&device, DType::F64),
        )
    };
    let estimate = |lp: Tensor<2>| {
        gps_objective(lp, &absorbed, 0.0)
            .estimate
            .into_scalar::<f64>()
    };
    let base = estimate(log_pi(n, steps, &device));
    assert_eq!(
        read(normalized_weights(bump(failure), &absorbed)),
        read(normalized_weights(
            log_pi(n, steps, &device).cast(DType::F64),
            &absorbed
        ))
    );
    assert!((estimate(bump(failure)) - base).abs() < 1e-9 * base.abs());
    assert!((estimate(bump(failure - 1)) - base).abs() > 1e-6 * base.abs());
    // The unmasked batch's estimate moves with the post-failure change.
    let unmasked = |lp: Tensor<2>| {
        gps_objective(lp, &batch(), 0.0)
            .estimate
            .into_scalar::<f64>()
    };
    assert!((unmasked(bump(failure)) - unmasked(log_pi(n, steps, &device))).abs() > 1e-6);
}

/// Burn's gradient of `loss` against central differences on a spread of coordinates.
pub(crate) fn check_gradient(
    config: PolicyConfig,
    loss: &dyn Fn(&PolicyNet) -> Tensor<1>,
    device: &Device,
    label: &str,
) {
    check_gradient_to(config, loss, device, label, 1e-3)
}

/// [`check_gradient`] with the gradient's size below which the error is judged in
/// absolute terms (1e-5 of `floor`): finite differences of Φ round off by about 1e-8.
fn check_gradient_to(
    config: PolicyConfig,
    loss: &dyn Fn(&PolicyNet) -> Tensor<1>,
    device: &Device,
    label: &str,
    floor: f64,
) {
    let base = config.init_net(device);
    let n = base.flat_parameters().len();
    let values: Vec<f64> = (0..n).map(|k| 0.3 * noise(4242 + k)).collect();
    let net = base.with_flat_parameters(&values, DType::F64);
    let l = loss(&net);
    let grads = GradientsParams::from_grads(l.backward(), &net);
    let analytic = flat_gradient(&net, &grads);
    assert_eq!(analytic.len(), n);
    // Φ is a sum of thousands; this step keeps round-off (≈1e-16·|Φ|/ε) far below the tolerance.
    let eps = 1e-5;
    // A spread of coordinates, always including the first and last (the log-stds).
    let coords: Vec<usize> = (0..14).map(|j| j * (n - 1) / 13).collect();
    for &k in &coords {
        let eval = |delta: f64| {
            let mut v = values.clone();
            v[k] += delta;
            let perturbed = config.init_net(device).with_flat_parameters(&v, DType::F64);
            loss(&perturbed).into_scalar::<f64>()
        };
        let fd = (eval(eps) - eval(-eps)) / (2.0 * eps);
        let scale = fd.abs().max(analytic[k].abs()).max(floor);
        assert!(
            (fd - analytic[k]).abs() / scale < 1e-5,
            "{label} {config:?} coordinate {k}: autodiff {} vs finite differences {fd}",
            analytic[k]
        );
    }
}

fn f64_batch(
    trajs: &[Trajectory],
    steps: usize,
    device: &Device,
) -> (TrajectoryBatch, Normalization) {
    let refs: Vec<&Trajectory> = trajs.iter().collect();
    let norm = Normalization::fit(&refs).unwrap();
    let mut batch = TrajectoryBatch::new(&refs, steps, &norm, device).unwrap();
    batch.features = batch.features.cast(DType::F64);
    batch.actions = batch.actions.cast(DType::F64);
    (batch, norm)
}

#[test]
fn autodiff_gradients_of_both_losses_match_finite_differences() {
    let device = Device::flex().autodiff();
    // 50 steps: the recurrent nets are differentiated through 50 time steps.
    let (n, steps) = (4, 50);
    let trajs = trajectories(n, steps);
    let (batch, norm) = f64_batch(&trajs, steps, &device);
    let mut imp = importance(n, steps, 2, 0.0, &device);
    imp.log_q = imp.log_q.cast(DType::F64);
    imp.rewards = imp.rewards.cast(DType::F64);
    let jac = norm.log_jacobian();
    for config in presets() {
        for activation in [Activation::Softplus, Activation::Relu] {
            let config = PolicyConfig {
                activation,
                ..config
            };
            let log_pi = |m: &PolicyNet| {
                m.log_prob(batch.features.clone(), batch.actions.clone())
                    .add_scalar(jac)
            };
            check_gradient(
                config,
                &|m| supervised_loss(log_pi(m)),
                &device,
                "supervised",
            );
            check_gradient(
                config,
                &|m| gps_objective(log_pi(m), &imp, 0.1).phi,
                &device,
                "GPS Φ",
            );
        }
    }
}

#[test]
fn dropout_at_rate_zero_changes_neither_phi_nor_its_gradient_by_a_bit() {
    use super::objective::loss_and_gradient_by_parts;
    use crate::policy::Dropout;
    // f32, as `train` runs it: the masked path with masks of exact ones against the
    // unmasked path, for every architecture.
    let device = Device::flex().autodiff();
    let (n, steps) = (8, 30);
    let trajs = trajectories(n, steps);
    let refs: Vec<&Trajectory> = trajs.iter().collect();
    let norm = Normalization::fit(&refs).unwrap();
    let batch = TrajectoryBatch::new(&refs, steps, &norm, &device).unwrap();
    let imp = importance(n, steps, 2, 0.0, &device);
    let terrains: Vec<_> = (0..imp.groups.len()).map(|g| imp.terrain(g)).collect();
    for config in presets() {
        let net = config.init_net(&device);
        let zero = Dropout::uniform(0.0, config.hidden_layers()).unwrap();
        let run = |batch: TrajectoryBatch| {
            let (value, grads) = loss_and_gradient_by_parts(
                &net,
                &batch.split_groups(&imp.groups, 2),
                |m, c| {
                    m.log_prob_masked(
                        c.features.clone(),
                        c.actions.clone(),
                        None,
                        c.dropout.as_deref(),
                    )
                },
                |g, log_pi| gps_objective(log_pi, &terrains[g], 0.1).phi,
            );
            (value, flat_gradient(&net, &grads))
        };
        let masked = batch.clone().with_dropout(&zero, config.hidden, 3);
        assert!(masked.dropout.is_some());
        let (plain, with_zero) = (run(batch.clone()), run(masked));
        assert_eq!(plain.0.to_bits(), with_zero.0.to_bits(), "{config:?}");
        for (a, b) in plain.1.iter().zip(&with_zero.1) {
            assert_eq!(a.to_bits(), b.to_bits(), "{config:?}");
        }
        // A real rate changes Φ: the masks reach the loss.
        let half = Dropout::uniform(0.5, config.hidden_layers()).unwrap();
        let dropped = run(batch.clone().with_dropout(&half, config.hidden, 3));
        assert_ne!(plain.0, dropped.0, "{config:?}");
    }
}

#[test]
fn with_dropout_masks_fixed_the_gradient_of_phi_matches_finite_differences() {
    use crate::policy::Dropout;
    let device = Device::flex().autodiff();
    let (n, steps) = (4, 30);
    let trajs = trajectories(n, steps);
    let (batch, norm) = f64_batch(&trajs, steps, &device);
    let mut imp = importance(n, steps, 2, 0.0, &device);
    imp.log_q = imp.log_q.cast(DType::F64);
    imp.rewards = imp.rewards.cast(DType::F64);
    let jac = norm.log_jacobian();
    for config in presets() {
        for activation in [Activation::Softplus, Activation::Relu] {
            let config = PolicyConfig {
                activation,
                ..config
            };
            let dropout = Dropout::uniform(0.3, config.hidden_layers()).unwrap();
            let batch = batch.clone().with_dropout(&dropout, config.hidden, 11);
            let masks = batch.dropout.clone().unwrap();
            assert_eq!(masks[0].dtype(), DType::F64);
            // The units a mask drops leave some gradients near 0: judged to 1e-6 there.
            check_gradient_to(
                config,
                &|m| {
                    let log_pi = m
                        .log_prob_masked(
                            batch.features.clone(),
                            batch.actions.clone(),
                            None,
                            Some(&masks),
                        )
                        .add_scalar(jac);
                    gps_objective(log_pi, &imp, 0.1).phi
                },
                &device,
                "GPS Φ with dropout",
                0.1,
            );
        }
    }
}

#[test]
fn lbfgs_fits_a_deep50_student_to_a_known_teacher() {
    let device = Device::flex().autodiff();
    let config = PolicyConfig::preset("deep50").unwrap();
    let (n, steps) = (40, 50);
    // The teacher: a fixed deep 50 net; the data: its mean actions plus its own noise.
    let teacher_values: Vec<f64> = {
        let k = config.weights_and_biases() + 6;
        (0..k)
            .map(|j| {
                if j + 6 >= k {
                    0.5f64.ln()
                } else {
                    0.35 * noise(9 + j)
                }
            })
            .collect()
    };
    let teacher = config
        .init_net(&device)
        .with_flat_parameters(&teacher_values, DType::F32);
    let mut trajs = trajectories(n, steps);
    let policy = crate::policy::Policy {
        config,
        normalization: Normalization::identity(),
        net: teacher.clone(),
    };
    let inference = InferencePolicy::new(&policy);
    for (i, traj) in trajs.iter_mut().enumerate() {
        let mut state = inference.initial_state();
        for t in 0..steps {
            let mean = inference.mean(&traj.features[t], &mut state);
            let std = inference.torque_std();
            for k in 0..6 {
                // A Gaussian draw from two uniforms (Box–Muller).
                let (a, b) = (
                    0.5 + 0.5 * noise(5 + i * 7919 + t * 13 + k),
                    0.5 + 0.5 * noise(11 + i * 104_729 + t * 17 + k),
                );
                let z = (-2.0 * a.max(1e-12).ln()).sqrt() * (std::f64::consts::TAU * b).cos();
                traj.actions[t][k] = mean[k] + std[k] * z;
            }
        }
    }
    let refs: Vec<&Trajectory> = trajs.iter().collect();
    let batch = TrajectoryBatch::new(&refs, steps, &Normalization::identity(), &device).unwrap();
    let loss =
        |m: &PolicyNet| supervised_loss(m.log_prob(batch.features.clone(), batch.actions.clone()));
    let teacher_loss = loss(&teacher).into_scalar::<f64>();
    let student = config.init_net(&device);
    let optimizer = OptimizerConfig {
        method: Method::Lbfgs,
        iterations: 400,
        history: 20,
        ..OptimizerConfig::default()
    };
    let (_, report) = minimize(&optimizer, student, loss).unwrap();
    eprintln!(
        "student {} → {} ({} evaluations), teacher {teacher_loss}",
        report.initial_loss, report.final_loss, report.evaluations
    );
    assert!(
        report.final_loss <= teacher_loss + 0.01 * teacher_loss.abs(),
        "student {} vs teacher {teacher_loss} (from {})",
        report.final_loss,
        report.initial_loss
    );
}

#[test]
fn a_nan_objective_is_an_error_not_a_result() {
    let device = Device::flex().autodiff();
    let net = PolicyConfig::preset("deep20").unwrap().init_net(&device);
    for method in [
        Method::Lbfgs,
        Method::GradientDescent,
        Method::Sgd,
        Method::Adam,
    ] {
        let config = OptimizerConfig {
            method,
            iterations: 3,
            ..OptimizerConfig::default()
        };
        let err = minimize(&config, net.clone(), |m| {
            m.log_std.val().sum().mul_scalar(f64::NAN)
        })
        .err()
        .unwrap_or_else(|| panic!("{method:?} accepted a NaN objective"));
        assert!(format!("{err:#}").contains("not finite"), "{err:#}");
    }
}

/// s · Σ aᵢ (Wᵢ − Cᵢ)² over the output layer's weights, with aᵢ ∈ [1, 10]: its
/// minimizer is C, and gradient descent with a line search must find it along the same
/// path whatever the scale s (GPS's Φ is 10⁴–10⁶ and grows with w_r).
fn scaled_quadratic(
    net: &PolicyNet,
    scale: f64,
) -> (Tensor<2>, impl Fn(&PolicyNet) -> Tensor<1> + use<>) {
    let device = net.output.weight.val().device();
    let dtype = net.output.weight.val().dtype();
    let shape = net.output.weight.val().shape();
    let n = shape.num_elements();
    let weights = Tensor::<2>::from_data(
        burn::tensor::TensorData::new(
            (0..n)
                .map(|i| 1.0 + 9.0 * (0.5 + 0.5 * noise(i)))
                .collect::<Vec<f64>>(),
            shape.clone(),
        ),
        (&device, dtype),
    );
    let target = Tensor::<2>::from_data(
        burn::tensor::TensorData::new(
            (0..n).map(|i| noise(7 + 3 * i)).collect::<Vec<f64>>(),
            shape,
        ),
        (&device, dtype),
    );
    let c = target.clone();
    let loss = move |m: &PolicyNet| {
        let e = m.output.weight.val() - c.clone();
        (weights.clone() * e.clone() * e).sum().mul_scalar(scale)
    };
    (target, loss)
}

#[test]
fn gradient_descent_with_a_line_search_finds_a_quadratic_minimum_whatever_its_scale() {
    // In f64, so that the two scales' paths agree to rounding all the way.
    let device = Device::flex().autodiff();
    let net = PolicyConfig::preset("deep20").unwrap().init_net(&device);
    let net = net
        .clone()
        .with_flat_parameters(&net.flat_parameters(), DType::F64);
    let config = OptimizerConfig {
        method: Method::GradientDescent,
        iterations: 150,
        ..OptimizerConfig::default()
    };
    let mut paths = Vec::new();
    for scale in [1e4, 1e6] {
        let (target, loss) = scaled_quadratic(&net, scale);
        let mut values = Vec::new();
        let (found, report) = minimize(&config, net.clone(), |m| {
            let l = loss(m);
            values.push(l.clone().into_scalar::<f64>() / scale);
            l
        })
        .unwrap();
        let error = (found.output.weight.val() - target)
            .abs()
            .max()
            .into_scalar::<f64>();
        assert!(
            error < 1e-3,
            "scale {scale}: |W − C|∞ = {error} after {} evaluations",
            report.evaluations
        );
        assert!(report.final_loss < 1e-6 * report.initial_loss, "{report:?}");
        assert!(report.evaluations <= 150 * 5 / 4 + 5 + 1, "{report:?}");
        paths.push(values);
    }
    // The same trial points at both scales, until the values come down to rounding
    // (where the two runs' last steps part).
    let above = |p: &[f64]| p.iter().take_while(|v| **v > 1e-8 * p[0]).count();
    assert_eq!(above(&paths[0]), above(&paths[1]));
    assert!(above(&paths[0]) > 20, "{}", above(&paths[0]));
    // To rounding: relative to each value and to where the path started, since the
    // flex backend's parallel sums may add in another order from run to run, and that
    // difference, a few ulps of the first value, stays while the values fall.
    let start = paths[0][0].abs();
    for (a, b) in paths[0].iter().zip(&paths[1]).take(above(&paths[0])) {
        assert!((a - b).abs() <= 1e-6 * a.abs() + 1e-9 * start, "{a} vs {b}");
    }
}

#[test]
fn gradient_descent_returns_its_last_point_lower_than_its_first_and_takes_no_momentum() {
    // The returned network is the last accepted point: its loss is the report's final
    // loss, below the first.
    let device = Device::flex().autodiff();
    let net = PolicyConfig {
        activation: Activation::Relu,
        ..PolicyConfig::preset("shallow50").unwrap()
    }
    .init_net(&device);
    let (_, loss) = scaled_quadratic(&net, 3e5);
    let config = OptimizerConfig {
        method: Method::GradientDescent,
        iterations: 5,
        ..OptimizerConfig::default()
    };
    let (found, report) = minimize(&config, net, &loss).unwrap();
    assert!(report.final_loss < report.initial_loss, "{report:?}");
    assert_eq!(loss(&found).into_scalar::<f64>(), report.final_loss);
    let momentum = OptimizerConfig {
        momentum: 0.9,
        ..config
    };
    assert!(
        momentum.validate().is_err(),
        "momentum belongs to sgd alone"
    );
}

#[test]
fn the_step_size_follows_a_half_cosine_to_its_final_value() {
    let config = OptimizerConfig {
        method: Method::Adam,
        iterations: 101,
        learning_rate: 1e-2,
        final_learning_rate: Some(1e-4),
        ..OptimizerConfig::default()
    };
    let at = |k| config.learning_rate_at(k);
    assert!((at(0) - 1e-2).abs() < 1e-15);
    assert!((at(100) - 1e-4).abs() < 1e-15);
    // Halfway, cos(π/2) = 0: the mean of the two ends.
    assert!((at(50) - 0.5 * (1e-2 + 1e-4)).abs() < 1e-12);
    // cos(π/4) = √½ at a quarter.
    let quarter = 1e-4 + (1e-2 - 1e-4) * 0.5 * (1.0 + 0.5f64.sqrt());
    assert!((at(25) - quarter).abs() < 1e-12);
    assert!((1..=100).all(|k| at(k) < at(k - 1)));
    let constant = OptimizerConfig {
        final_learning_rate: None,
        ..config
    };
    assert!((0..=100).all(|k| constant.learning_rate_at(k) == 1e-2));
    assert!(
        OptimizerConfig {
            final_learning_rate: Some(-1.0),
            ..config
        }
        .validate()
        .is_err()
    );
}

#[test]
fn the_chunked_gradient_is_the_whole_batch_gradient() {
    use super::objective::{loss_and_gradient_by_chunks, loss_and_gradient_by_parts};
    let device = Device::flex().autodiff();
    let (n, steps) = (6, 30);
    let trajs = trajectories(n, steps);
    let (batch, _) = f64_batch(&trajs, steps, &device);
    let mut imp = importance(n, steps, 2, 0.0, &device);
    imp.log_q = imp.log_q.cast(DType::F64);
    imp.rewards = imp.rewards.cast(DType::F64);
    for name in ["deep20", "rnn20"] {
        let config = PolicyConfig::preset(name).unwrap();
        let base = config.init_net(&device);
        let values: Vec<f64> = (0..base.flat_parameters().len())
            .map(|k| 0.3 * noise(99 + k))
            .collect();
        let net = base.with_flat_parameters(&values, DType::F64);
        let whole = gps_objective(
            net.log_prob(batch.features.clone(), batch.actions.clone()),
            &imp,
            0.2,
        )
        .phi;
        let value = whole.clone().into_scalar::<f64>();
        let expected = flat_gradient(&net, &GradientsParams::from_grads(whole.backward(), &net));
        // Φ by terrain, as `train` runs it: the parts' sum.
        let terrains: Vec<_> = (0..imp.groups.len()).map(|g| imp.terrain(g)).collect();
        for parts in [1, 2, 4] {
            let by_chunks = loss_and_gradient_by_chunks(
                &net,
                &batch.clone().split(parts),
                |m, c| m.log_prob(c.features.clone(), c.actions.clone()),
                |log_pi| gps_objective(log_pi, &imp, 0.2).phi,
            );
            let by_terrain = loss_and_gradient_by_parts(
                &net,
                &batch.clone().split_groups(&imp.groups, parts.min(3)),
                |m, c| m.log_prob(c.features.clone(), c.actions.clone()),
                |g, log_pi| gps_objective(log_pi, &terrains[g], 0.2).phi,
            );
            for (v, grads) in [by_chunks, by_terrain] {
                assert!(
                    (v - value).abs() < 1e-9 * value.abs(),
                    "{name} {parts}: {v} vs {value}"
                );
                let got = flat_gradient(&net, &grads);
                for (k, (a, b)) in got.iter().zip(&expected).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                        "{name} {parts} [{k}]: {a} vs {b}"
                    );
                }
            }
        }
    }
}

#[test]
fn phi_and_its_gradient_do_not_depend_on_the_number_of_threads() {
    use super::objective::loss_and_gradient_by_parts;
    // f32, as `train` runs it, at a size where gemm splits the first layer's products
    // over threads (9600 rows × 30 × 50 ≥ 192³): one thread and two give the same bits.
    let device = Device::flex().autodiff();
    let (n, steps) = (48, 200);
    let trajs = trajectories(n, steps);
    let refs: Vec<&Trajectory> = trajs.iter().collect();
    let norm = Normalization::fit(&refs).unwrap();
    let batch = TrajectoryBatch::new(&refs, steps, &norm, &device).unwrap();
    let imp = importance(n, steps, 2, 0.0, &device);
    let terrains: Vec<_> = (0..imp.groups.len()).map(|g| imp.terrain(g)).collect();
    let net = PolicyConfig::preset("deep50").unwrap().init_net(&device);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let (value, grads) = loss_and_gradient_by_parts(
                &net,
                &batch.clone().split_groups(&imp.groups, 2),
                |m, c| m.log_prob(c.features.clone(), c.actions.clone()),
                |g, log_pi| gps_objective(log_pi, &terrains[g], 0.1).phi,
            );
            (value, flat_gradient(&net, &grads))
        })
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(
        one.0.to_bits(),
        two.0.to_bits(),
        "Φ: {} vs {}",
        one.0,
        two.0
    );
    assert_eq!(one.1.len(), two.1.len());
    for (k, (a, b)) in one.1.iter().zip(&two.1).enumerate() {
        assert_eq!(a.to_bits(), b.to_bits(), "gradient [{k}]: {a} vs {b}");
    }
}

/// `log Σ exp`, written plainly in f64.
fn plain_log_sum_exp(values: &[f64]) -> f64 {
    let m = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    m + values.iter().map(|v| (v - m).exp()).sum::<f64>().ln()
}

#[test]
fn the_objective_equals_importance_weights_computed_by_hand() {
    // The production path (gps_objective) against the estimator written out in f64:
    // ρ_t^i = exp(Σ_{s≤t} log π_s^i − log q_t^i), w_t^i = ρ_t^i / Σ_j ρ_t^j per terrain,
    // estimate = Σ_terrains Σ_t Σ_i w_t^i r_t^i, Φ = estimate + w_r Σ_terrains Σ_t log Z_t.
    let device = Device::flex();
    let (n, steps, groups, wr) = (12, 40, 3, 0.25);
    let batch = importance(n, steps, groups, 0.0, &device);
    let pi = log_pi(n, steps, &device);
    let read = |t: Tensor<2>| t.into_data().convert::<f64>().try_to_vec::<f64>().unwrap();
    let (log_pi_v, log_q_v, rewards_v) = (
        read(pi.clone()),
        read(batch.log_q.clone()),
        read(batch.rewards.clone()),
    );
    let at = |v: &[f64], t: usize, i: usize| v[t * n + i];
    let (mut estimate, mut regularizer) = (0.0, 0.0);
    for g in &batch.groups {
        let mut cum = vec![0.0; n];
        for t in 0..steps {
            let log_rho: Vec<f64> = g
                .clone()
                .map(|i| {
                    cum[i] += at(&log_pi_v, t, i);
                    cum[i] - at(&log_q_v, t, i)
                })
                .collect();
            let log_z = plain_log_sum_exp(&log_rho);
            regularizer += log_z;
            for (j, i) in g.clone().enumerate() {
                estimate += (log_rho[j] - log_z).exp() * at(&rewards_v, t, i);
            }
        }
    }
    let objective = gps_objective(pi.clone(), &batch, wr);
    let (e, phi) = (
        objective.estimate.into_scalar::<f64>(),
        objective.phi.into_scalar::<f64>(),
    );
    assert!(
        (e - estimate).abs() < 1e-4 * estimate.abs(),
        "{e} vs {estimate}"
    );
    let expected = estimate + wr * regularizer;
    assert!(
        (phi - expected).abs() < 1e-4 * expected.abs(),
        "{phi} vs {expected}"
    );
    // The weights differ from uniform, so the check above is not the plain mean.
    let w = read(normalized_weights(pi, &batch));
    let spread =
        w.iter().copied().fold(0.0f64, f64::max) - w.iter().copied().fold(1.0f64, f64::min);
    assert!(spread > 0.1, "{spread}");
}

#[test]
fn log_ratios_over_700_steps_match_an_f64_reference() {
    // A run's scale: 700 steps of log π ≈ −15 each, so Σ log π and log q reach −10⁴
    // while their difference, log ρ, stays within a few nats. f32 sums of that size round
    // by about 10⁻³ per step; the weights and the estimate must match f64 to far less.
    let device = Device::flex();
    let (n, steps) = (8, 700);
    let pi: Vec<f32> = (0..n * steps)
        .map(|k| (-15.0 + 3.0 * noise(k)) as f32)
        .collect();
    let mut log_q = vec![vec![0.0; steps]; n];
    let mut rewards = vec![vec![0.0; steps]; n];
    let mut cum = vec![vec![0.0; steps]; n];
    for i in 0..n {
        let mut acc = 0.0;
        for t in 0..steps {
            acc += f64::from(pi[t * n + i]);
            cum[i][t] = acc;
            log_q[i][t] = acc + 0.1 * (i as f64) + 0.02 * noise(5000 + i * steps + t) * t as f64;
            rewards[i][t] = -10.0 + 4.0 * noise(9000 + i * steps + t);
        }
    }
    let groups = vec![0..n / 2, n / 2..n];
    let batch = ImportanceBatch::new(&log_q, &rewards, steps, groups.clone(), &device).unwrap();
    let pi = Tensor::from_data(burn::tensor::TensorData::new(pi, [steps, n]), &device);
    let w = normalized_weights(pi.clone(), &batch)
        .into_data()
        .convert::<f64>()
        .try_to_vec::<f64>()
        .unwrap();
    let mut estimate = 0.0;
    let mut worst = 0.0f64;
    for g in &groups {
        for t in 0..steps {
            let log_rho: Vec<f64> = g.clone().map(|i| cum[i][t] - log_q[i][t]).collect();
            let log_z = plain_log_sum_exp(&log_rho);
            for (j, i) in g.clone().enumerate() {
                let expected = (log_rho[j] - log_z).exp();
                worst = worst.max((w[t * n + i] - expected).abs());
                estimate += expected * rewards[i][t];
            }
        }
    }
    assert!(worst < 1e-9, "weights differ from f64 by up to {worst}");
    let e = gps_objective(pi, &batch, 0.0).estimate.into_scalar::<f64>();
    assert!(
        (e - estimate).abs() < 1e-9 * estimate.abs(),
        "{e} vs {estimate}"
    );
}

/// A DDP source over `steps` steps without gains: a Gaussian around `means` (zero torques
/// when none) with spread `sigma` on each torque.
fn diagonal_source(
    steps: usize,
    sigma: [f64; 6],
    means: Option<&[Vec<f64>]>,
) -> crate::ddp::LinearGaussian {
    crate::ddp::LinearGaussian {
        state_dim: crate::biped::STATE_DIM,
        action_dim: 6,
        states: vec![vec![0.0; crate::biped::STATE_DIM]; steps],
        actions: means.map_or_else(|| vec![vec![0.0; 6]; steps], <[_]>::to_vec),
        gains: vec![vec![0.0; 6 * crate::biped::STATE_DIM]; steps],
        cov_chol: (0..steps)
            .map(|_| {
                let mut l = vec![0.0; 36];
                for k in 0..6 {
                    l[k * 7] = sigma[k];
                }
                l
            })
            .collect(),
        demonstrator: None,
    }
}

#[test]
fn the_mixture_density_of_the_sample_set_equals_a_direct_computation() {
    use crate::policy::tests::random_policy;
    use crate::terrain::{Terrain, TerrainSpec};
    use std::sync::Arc;

    let device = Device::flex();
    let steps = 12;
    let terrain = Arc::new(Terrain::generate("t", 1, TerrainSpec::default()));
    let mut trajs = trajectories(8, steps);
    for t in &mut trajs {
        t.terrain = "t".into();
    }
    // DDP's sources: Gaussians around fixed torques with known diagonal spreads.
    let gaussian_source =
        |sigma: [f64; 6], means: &[Vec<f64>]| diagonal_source(steps, sigma, Some(means));
    let sigma = [30.0, 25.0, 20.0, 35.0, 15.0, 40.0];
    let means: Vec<Vec<f64>> = (0..steps)
        .map(|t| (0..6).map(|k| 10.0 * noise(900 + 6 * t + k)).collect())
        .collect();
    let ddp = gaussian_source(sigma, &means);
    // The adaptive step's: other means, other spreads.
    let sigma2 = [12.0, 18.0, 22.0, 9.0, 30.0, 14.0];
    let means2: Vec<Vec<f64>> = (0..steps)
        .map(|t| (0..6).map(|k| 15.0 * noise(1700 + 6 * t + k)).collect())
        .collect();
    let adapted = gaussian_source(sigma2, &means2);
    let gaussian = |u: &[f64], mean: &[f64], std: &[f64]| -> f64 {
        (0..6)
            .map(|k| {
                let z = (u[k] - mean[k]) / std[k];
                -0.5 * z * z - std[k].ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
            })
            .sum()
    };
    // Two policies join with 2 and 1 samples, then an adapted DDP source with 2: counts
    // 3, 2, 1, 2.
    let config = PolicyConfig {
        architecture: crate::policy::Architecture::Deep,
        hidden: 8,
        activation: Activation::Softplus,
        init_log_std: 0.0,
        dropout: crate::policy::Dropout::OFF,
        dropout_in_fit: true,
    };
    let policies = [
        random_policy(config, &device, 1),
        random_policy(config, &device, 2),
    ];
    let mut set = SampleSet::new(vec![(terrain, ddp, trajs[..3].to_vec())], steps);
    set.add_policy(policies[0].clone(), vec![trajs[3..5].to_vec()], &device)
        .unwrap();
    set.add_policy(policies[1].clone(), vec![trajs[5..6].to_vec()], &device)
        .unwrap();
    set.add_guiding(vec![adapted], vec![trajs[6..].to_vec()], &device)
        .unwrap();
    assert_eq!(set.terrains[0].counts, vec![3, 2, 1, 2]);
    let guiding: Vec<bool> = (0..8)
        .map(|i| set.is_guiding(&set.terrains[0], i))
        .collect();
    assert_eq!(guiding, [true, true, true, false, false, false, true, true]);

    // Each source's log density of each step, by hand: DDP's Gaussian, and each policy's
    // Gaussian around its nalgebra copy's mean.
    let inference: Vec<InferencePolicy> = policies.iter().map(InferencePolicy::new).collect();
    let counts = [3.0, 2.0, 1.0, 2.0];
    for (i, traj) in set.terrains[0].samples.iter().enumerate() {
        let mut cum = [0.0f64; 4];
        let log_q = set.terrains[0].log_q(i);
        for t in 0..steps {
            let u = &traj.actions[t];
            cum[0] += gaussian(u, &means[t], &sigma);
            for (j, p) in inference.iter().enumerate() {
                let mean = p.mean(&traj.features[t], &mut p.initial_state());
                cum[j + 1] += gaussian(u, &mean, &p.torque_std());
            }
            cum[3] += gaussian(u, &means2[t], &sigma2);
            let terms: Vec<f64> = (0..4).map(|j| cum[j] + (counts[j] / 8.0f64).ln()).collect();
            let expected = plain_log_sum_exp(&terms);
            // The policies' densities come from the f32 network: a few 1e-5 of |log q|,
            // well under a normalization error (ln(9/8) ≈ 0.12 for a miscounted source).
            assert!(
                (log_q[t] - expected).abs() < 1e-2 + 2e-5 * expected.abs(),
                "sample {i} step {t}: {} vs {expected}",
                log_q[t]
            );
        }
    }
}

#[test]
fn own_means_are_plain_means_over_the_terrains_where_both_policies_drew() {
    use crate::policy::tests::random_policy;
    use crate::terrain::{Terrain, TerrainSpec};
    use std::sync::Arc;

    let device = Device::flex();
    let steps = 4;
    let source = || diagonal_source(steps, [50.0; 6], None);
    // Sample j of terrain `name` returns `total` in all (every step earns total / steps),
    // and succeeds if the total is above −25.
    let sample = |name: &str, total: f64, j: usize| {
        let mut t = trajectories(j + 1, steps).pop().unwrap();
        t.terrain = name.into();
        t.rewards = vec![total / steps as f64; steps];
        t.outcome.success = total > -25.0;
        t
    };
    let terrains: Vec<Arc<Terrain>> = ["a", "b", "c"]
        .iter()
        .enumerate()
        .map(|(i, n)| Arc::new(Terrain::generate(*n, i as u64 + 1, TerrainSpec::default())))
        .collect();
    // Guiding samples return far more than any policy's: they must not count.
    let guiding = terrains
        .iter()
        .map(|t| (t.clone(), source(), vec![sample(&t.name, 1e6, 0)]))
        .collect();
    let mut set = SampleSet::new(guiding, steps);
    let config = PolicyConfig {
        architecture: crate::policy::Architecture::Shallow,
        hidden: 4,
        activation: Activation::Softplus,
        init_log_std: 0.0,
        dropout: crate::policy::Dropout::OFF,
        dropout_in_fit: true,
    };
    let policy = |seed| random_policy(config, &device, seed);
    // Policy 0 (θ*'s first batch): a −10, −20; b −30; c −100.
    set.add_policy(
        policy(1),
        vec![
            vec![sample("a", -10.0, 1), sample("a", -20.0, 2)],
            vec![sample("b", -30.0, 3)],
            vec![sample("c", -100.0, 4)],
        ],
        &device,
    )
    .unwrap();
    // Policy 1 (θ*'s resample): a −30; none elsewhere.
    set.add_policy(
        policy(1),
        vec![vec![sample("a", -30.0, 5)], vec![], vec![]],
        &device,
    )
    .unwrap();
    // Policy 2 (the candidate): a −5; b −15, −25; c none.
    set.add_policy(
        policy(2),
        vec![
            vec![sample("a", -5.0, 6)],
            vec![sample("b", -15.0, 7), sample("b", -25.0, 8)],
            vec![],
        ],
        &device,
    )
    .unwrap();
    let returns = |set: &SampleSet| set.own_means(&[2], &[0, 1], |t| t.total_reward());
    let success =
        |set: &SampleSet| set.own_means(&[2], &[0, 1], |t| f64::from(u8::from(t.outcome.success)));
    // On a and b: the candidate (−5 + −20) / 2, θ* ((−10 − 20 − 30) / 3 + −30) / 2; it
    // walks (1 + 1/2) / 2, θ* (2/3 + 0) / 2.
    let close = |(a, b): (f64, f64), (x, y): (f64, f64)| {
        assert!((a - x).abs() < 1e-12 && (b - y).abs() < 1e-12, "{a}, {b}");
    };
    close(returns(&set).unwrap(), (-12.5, -25.0));
    close(success(&set).unwrap(), (0.75, 1.0 / 3.0));
    // With terrain b inactive, only a counts.
    set.activate(&["a".to_string(), "c".to_string()]).unwrap();
    close(returns(&set).unwrap(), (-5.0, -20.0));
    close(success(&set).unwrap(), (1.0, 2.0 / 3.0));
    // No terrain where both drew: nothing to compare.
    set.activate(&["c".to_string()]).unwrap();
    assert_eq!(returns(&set), None);
}

/// θ⁰'s cache is keyed by what the fit reads and by nothing else: a change to the
/// imitated samples (one bit of one action), the seed, the fit's settings, the units or
/// the fit's dropout misses; dropout in Φ alone, the run's name and GPS's own settings
/// hit.
#[test]
fn the_supervised_fits_cache_key_holds_what_the_fit_reads_and_nothing_else() {
    use super::TrainConfig;
    use super::init::FitInputs;
    use crate::policy::Dropout;
    use crate::policy::tests::random_policy;
    use crate::terrain::{Terrain, TerrainSpec};
    use std::sync::Arc;

    let device = Device::flex();
    let steps = 5;
    let source = || diagonal_source(steps, [1.0; 6], None);
    let terrains: Vec<Arc<Terrain>> = ["a", "b"]
        .iter()
        .enumerate()
        .map(|(i, n)| Arc::new(Terrain::generate(*n, i as u64 + 1, TerrainSpec::default())))
        .collect();
    let set_of = |flip: bool| {
        let mut trajs = trajectories(4, steps);
        if flip {
            let u = &mut trajs[3].actions[2][1];
            *u = f64::from_bits(u.to_bits() ^ 1);
        }
        let guiding = terrains
            .iter()
            .zip(trajs.chunks(2))
            .map(|(t, s)| {
                let mut s = s.to_vec();
                s.iter_mut().for_each(|x| x.terrain = t.name.clone());
                (t.clone(), source(), s)
            })
            .collect();
        SampleSet::new(guiding, steps)
    };
    let (set, flipped) = (set_of(false), set_of(true));
    let text = std::fs::read_to_string(TrainConfig::resolve("smoke").unwrap()).unwrap();
    let base = TrainConfig::parse(&text, "smoke").unwrap();
    let key = |config: &TrainConfig, set: &SampleSet| {
        let policy = random_policy(config.policy, &device, 7);
        crate::io::settings_key(&FitInputs::of(config, &policy, set)).unwrap()
    };
    let k0 = key(&base, &set);
    assert_eq!(key(&base, &set), k0, "the same inputs, the same key");
    let with = |edit: &dyn Fn(&mut TrainConfig)| {
        let mut c = base.clone();
        edit(&mut c);
        key(&c, &set)
    };
    let dropout = Dropout::new(&[0.2, 0.2]).unwrap();
    assert_ne!(key(&base, &flipped), k0, "one bit of one action");
    assert_ne!(with(&|c| c.seed += 1), k0, "the seed");
    assert_ne!(
        with(&|c| c.init_optimizer.iterations += 1),
        k0,
        "the fit's settings"
    );
    assert_ne!(
        with(&|c| c.policy.activation = Activation::Relu),
        k0,
        "the units"
    );
    assert_ne!(
        with(&|c| c.policy.dropout = dropout),
        k0,
        "the fit's dropout"
    );
    assert_eq!(
        with(&|c| {
            c.policy.dropout = dropout;
            c.policy.dropout_in_fit = false;
        }),
        k0,
        "dropout in Φ alone"
    );
    assert_eq!(with(&|c| c.name = "another".into()), k0, "the run's name");
    assert_eq!(with(&|c| c.gps.iterations += 5), k0, "GPS's iterations");
    assert_eq!(with(&|c| c.optimizer.iterations += 5), k0, "Φ's optimizer");
    assert_eq!(with(&|c| c.eval_trials += 1), k0, "the evaluation");
}
