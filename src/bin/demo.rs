//! Runs the SIMBICON demonstrator on the fixed terrains (or any terrain) under the
//! paper's protocol, prints a per-terrain table and, as the last line, a JSON summary.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use gps_biped::evaluation::evaluate;
use gps_biped::rollout::RolloutConfig;
use gps_biped::simbicon::{Gait, Simbicon};
use gps_biped::simulator::SimConfig;
use gps_biped::task::FEATURE_DIM;
use gps_biped::terrain::{self, TerrainSet};

#[derive(Parser, Debug)]
#[command(about = "Run the SIMBICON demonstrator under the paper's evaluation protocol")]
struct Args {
    #[command(flatten)]
    data: gps_biped::cli::DataDir,
    /// Which fixed terrains to run on (ignored when --terrain or --terrain-seed is given).
    #[arg(long, value_enum, default_value = "all")]
    set: TerrainSet,
    /// Noisy trials per terrain.
    #[arg(long, default_value_t = 5)]
    trials: usize,
    /// A fixed terrain's name (train-03) or a terrain file; may be repeated.
    #[arg(long)]
    terrain: Vec<String>,
    /// Generate terrains on the fly from these seeds; may be repeated.
    #[arg(long)]
    terrain_seed: Vec<u64>,
    #[command(flatten)]
    render: gps_biped::cli::RenderArgs,
    /// The SIMBICON gait file.
    #[arg(long)]
    gait: Option<PathBuf>,
    /// Motor noise standard deviation in N·m (default: the simulator's).
    #[arg(long)]
    noise: Option<f64>,
    /// Control steps per trial.
    #[arg(long, default_value_t = 700)]
    steps: usize,
    /// Base seed of the trials' motor noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

fn run(args: Args) -> Result<()> {
    args.data.apply()?;
    gps_biped::evaluation::check_trials(args.trials).context("--trials")?;
    gps_biped::rollout::check_steps(args.steps).context("--steps")?;
    args.render.check(args.trials)?;
    let gait = Gait::load(&match &args.gait {
        Some(path) => path.clone(),
        None => Gait::default_path()?,
    })?;
    let terrains = terrain::select(&args.terrain, &args.terrain_seed, args.set)?;
    let mut sim = SimConfig::default();
    if let Some(noise) = args.noise {
        sim.motor_noise = noise;
    }
    sim.validate()?;
    args.render.check_terrain(&terrains)?;
    let rollout = RolloutConfig {
        steps: args.steps,
        ..RolloutConfig::default()
    };
    let (report, trajectories) = evaluate(
        &terrains,
        |t| Simbicon::new(gait, t.clone()),
        args.trials,
        &sim,
        &rollout,
        args.seed,
    )?;
    print!("{}", report.table());
    args.render.write(&terrains, &trajectories, args.trials)?;
    let summary = serde_json::json!({
        "controller": "simbicon",
        "success_rate": report.success_rate,
        "trials": report.trials,
        "mean_speed": report.mean_speed,
        "mean_return": report.mean_return,
        "mean_head_height": report.mean_head_height,
        "feature_dim": FEATURE_DIM,
        "control_dt": sim.control_dt,
        "steps": rollout.steps,
        "motor_noise": sim.motor_noise,
        "terrains": terrains.len(),
    });
    println!("{summary}");
    Ok(())
}

fn main() -> ExitCode {
    gps_biped::cli::exit_quietly_on_closed_pipe();
    gps_biped::cli::finish(run(Args::parse()))
}
