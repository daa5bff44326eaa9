//! Writes a trained policy as a SafeTensors file in PyTorch's layout (any of the twelve
//! networks), for numpy or PyTorch: `python/gps_biped/policy.py` loads it. The file's
//! contents are documented in `gps_biped::policy::export`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, ensure};
use clap::Parser;
use gps_biped::backend::Backend;
use gps_biped::policy::{Policy, PolicyMeta};

#[derive(Parser, Debug)]
#[command(about = "Export a trained policy to SafeTensors (PyTorch's layout)")]
struct Args {
    /// A checkpoint (models/<run>/best.bpk), with policy.json beside it.
    #[arg(long)]
    model: PathBuf,
    /// The file to write (`.safetensors`).
    #[arg(long)]
    out: PathBuf,
}

fn run(args: Args) -> Result<()> {
    ensure!(
        args.out.extension().is_some_and(|e| e == "safetensors"),
        "--out {}: the file name must end in .safetensors",
        args.out.display()
    );
    gps_biped::io::probe_writable(
        args.out
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new(".")),
        "--out directory",
    )?;
    let device = Backend::DEFAULT.device()?;
    let policy = Policy::load(&args.model, &device)
        .with_context(|| format!("cannot load the policy {}", args.model.display()))?;
    let meta = PolicyMeta::load(&args.model).ok();
    gps_biped::policy::export::export(&policy, meta.as_ref(), &args.out)?;
    println!(
        "{}",
        serde_json::json!({
            "model": args.model,
            "out": args.out,
            "architecture": policy.config.architecture,
            "hidden": policy.config.hidden,
            "activation": policy.config.activation,
            "bytes": std::fs::metadata(&args.out)?.len(),
        })
    );
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
