//! Evaluates a trained policy under the paper's protocol (noisy trials on each terrain,
//! fraction of successful trials): a per-terrain table, optionally a rollout picture,
//! and, as the last line, a JSON summary.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use gps_biped::backend::Backend;
use gps_biped::evaluation::evaluate;
use gps_biped::policy::{InferencePolicy, Policy, PolicyController, PolicyMeta};
use gps_biped::terrain::{self, TerrainSet};

#[derive(Parser, Debug)]
#[command(about = "Evaluate a trained policy on the fixed (or generated) terrains")]
struct Args {
    #[command(flatten)]
    data: gps_biped::cli::DataDir,
    /// A checkpoint (models/<run>/best.bpk), with policy.json beside it.
    #[arg(long)]
    model: PathBuf,
    /// Which fixed terrains (ignored when --terrain or --terrain-seed is given); `train`
    /// is the policy's own training terrains, as its policy.json records them.
    #[arg(long, value_enum, default_value = "test")]
    set: TerrainSet,
    #[command(flatten)]
    trial: gps_biped::cli::TrialArgs,
    /// Keep denormal floats (by default they are flushed to zero, FTZ/DAZ, as `train`
    /// does by default, so that `eval` runs a trial in the floating-point environment
    /// the run's own evaluations ran it in).
    #[arg(long)]
    keep_denormals: bool,
}

fn run(args: Args) -> Result<()> {
    args.data.apply()?;
    let trial = &args.trial;
    trial.check()?;
    let device = Backend::DEFAULT.device()?;
    let policy = Policy::load(&args.model, &device)
        .with_context(|| format!("cannot load the policy {}", args.model.display()))?;
    let trained = PolicyMeta::load(&args.model)?.trained;
    let inference = InferencePolicy::new(&policy);
    let terrains = match (&trained, args.set) {
        (Some(run), TerrainSet::Train)
            if trial.terrain.is_empty() && trial.terrain_seed.is_empty() =>
        {
            terrain::select(&run.train_terrains, &[], args.set)?
        }
        (None, TerrainSet::Train) => {
            eprintln!(
                "note: {} does not record its training terrains; evaluating all {} fixed training terrains",
                Policy::meta_path(&args.model).display(),
                terrain::SET_SIZE
            );
            terrain::select(&trial.terrain, &trial.terrain_seed, args.set)?
        }
        _ => terrain::select(&trial.terrain, &trial.terrain_seed, args.set)?,
    };
    let sim = trial.sim()?;
    trial.render.check_terrain(&terrains)?;
    let flushed = !args.keep_denormals && gps_biped::backend::flush_denormals_everywhere();
    let rollout = trial.rollout();
    let (report, trajectories) = evaluate(
        &terrains,
        |_| PolicyController::new(&inference, false, 0),
        trial.trials,
        &sim,
        &rollout,
        trial.seed,
    )?;
    print!("{}", report.table());
    trial.render.write(&terrains, &trajectories, trial.trials)?;
    let mut json = report.json(trial.seed, sim.motor_noise, trial.steps, flushed);
    for (key, value) in [
        ("model", serde_json::json!(args.model)),
        (
            "architecture",
            serde_json::json!(policy.config.architecture),
        ),
        ("hidden", serde_json::json!(policy.config.hidden)),
        ("activation", serde_json::json!(policy.config.activation)),
        ("trained_on", serde_json::json!(trained)),
    ] {
        json.insert(key.to_string(), value);
    }
    println!("{}", serde_json::Value::Object(json));
    Ok(())
}

fn main() -> ExitCode {
    gps_biped::cli::exit_quietly_on_closed_pipe();
    gps_biped::cli::finish(run(Args::parse()))
}
