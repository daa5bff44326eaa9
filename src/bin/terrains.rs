//! Writes the fixed training, validation and test terrains to `experiments/terrains/`.
//! They are generated once and committed: this writes the missing ones, checks that the
//! others are what their seeds generate, and overwrites none unless told to.

use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::Parser;
use gps_biped::terrain::{self, Terrain, TerrainSet, TerrainSpec};

#[derive(Parser, Debug)]
#[command(about = "Generate the fixed terrains under experiments/terrains/")]
struct Args {
    #[command(flatten)]
    data: gps_biped::cli::DataDir,
    /// Overwrite existing terrain files.
    #[arg(long)]
    force: bool,
}

fn run(args: Args) -> Result<()> {
    args.data.apply()?;
    let dir = terrain::terrain_dir()?;
    for name in terrain::set_names(TerrainSet::All) {
        let path = dir.join(format!("{name}.json"));
        let t = Terrain::generate(
            name.clone(),
            terrain::fixed_seed(&name)?,
            TerrainSpec::default(),
        );
        if path.exists() && !args.force {
            // The fixed terrains never change: an existing file must be what its seed
            // generates.
            let committed = Terrain::load(&path)?;
            if committed != t {
                bail!(
                    "{} differs from what its seed generates today; the committed file stays (pass --force to regenerate it)",
                    path.display()
                );
            }
            println!("{} is unchanged", path.display());
            continue;
        }
        t.save(&path)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    gps_biped::cli::exit_quietly_on_closed_pipe();
    gps_biped::cli::finish(run(Args::parse()))
}
