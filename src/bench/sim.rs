//! `bench sim`: simulation speed on one thread, the biped walking under SIMBICON on a
//! fixed terrain (the whole 700-step trial is simulated even after a fall).

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;

use crate::rollout::{RolloutConfig, run_trial};
use crate::simbicon::{Gait, Simbicon};
use crate::simulator::SimConfig;
use crate::terrain;

pub fn sim(
    terrain: &str,
    trials: usize,
    substeps: Option<usize>,
    solver_iterations: Option<usize>,
    flush_denormals: bool,
) -> Result<()> {
    anyhow::ensure!(trials > 0, "--trials must be at least 1");
    let flushed = flush_denormals && crate::fpu::flush_denormals();
    let terrain = Arc::new(terrain::resolve(terrain)?);
    let gait = Gait::committed()?;
    let mut config = SimConfig::default();
    config.substeps = substeps.unwrap_or(config.substeps);
    config.solver_iterations = solver_iterations.unwrap_or(config.solver_iterations);
    let rollout = RolloutConfig::default();
    let mut seconds = Vec::with_capacity(trials);
    let mut successes = 0;
    for k in 0..trials {
        let mut controller = Simbicon::new(gait, terrain.clone());
        let start = Instant::now();
        let traj = run_trial(&terrain, &config, &mut controller, &rollout, k as u64)?;
        seconds.push(start.elapsed().as_secs_f64());
        successes += usize::from(traj.outcome.success);
    }
    seconds.sort_by(f64::total_cmp);
    let median = seconds[seconds.len() / 2];
    let steps_per_second = rollout.steps as f64 / median;
    let realtime = steps_per_second * config.control_dt;
    println!(
        "{} control steps ({} physics steps each) in {:.4} s: {:.0} control steps/s, {:.1} simulated s per wall s ({} of {} trials walked)",
        rollout.steps, config.substeps, median, steps_per_second, realtime, successes, trials
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "sim",
            "terrain": terrain.name,
            "threads": 1,
            "control_steps_per_second": steps_per_second,
            "physics_steps_per_second": steps_per_second * config.substeps as f64,
            "simulated_seconds_per_second": realtime,
            "seconds_per_trial": median,
            "trials": trials,
            "substeps": config.substeps,
            "solver_iterations": config.solver_iterations,
            "flush_denormals": flushed,
        })
    );
    Ok(())
}
