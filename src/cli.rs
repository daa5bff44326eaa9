//! What every command-line program shares: errors go to standard error with their
//! whole chain of causes, and the exit status says whether the command succeeded.

use std::process::ExitCode;

/// Turns a command's result into its exit status, printing the error if any.
pub fn finish(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The `--data-dir` option every command that reads the committed data takes.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct DataDir {
    /// The data directory: configs, terrains/ and simbicon.toml (default: experiments/
    /// in the working directory or a parent, or $GPS_BIPED_DATA_DIR).
    #[arg(long, global = true)]
    pub data_dir: Option<std::path::PathBuf>,
}

impl DataDir {
    /// Makes the option's directory the process's data directory.
    pub fn apply(&self) -> anyhow::Result<()> {
        match &self.data_dir {
            Some(dir) => crate::data::set_dir(dir.clone()),
            None => Ok(()),
        }
    }
}
