//! `bench gps`: Φ and its gradient at the paper's scale on synthetic samples, as `train`
//! runs it (terrain by terrain, in chunks), and the synthetic samples themselves.

use std::time::Instant;

use anyhow::Result;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};

use super::policy_config;
use crate::biped::ACTION_DIM;
use crate::gps::objective::{loss_and_gradient_by_chunks, loss_and_gradient_by_parts};
use crate::gps::{ImportanceBatch, gps_objective};
use crate::policy::{Activation, Architecture, PolicyConfig, TrajectoryBatch};
use crate::task::FEATURE_DIM;

#[allow(clippy::too_many_arguments)]
pub fn gps(
    arch: &str,
    activation: Activation,
    n: usize,
    steps: usize,
    terrains: usize,
    backend: crate::backend::Backend,
    repeats: usize,
    flush_denormals: bool,
    chunks: usize,
    by_terrain: bool,
) -> Result<()> {
    anyhow::ensure!(
        (1..=n).contains(&chunks),
        "--chunks must be between 1 and --trajectories"
    );
    anyhow::ensure!(
        repeats > 0 && n >= terrains && terrains > 0 && steps > 0,
        "bad sizes"
    );
    let flushed = flush_denormals && crate::backend::flush_denormals_everywhere();
    let config = policy_config(arch, activation)?;
    let device = backend.autodiff_device()?;
    device.seed(0);
    let net = config.init_net(&device);
    let (batch, importance) = synthetic(n, steps, terrains, &device)?;
    let per_terrain: Vec<ImportanceBatch> = (0..importance.groups.len())
        .map(|g| importance.terrain(g))
        .collect();
    let (parts, terrain_parts) = if by_terrain {
        (Vec::new(), batch.split_groups(&importance.groups, chunks))
    } else {
        (batch.split(chunks), Vec::new())
    };
    let mut seconds = Vec::new();
    let mut phi = 0.0;
    for r in 0..=repeats {
        let start = Instant::now();
        let grads = if by_terrain {
            let (value, grads) = loss_and_gradient_by_parts(
                &net,
                &terrain_parts,
                |m, c| m.log_prob(c.features.clone(), c.actions.clone()),
                |g, log_pi| gps_objective(log_pi, &per_terrain[g], 1e-2).phi,
            );
            phi = value;
            grads
        } else if chunks == 1 {
            let whole = &parts[0];
            let objective = gps_objective(
                net.log_prob(whole.features.clone(), whole.actions.clone()),
                &importance,
                1e-2,
            );
            phi = objective.phi.clone().into_scalar::<f64>();
            GradientsParams::from_grads(objective.phi.backward(), &net)
        } else {
            let (value, grads) = loss_and_gradient_by_chunks(
                &net,
                &parts,
                |m, c| m.log_prob(c.features.clone(), c.actions.clone()),
                |log_pi| gps_objective(log_pi, &importance, 1e-2).phi,
            );
            phi = value;
            grads
        };
        let norm: f64 = grads
            .get::<1>(net.log_std.id)
            .map(|g| g.abs().sum().into_scalar::<f64>())
            .unwrap_or(f64::NAN);
        anyhow::ensure!(norm.is_finite(), "non-finite gradient");
        if r > 0 {
            seconds.push(start.elapsed().as_secs_f64());
        }
    }
    seconds.sort_by(f64::total_cmp);
    let median = seconds[seconds.len() / 2];
    let samples = n * steps;
    // Backward costs about twice the forward pass.
    let gflops = 3.0 * 2.0 * forward_macs(&config) as f64 * samples as f64 / median / 1e9;
    println!(
        "{arch} ({}): Φ + gradient over {samples} samples in {median:.3} s on {} ({gflops:.1} GFLOP/s, Φ = {phi:.1}, {} threads)",
        config.weights_and_biases(),
        backend.name(),
        rayon::current_num_threads()
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "gps",
            "arch": arch,
            "activation": format!("{activation:?}").to_lowercase(),
            "parameters": net.parameters(),
            "weights_and_biases": net.weights_and_biases(),
            "device": backend.name(),
            "samples": samples,
            "trajectories": n,
            "steps": steps,
            "seconds": median,
            "all_seconds": seconds,
            "gflops": gflops,
            "threads": rayon::current_num_threads(),
            "flush_denormals": flushed,
            "chunks": chunks,
            "by_terrain": by_terrain,
        })
    );
    Ok(())
}

/// Synthetic samples shaped like GPS's: standardized inputs and actions, per-step log q
/// that drifts away from the policy (so the weights collapse as in real runs), rewards
/// of the biped's size.
#[allow(clippy::type_complexity)]
pub fn synthetic(
    n: usize,
    steps: usize,
    terrains: usize,
    device: &Device,
) -> Result<(TrajectoryBatch, ImportanceBatch)> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(7);
    let normal = rand_distr::StandardNormal;
    let mut x = vec![0f32; steps * n * FEATURE_DIM];
    let mut u = vec![0f32; steps * n * ACTION_DIM];
    for v in x.iter_mut().chain(u.iter_mut()) {
        *v = rng.sample::<f32, _>(normal);
    }
    let mut log_q: Vec<Vec<f64>> = Vec::with_capacity(n);
    let mut rewards: Vec<Vec<f64>> = Vec::with_capacity(n);
    for _ in 0..n {
        let mut acc = 0.0;
        let drift: f64 = rng.random_range(-12.0..-6.0);
        log_q.push(
            (0..steps)
                .map(|_| {
                    acc += drift + rng.sample::<f64, _>(normal);
                    acc
                })
                .collect::<Vec<_>>(),
        );
        rewards.push(
            (0..steps)
                .map(|_| -10.0 - rng.random::<f64>() * 5.0)
                .collect(),
        );
    }
    let per = n / terrains.max(1);
    let groups = (0..terrains)
        .map(|g| g * per..if g + 1 == terrains { n } else { (g + 1) * per })
        .collect();
    let batch = TrajectoryBatch {
        features: Tensor::from_data(TensorData::new(x, [steps, n, FEATURE_DIM]), device),
        actions: Tensor::from_data(TensorData::new(u, [steps, n, ACTION_DIM]), device),
        steps,
        count: n,
        mask: None,
        dropout: None,
    };
    let importance = ImportanceBatch::new(&log_q, &rewards, steps, groups, device)?;
    Ok((batch, importance))
}

/// Multiply-adds of one forward pass for one sample.
pub fn forward_macs(config: &PolicyConfig) -> usize {
    let (f, h, a) = (FEATURE_DIM, config.hidden, ACTION_DIM);
    match config.architecture {
        Architecture::Shallow => f * h + h * a,
        Architecture::Deep | Architecture::Recurrent => f * h + h * h + h * a,
    }
}
