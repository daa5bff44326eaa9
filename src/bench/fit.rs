//! `bench fit`: one Adam step of the supervised initialization.

use std::time::Instant;

use anyhow::Result;

use super::gps::synthetic;
use super::policy_config;
use crate::gps::objective::loss_and_gradient_by_chunks;
use crate::policy::{Activation, Architecture};

pub fn fit(
    arch: &str,
    activation: Activation,
    size: usize,
    steps: usize,
    backend: crate::backend::Backend,
    chunks: usize,
) -> Result<()> {
    use crate::gps::optimizer::{Method, OptimizerConfig, minimize_stochastic};
    anyhow::ensure!(
        size > 0 && steps > 0 && (1..=size).contains(&chunks),
        "--minibatch-steps and --steps must be positive, --chunks between 1 and --minibatch-steps"
    );
    let config = policy_config(arch, activation)?;
    anyhow::ensure!(
        config.architecture != Architecture::Recurrent,
        "minibatches of time steps are for feed-forward nets"
    );
    let device = backend.autodiff_device()?;
    device.seed(0);
    let net = config.init_net(&device);
    // 800 guiding samples × 700 steps, as one-step trajectories.
    let (batch, _) = synthetic(560_000, 1, 1, &device)?;
    let optimizer = OptimizerConfig {
        method: Method::Adam,
        iterations: steps,
        learning_rate: 1e-3,
        ..OptimizerConfig::default()
    };
    use rand::SeedableRng;
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(3);
    let start = Instant::now();
    minimize_stochastic(&optimizer, net, |m, _| {
        let mini = batch.random_columns(&mut rng, size);
        loss_and_gradient_by_chunks(
            m,
            &mini.split(chunks),
            |m, c| m.log_prob(c.features.clone(), c.actions.clone()),
            crate::gps::supervised_loss,
        )
    })?;
    let seconds = start.elapsed().as_secs_f64() / steps as f64;
    println!(
        "{arch}: one Adam step on {size} time steps in {:.2} ms on {}",
        seconds * 1e3,
        backend.name()
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "fit",
            "arch": arch,
            "activation": format!("{activation:?}").to_lowercase(),
            "device": backend.name(),
            "minibatch_steps": size,
            "steps": steps,
            "chunks": chunks,
            "seconds_per_step": seconds,
            "threads": rayon::current_num_threads(),
        })
    );
    Ok(())
}
