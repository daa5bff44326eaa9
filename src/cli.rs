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
