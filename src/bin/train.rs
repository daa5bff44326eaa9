//! Guided policy search from a TOML config: `train --config deep50.toml`.
//! Prints progress, writes TensorBoard curves to `runs/<name>/` and checkpoints to
//! `models/<name>/`, and ends with, as its last line, a JSON summary (also written to
//! `models/<name>/result.json`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use gps_biped::backend::Backend;
use gps_biped::gps::{TerrainChoice, TrainConfig, TrainOptions};
use gps_biped::training::train;

#[derive(Parser, Debug)]
#[command(about = "Train a neural network policy for the biped with guided policy search")]
struct Args {
    #[command(flatten)]
    data: gps_biped::cli::DataDir,
    /// A config file, or the name of one in experiments/ (deep50.toml, smoke, ...).
    #[arg(long)]
    config: String,
    /// Print the network (architecture, parameter counts) and exit.
    #[arg(long)]
    describe: bool,
    /// Continue the run in models/<name>/ from its last committed state (only
    /// --iterations may differ from the run's config).
    #[arg(long)]
    resume: bool,
    /// Train on the first N fixed training terrains.
    #[arg(long)]
    train_terrains: Option<usize>,
    /// GPS iterations.
    #[arg(long)]
    iterations: Option<usize>,
    /// Burn backend.
    #[arg(long, value_enum)]
    device: Option<Backend>,
    /// Seed of every random choice in the run.
    #[arg(long)]
    seed: Option<u64>,
    /// Run name (overrides the config's): logs in runs/<out>/, checkpoints in models/<out>/.
    #[arg(long)]
    out: Option<String>,
    /// Where DDP distributions are cached (default runs/cache/ddp).
    #[arg(long)]
    cache_dir: Option<PathBuf>,
}

fn run(args: Args) -> Result<()> {
    args.data.apply()?;
    let (mut config, path) = TrainConfig::load(&args.config)?;
    if let Some(n) = args.train_terrains {
        config.train_terrains = TerrainChoice::Count(n);
    }
    if let Some(k) = args.iterations {
        config.gps.iterations = k;
    }
    if let Some(d) = args.device {
        config.device = d;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(name) = args.out {
        config.name = name;
    }
    config.validate()?;
    if args.describe {
        let device = config.device.device()?;
        let net = config.policy.init_net(&device);
        gps_biped::say!("{net}");
        gps_biped::say!(
            "{}",
            serde_json::json!({
                "config": path,
                "architecture": config.policy.architecture,
                "hidden": config.policy.hidden,
                "activation": config.policy.activation,
                "parameters": net.parameters(),
                "weights_and_biases": net.weights_and_biases(),
                "noise_parameters": net.parameters() - net.weights_and_biases(),
                "optimizer": config.optimizer.method,
                "recipe": config.recipe().name(),
                "algorithm": config.gps.algorithm.name(),
                "device": config.device.name(),
            })
        );
        return Ok(());
    }
    gps_biped::say!(
        "training {} ({}) from {} on {}",
        config.name,
        gps_biped::gps::train::architecture_name(&config),
        path.display(),
        config.device.name()
    );
    let summary = train(
        config,
        &TrainOptions {
            resume: args.resume,
            cache_dir: args.cache_dir,
        },
    )?;
    gps_biped::say!("training terrains:\n{}", summary.reports.train.table());
    gps_biped::say!("validation terrains:\n{}", summary.reports.val.table());
    gps_biped::say!("test terrains:\n{}", summary.reports.test.table());
    gps_biped::say!("{}", summary.json());
    Ok(())
}

fn main() -> ExitCode {
    // SIGPIPE stays ignored: a closed standard output must not end a training.
    gps_biped::memory::retain_freed_memory();
    gps_biped::cli::finish(run(Args::parse()))
}
