//! Writes the fixed training and test terrains to `experiments/terrains/`. They are
//! generated once and committed; this refuses to overwrite them unless told to.

use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::Parser;
use gps_biped::terrain::{self, Terrain, TerrainSet, TerrainSpec};

#[derive(Parser, Debug)]
#[command(about = "Generate the fixed terrains under experiments/terrains/")]
struct Args {
    /// Overwrite existing terrain files.
    #[arg(long)]
    force: bool,
}

fn run(args: Args) -> Result<()> {
    let dir = terrain::terrain_dir();
    for name in terrain::set_names(TerrainSet::All) {
        let path = dir.join(format!("{name}.json"));
        if path.exists() && !args.force {
            bail!(
                "{} exists; the fixed terrains never change (pass --force to regenerate)",
                path.display()
            );
        }
        let t = Terrain::generate(
            name.clone(),
            terrain::fixed_seed(&name)?,
            TerrainSpec::default(),
        );
        t.save(&path)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    gps_biped::cli::finish(run(Args::parse()))
}
