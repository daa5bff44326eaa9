//! Learning curves of one or more runs as a picture: `plot runs/deep50 runs/rnn20-5
//! --out cmp.png` overlays the runs' `metrics.jsonl` (success on training, validation
//! and test terrains, estimated returns, w_r with acceptances, seconds per phase).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use gps_biped::plot::{RunMetrics, plot};

#[derive(Parser, Debug)]
#[command(about = "Draw runs' learning curves (metrics.jsonl) to a PNG or SVG")]
struct Args {
    /// Run log directories (runs/<name>) or metrics.jsonl files.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// The picture (.png or .svg).
    #[arg(long)]
    out: PathBuf,
}

fn run(args: Args) -> Result<()> {
    let runs: Vec<RunMetrics> = args
        .runs
        .iter()
        .map(|p| RunMetrics::load(p))
        .collect::<Result<_>>()?;
    plot(&args.out, &runs)?;
    println!(
        "{}",
        serde_json::json!({
            "out": args.out,
            "runs": runs.iter().map(|r| &r.name).collect::<Vec<_>>(),
            "steps": runs.iter().map(|r| r.steps.len()).collect::<Vec<_>>(),
            "size": gps_biped::plot::SIZE,
        })
    );
    Ok(())
}

fn main() -> ExitCode {
    gps_biped::cli::exit_quietly_on_closed_pipe();
    gps_biped::cli::finish(run(Args::parse()))
}
