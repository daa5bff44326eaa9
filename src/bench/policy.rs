//! `bench policy`: policy inference for rollouts, one state per call, the nalgebra copy
//! against the Burn module.

use std::time::Instant;

use anyhow::Result;
use burn::tensor::{Tensor, TensorData};

use crate::policy::{InferencePolicy, Normalization, Policy, PolicyConfig};
use crate::task::FEATURE_DIM;

pub fn policy(arch: &str, calls: usize, backend: crate::backend::Backend) -> Result<()> {
    anyhow::ensure!(calls > 0, "--calls must be at least 1");
    let config = PolicyConfig::preset(arch)?;
    let device = backend.device()?;
    let policy = Policy::new(config, Normalization::identity(), &device);
    let inference = InferencePolicy::new(&policy);
    let features: Vec<[f64; FEATURE_DIM]> = (0..calls)
        .map(|k| std::array::from_fn(|i| ((k * 31 + i * 7) % 13) as f64 / 6.5 - 1.0))
        .collect();
    let mut state = inference.initial_state();
    let start = Instant::now();
    let mut checksum = 0.0;
    for f in &features {
        checksum += inference.mean(f, &mut state)[0];
    }
    let nalgebra_rate = calls as f64 / start.elapsed().as_secs_f64();
    let burn_calls = (calls / 10).max(1);
    let start = Instant::now();
    for f in features.iter().take(burn_calls) {
        let x: Vec<f32> = f.iter().map(|&v| v as f32).collect();
        let x = Tensor::<3>::from_data(TensorData::new(x, [1, 1, FEATURE_DIM]), &device);
        let y = policy.net.forward(x).into_data();
        checksum += f64::from(y.as_slice::<f32>().map(|s| s[0]).unwrap_or(0.0));
    }
    let burn_rate = burn_calls as f64 / start.elapsed().as_secs_f64();
    println!(
        "{arch}: {nalgebra_rate:.0} evaluations/s with nalgebra, {burn_rate:.0}/s with Burn ({}) one state at a time (checksum {checksum:.3})",
        backend.name()
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "policy",
            "arch": arch,
            "nalgebra_evaluations_per_second": nalgebra_rate,
            "burn_evaluations_per_second": burn_rate,
            "device": backend.name(),
            "note": "the recurrent nets' Burn figure is a single step, not an unrolled sequence",
        })
    );
    Ok(())
}
