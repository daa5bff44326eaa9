//! `train` and `eval` end to end at smoke scale: a real GPS run, its TensorBoard event
//! file read back record by record (length and masked CRC-32C checked, protobuf fields
//! decoded here, independently of the writer), resume after a kill, and bad input.
//!
//! Its parts: [`smoke`] (the whole run), [`events`] (the event file read back),
//! [`kills`] (resume after a kill), [`recipes`] (the options beyond the default),
//! [`mdgps`] (mirror-descent GPS) and [`bad_input`].

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

#[path = "../common/mod.rs"]
mod common;
use common::{fails_with, ok, repo as root, snapshot_files};

mod bad_input;
mod events;
mod kills;
mod mdgps;
mod recipes;
mod smoke;

use events::*;
use kills::*;

fn scratch(name: &str) -> PathBuf {
    common::scratch("train", name)
}

/// `experiments/smoke.toml` with its outputs moved under `dir`.
fn smoke_config(dir: &Path, extra: &str) -> PathBuf {
    let text = std::fs::read_to_string(root().join("experiments/smoke.toml")).unwrap();
    let text = format!(
        "runs_dir = {:?}\nmodels_dir = {:?}\n{extra}\n{text}",
        dir.join("runs"),
        dir.join("models")
    );
    let path = dir.join("smoke.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn train(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_train"))
        .args(args)
        .output()
        .unwrap()
}

fn eval(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_eval"))
        .args(args)
        .output()
        .unwrap()
}

/// `train --config <config> --resume` with more arguments.
fn resume(config: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["--config", config.to_str().unwrap(), "--resume"];
    args.extend_from_slice(extra);
    train(&args)
}

fn last_json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("some output");
    serde_json::from_str(last).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {last}"))
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}
