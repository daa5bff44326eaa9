//! Runs the SIMBICON demonstrator on the fixed terrains (or any terrain) under the
//! paper's protocol, prints a per-terrain table and, as the last line, a JSON summary.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use gps_biped::evaluation::evaluate;
use gps_biped::simbicon::{Gait, Simbicon};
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
    #[command(flatten)]
    trial: gps_biped::cli::TrialArgs,
    /// The SIMBICON gait file.
    #[arg(long)]
    gait: Option<PathBuf>,
}

fn run(args: Args) -> Result<()> {
    args.data.apply()?;
    let trial = &args.trial;
    trial.check()?;
    let gait = Gait::load(&match &args.gait {
        Some(path) => path.clone(),
        None => Gait::default_path()?,
    })?;
    let terrains = terrain::select(&trial.terrain, &trial.terrain_seed, args.set)?;
    let sim = trial.sim()?;
    trial.render.check_terrain(&terrains)?;
    let rollout = trial.rollout();
    let (report, trajectories) = evaluate(
        &terrains,
        |t| Simbicon::new(gait, t.clone()),
        trial.trials,
        &sim,
        &rollout,
        trial.seed,
    )?;
    print!("{}", report.table());
    trial.render.write(&terrains, &trajectories, trial.trials)?;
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
