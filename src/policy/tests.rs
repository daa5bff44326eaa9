//! Tests of the networks against independent truths: parameter counts from the shapes,
//! the Burn module against the nalgebra copy, the log-likelihood against the Gaussian
//! density written out by hand, the two CPU backends against each other, and the saved
//! record against the original.

use burn::tensor::{DType, Device, Tensor, TensorData};

use super::*;
use crate::rollout::{Outcome, Trajectory};

pub(crate) fn presets() -> Vec<PolicyConfig> {
    PolicyConfig::PRESETS
        .iter()
        .map(|n| PolicyConfig::preset(n).unwrap())
        .collect()
}

/// A deterministic pseudo-random value in [-1, 1).
pub(crate) fn noise(k: usize) -> f64 {
    let x = (k as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 0x2545_f491_4f6c_dd1d;
    let x = x.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

/// Synthetic trajectories with smooth features and arbitrary torques.
pub(crate) fn trajectories(n: usize, steps: usize) -> Vec<Trajectory> {
    (0..n)
        .map(|i| Trajectory {
            terrain: format!("synthetic-{}", i % 2),
            noise_seed: i as u64,
            control_dt: 0.01,
            states: vec![[0.0; crate::biped::STATE_DIM]; steps + 1],
            features: (0..steps)
                .map(|t| {
                    std::array::from_fn(|k| {
                        (0.1 * t as f64 + k as f64 + i as f64).sin() * (1.0 + k as f64 * 0.1)
                            + 0.3 * noise(i * 100_000 + t * 100 + k)
                    })
                })
                .collect(),
            actions: (0..steps)
                .map(|t| std::array::from_fn(|k| 50.0 * noise(7 + i * 10_000 + t * 10 + k)))
                .collect(),
            rewards: (0..steps).map(|t| -10.0 + noise(3 * i + 5 * t)).collect(),
            foot_contacts: vec![[true, false]; steps],
            outcome: Outcome {
                success: true,
                failure: None,
                distance: 0.0,
                mean_speed: 0.0,
            },
        })
        .collect()
}

pub(crate) fn random_policy(config: PolicyConfig, device: &Device, seed: usize) -> Policy {
    let trajs = trajectories(4, 10);
    let refs: Vec<&Trajectory> = trajs.iter().collect();
    let mut policy = Policy::new(config, Normalization::fit(&refs).unwrap(), device);
    let n = policy.net.flat_parameters().len();
    let values: Vec<f64> = (0..n).map(|k| 0.4 * noise(seed * 1_000_003 + k)).collect();
    policy.net = policy.net.with_flat_parameters(&values, DType::F32);
    policy
}

#[test]
fn parameter_counts_match_the_shapes_and_the_paper_minus_the_noise_model() {
    let device = Device::flex();
    // The paper's table, in the presets' order (shallow 50, 100; deep 20, 50; recurrent
    // 20, 50).
    let paper = [1880, 3730, 1190, 4430, 1190, 4430];
    for (config, paper) in presets().into_iter().zip(paper) {
        // By hand from the shapes: 30 inputs → H (→ H, the second layer or the recurrent
        // weights) → 6 torques, each layer with its biases.
        let h = config.hidden;
        let second = if config.architecture == crate::policy::Architecture::Shallow {
            0
        } else {
            h * h + h
        };
        let want = 30 * h + h + second + 6 * h + 6;
        let net = config.init_net(&device);
        assert_eq!(net.weights_and_biases(), want, "{config:?}");
        assert_eq!(config.weights_and_biases(), want);
        assert_eq!(
            net.parameters(),
            want + ACTION_DIM,
            "plus one log-std per torque"
        );
        assert_eq!(
            paper - net.weights_and_biases(),
            24,
            "the paper's counts are 24 above ours"
        );
    }
}

#[test]
fn the_nalgebra_copy_acts_like_the_burn_module() {
    let device = Device::flex();
    let steps = 60;
    let trajs = trajectories(3, steps);
    let refs: Vec<&Trajectory> = trajs.iter().collect();
    for (c, config) in presets().into_iter().enumerate() {
        for activation in [Activation::Softplus, Activation::Relu] {
            // Trained with dropout, it acts without: the deterministic net.
            let config = PolicyConfig {
                activation,
                dropout: Dropout::uniform(0.5, config.hidden_layers()).unwrap(),
                ..config
            };
            let policy = random_policy(config, &device, c);
            let batch = TrajectoryBatch::new(&refs, steps, &policy.normalization, &device).unwrap();
            let mean = policy.net.forward(batch.features.clone()).into_data();
            let mean = mean.as_slice::<f32>().unwrap();
            let inference = InferencePolicy::new(&policy);
            for (i, traj) in trajs.iter().enumerate() {
                let mut state = inference.initial_state();
                for t in 0..steps {
                    let u = inference.mean(&traj.features[t], &mut state);
                    for k in 0..ACTION_DIM {
                        let burn = f64::from(mean[(t * trajs.len() + i) * ACTION_DIM + k])
                            * policy.normalization.action_std[k]
                            + policy.normalization.action_mean[k];
                        assert!(
                            (u[k] - burn).abs() <= 1e-4 * (1.0 + burn.abs()),
                            "{config:?} sample {i} step {t} torque {k}: {} vs {burn}",
                            u[k]
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn an_ignored_feature_changes_neither_the_mean_nor_the_likelihood() {
    // Feature 29 scrambled: with it ignored, the rollout copy's means and the Burn
    // module's log-likelihoods are unchanged; seen, both change (else the test proves
    // nothing).
    let device = Device::flex();
    let steps = 8;
    let trajs = trajectories(3, steps);
    let mut scrambled = trajs.clone();
    for (j, tr) in scrambled.iter_mut().enumerate() {
        for (t, f) in tr.features.iter_mut().enumerate() {
            f[29] += 3.0 + noise(j * 97 + t);
        }
    }
    for recurrent in [false, true] {
        let name = if recurrent { "rnn20" } else { "deep20" };
        let seen = random_policy(PolicyConfig::preset(name).unwrap(), &device, 5);
        let mut hidden = seen.clone();
        hidden.normalization = hidden.normalization.ignoring(&[29]);
        let likelihoods = |policy: &Policy, set: &[Trajectory]| {
            let refs: Vec<&Trajectory> = set.iter().collect();
            let batch = TrajectoryBatch::new(&refs, steps, &policy.normalization, &device).unwrap();
            policy.log_prob_values(&batch)
        };
        let means = |policy: &Policy, set: &[Trajectory]| -> Vec<f64> {
            let inference = InferencePolicy::new(policy);
            set.iter()
                .flat_map(|tr| {
                    let mut state = inference.initial_state();
                    (0..steps)
                        .flat_map(|t| inference.mean(&tr.features[t], &mut state))
                        .collect::<Vec<_>>()
                })
                .collect()
        };
        let gap = |a: Vec<f64>, b: Vec<f64>| {
            a.iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
        };
        let flat = |rows: Vec<Vec<f64>>| rows.into_iter().flatten().collect::<Vec<_>>();
        assert_eq!(
            gap(means(&hidden, &trajs), means(&hidden, &scrambled)),
            0.0,
            "{name}"
        );
        assert_eq!(
            gap(
                flat(likelihoods(&hidden, &trajs)),
                flat(likelihoods(&hidden, &scrambled))
            ),
            0.0,
            "{name}"
        );
        assert!(
            gap(means(&seen, &trajs), means(&seen, &scrambled)) > 1e-3,
            "{name}"
        );
        assert!(
            gap(
                flat(likelihoods(&seen, &trajs)),
                flat(likelihoods(&seen, &scrambled))
            ) > 1e-3,
            "{name}"
        );
    }
    let mut bad = Normalization::identity().ignoring(&[30]);
    assert!(bad.validate().is_err());
    bad.ignored_features = vec![29];
    assert!(bad.validate().is_ok());
}

#[test]
fn log_likelihood_is_the_gaussian_density_written_out() {
    let device = Device::flex();
    let steps = 5;
    let trajs = trajectories(2, steps);
    let refs: Vec<&Trajectory> = trajs.iter().collect();
    let policy = random_policy(PolicyConfig::preset("deep20").unwrap(), &device, 3);
    let batch = TrajectoryBatch::new(&refs, steps, &policy.normalization, &device).unwrap();
    let logp = policy.log_prob_values(&batch);
    let inference = InferencePolicy::new(&policy);
    let std = inference.torque_std();
    let mut total = 0.0;
    for (i, traj) in trajs.iter().enumerate() {
        let mut state = inference.initial_state();
        for (t, logp_t) in logp[i].iter().enumerate() {
            let mean = inference.mean(&traj.features[t], &mut state);
            // log N(u; μ, diag σ²) in torque units, by hand.
            let by_hand: f64 = (0..ACTION_DIM)
                .map(|k| {
                    let z = (traj.actions[t][k] - mean[k]) / std[k];
                    -0.5 * z * z - std[k].ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
                })
                .sum();
            assert!(
                (logp_t - by_hand).abs() < 1e-3 * (1.0 + by_hand.abs()),
                "sample {i} step {t}: {logp_t} vs {by_hand}"
            );
            total += by_hand;
        }
    }
    // The supervised loss is the negative mean of the same numbers.
    let loss = crate::gps::supervised_loss(policy.log_prob(&batch)).into_scalar::<f64>();
    let by_hand = -total / (trajs.len() * steps) as f64;
    assert!(
        (loss - by_hand).abs() < 1e-4 * by_hand.abs(),
        "{loss} vs {by_hand}"
    );
}

#[cfg(feature = "ndarray")]
#[test]
fn ndarray_and_flex_give_the_same_loss() {
    let flex = Device::flex();
    #[allow(deprecated)]
    let ndarray = Device::ndarray();
    let steps = 30;
    let trajs = trajectories(4, steps);
    let refs: Vec<&Trajectory> = trajs.iter().collect();
    for (c, config) in presets().into_iter().enumerate() {
        let a = random_policy(config, &flex, 10 + c);
        let values = a.net.flat_parameters();
        let b = Policy {
            net: config
                .init_net(&ndarray)
                .with_flat_parameters(&values, DType::F32),
            ..a.clone()
        };
        let loss = |p: &Policy, d: &Device| {
            let batch = TrajectoryBatch::new(&refs, steps, &p.normalization, d).unwrap();
            crate::gps::supervised_loss(p.log_prob(&batch)).into_scalar::<f64>()
        };
        let (la, lb) = (loss(&a, &flex), loss(&b, &ndarray));
        assert!(
            (la - lb).abs() <= 1e-4 * la.abs(),
            "{config:?}: {la} vs {lb}"
        );
    }
}

#[test]
fn a_saved_policy_loads_back_identical_and_bad_files_are_refused() {
    let device = Device::flex();
    let dir = std::env::temp_dir().join(format!("gps-policy-{}", std::process::id()));
    let path = dir.join("best.bpk");
    let config = PolicyConfig {
        dropout: Dropout::new(&[0.2]).unwrap(),
        ..PolicyConfig::preset("rnn20").unwrap()
    };
    let policy = random_policy(config, &device, 5);
    policy.save(&path).unwrap();
    let loaded = Policy::load(&path, &device).unwrap();
    assert_eq!(loaded.config, policy.config);
    assert_eq!(loaded.normalization, policy.normalization);
    assert_eq!(loaded.net.flat_parameters(), policy.net.flat_parameters());
    std::fs::write(&path, b"not a record").unwrap();
    let err = format!("{:#}", Policy::load(&path, &device).unwrap_err());
    assert!(err.contains("not a Burn record"), "{err}");
    // Weights of another shape do not load into this network.
    let other = random_policy(PolicyConfig::preset("deep50").unwrap(), &device, 6);
    other.save_weights(&path).unwrap();
    let err = format!("{:#}", Policy::load(&path, &device).unwrap_err());
    assert!(err.contains("does not fit"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn f64_networks_compute_in_f64() {
    let device = Device::flex();
    let net = PolicyConfig::preset("deep20").unwrap().init_net(&device);
    let values = net.flat_parameters();
    let net = net.with_flat_parameters(&values, DType::F64);
    let x = Tensor::<3>::from_data(
        TensorData::new(vec![0.5f64; FEATURE_DIM], [1, 1, FEATURE_DIM]),
        (&device, DType::F64),
    );
    assert_eq!(net.forward(x).dtype(), DType::F64);
}

#[test]
fn a_set_torque_noise_is_the_noise_the_policy_acts_with() {
    let device = Device::flex();
    let mut norm = Normalization::identity();
    norm.action_std = vec![50.0, 80.0, 5.0, 50.0, 80.0, 5.0];
    let mut policy = Policy::new(PolicyConfig::preset("deep20").unwrap(), norm, &device);
    policy.set_torque_std(10.0, &device);
    for std in InferencePolicy::new(&policy).torque_std() {
        assert!((std - 10.0).abs() < 1e-4, "{std}");
    }
}

#[test]
fn padding_a_cut_trajectory_changes_no_real_step_of_a_recurrent_net() {
    // A recurrent net is causal: log π of the first L steps of a trajectory is the
    // same whether it is padded to T steps or cut to L.
    use crate::gps::objective::masked_supervised_loss;
    let device = Device::flex();
    let net = PolicyConfig::preset("rnn20").unwrap().init_net(&device);
    let norm = Normalization::identity();
    let whole = trajectories(3, 40);
    let mut cut = whole[1].clone();
    cut.features.truncate(25);
    cut.actions.truncate(25);
    let refs = [&whole[0], &cut, &whole[2]];
    let padded = TrajectoryBatch::padded(&refs, 40, &norm, &device).unwrap();
    let mask = padded.mask.clone().expect("one trajectory is short");
    let log_pi = net.log_prob(padded.features.clone(), padded.actions.clone());
    let alone = TrajectoryBatch::new(&[&cut], 25, &norm, &device).unwrap();
    let cut_log_pi = net.log_prob(alone.features, alone.actions);
    let padded_values = inference::tensor_values(&log_pi);
    let cut_values = inference::tensor_values(&cut_log_pi);
    for t in 0..25 {
        let (a, b) = (padded_values[t * 3 + 1], cut_values[t]);
        assert!(
            (a - b).abs() < 1e-5 * b.abs().max(1.0),
            "step {t}: {a} vs {b}"
        );
    }
    // The masked loss is the mean over the 40 + 25 + 40 real steps.
    let mask_values = inference::tensor_values(&mask);
    assert_eq!(mask_values.iter().sum::<f64>(), 105.0);
    let real: f64 = padded_values
        .iter()
        .zip(&mask_values)
        .map(|(v, m)| v * m)
        .sum::<f64>()
        / 105.0;
    let loss = masked_supervised_loss(log_pi, Some(&mask)).into_scalar::<f64>();
    assert!(
        (loss + real).abs() < 1e-4 * real.abs(),
        "{loss} vs {}",
        -real
    );
}

#[test]
fn dropout_in_fit_false_keeps_the_supervised_fit_deterministic() {
    let parse = |extra: &str| -> PolicyConfig {
        toml::from_str(&format!(
            "architecture = \"deep\"\nhidden = 20\nactivation = \"relu\"\ndropout = [0.2, 0.3]\n{extra}"
        ))
        .unwrap()
    };
    let both = parse("");
    assert!(both.dropout_in_fit);
    assert_eq!(both.fit_dropout().rates(), &[0.2, 0.3]);
    let phi_only = parse("dropout_in_fit = false");
    assert!(phi_only.fit_dropout().is_off());
    assert_eq!(phi_only.dropout.rates(), &[0.2, 0.3]);
    // The default is not written to policy.json; the other value is.
    assert!(!toml::to_string(&both).unwrap().contains("dropout_in_fit"));
    assert!(
        toml::to_string(&phi_only)
            .unwrap()
            .contains("dropout_in_fit = false")
    );
}
