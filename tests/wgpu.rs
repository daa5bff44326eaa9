//! The wgpu backend computes the same losses as the CPU backend (`--features wgpu`; on
//! a machine without a GPU, Mesa's Vulkan CPU driver, lavapipe, runs it).

use burn::tensor::{DType, Device, Tensor, TensorData};
use gps_biped::backend::Backend;
use gps_biped::gps::{ImportanceBatch, gps_objective, supervised_loss};
use gps_biped::policy::PolicyConfig;

#[test]
fn wgpu_and_flex_give_the_same_losses() {
    let flex = Backend::Flex.device().unwrap();
    let gpu = Backend::Wgpu.device().unwrap();
    let (steps, n) = (40, 6);
    let wave = |k: usize, s: f64| ((k as f64 * 0.37).sin() * s) as f32;
    for name in ["deep50", "rnn20"] {
        let config = PolicyConfig::preset(name).unwrap();
        let reference = config.init_net(&flex);
        let values = reference.flat_parameters();
        let on = |device: &Device| {
            let net = config
                .init_net(device)
                .with_flat_parameters(&values, DType::F32);
            let x = Tensor::<3>::from_data(
                TensorData::new(
                    (0..steps * n * 30).map(|k| wave(k, 1.0)).collect(),
                    [steps, n, 30],
                ),
                device,
            );
            let u = Tensor::<3>::from_data(
                TensorData::new(
                    (0..steps * n * 6).map(|k| wave(k + 7, 2.0)).collect(),
                    [steps, n, 6],
                ),
                device,
            );
            let log_q: Vec<Vec<f64>> = (0..n)
                .map(|i| {
                    (0..steps)
                        .map(|t| -9.0 * (t + 1) as f64 - i as f64)
                        .collect()
                })
                .collect();
            let rewards: Vec<Vec<f64>> = (0..n)
                .map(|i| (0..steps).map(|t| -10.0 - ((i * t) % 5) as f64).collect())
                .collect();
            let batch =
                ImportanceBatch::new(&log_q, &rewards, steps, vec![0..3, 3..6], device).unwrap();
            let log_pi = net.log_prob(x, u);
            let sup = supervised_loss(log_pi.clone()).into_scalar::<f64>();
            let phi = gps_objective(log_pi, &batch, 0.1).phi.into_scalar::<f64>();
            (sup, phi)
        };
        let (a, b) = (on(&flex), on(&gpu));
        assert!(
            (a.0 - b.0).abs() <= 1e-4 * a.0.abs(),
            "{name} supervised: {a:?} vs {b:?}"
        );
        assert!(
            (a.1 - b.1).abs() <= 1e-4 * a.1.abs(),
            "{name} Φ: {a:?} vs {b:?}"
        );
    }
}
