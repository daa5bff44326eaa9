//! A run on disk, `models/<name>/`, and how it survives a kill at any instant.
//!
//! Checkpoints (`init.bpk`, `iter-001.bpk`, …) are written once, before anything
//! refers to them, and never changed. `state.json` is the run: written last and
//! atomically after every step, it names the checkpoint that holds θ*, every policy
//! sampled so far with its seed (from which a resume rebuilds the sample set), the
//! history of every iteration and every logged number. A kill before a step's
//! `state.json` leaves the previous state, which names only complete files; a resume
//! repeats the step and rewrites the logs from the state, so they hold every step once.
//! `best.bpk` is a copy of θ* for users, refreshed after each state; a resume never
//! reads it.
//!
//! # The run directory
//!
//! `runs/<name>/` holds the TensorBoard event file and `metrics.jsonl` (the
//! same numbers as JSON lines): per iteration `gps/phi`, `gps/estimated_return`,
//! `gps/best_estimated_return`, `gps/wr`, `gps/accepted`, `gps/samples`,
//! `gps/on_policy_success`, `gps/effective_samples`, `gps/guiding_weight`, the own
//! samples' `gps/own_return`, `gps/own_success`, `gps/best_own_return` and
//! `gps/best_own_success`, `gps/adaptive_guiding_success` (adaptive guiding only),
//! `eval/train_success`, `eval/val_success`, `eval/test_success`,
//! `eval/guiding_success`, `init/supervised_loss`, where the importance weight lies
//! (`weights/guiding`, `weights/earlier`, `weights/newest`, each also
//! `weights/<share>_by_time/<tenth>`, and `weights/effective_samples/<terrain>`), and
//! seconds per phase (`time/ddp_seconds`, `time/init_seconds`, `time/optimize_seconds`,
//! `time/sample_seconds`, `time/eval_seconds`, `time/adaptive_seconds`). `models/<name>/` holds `policy.json` (the
//! network's config, normalization, and the run's name, seed and training terrains),
//! Burn records (`.bpk`) of the initialization and of every iteration's policy,
//! `state.json`, `best.bpk` (a copy of θ*) and, when the run ends, `result.json` (the
//! final JSON).
//!
//! # One process per run
//!
//! A process holds the run's lock ([`crate::io::RunLock`], `models/.<name>.lock` beside
//! the run) for as long as it works on it, taken before anything else is read or
//! written: a second `train`, `train --resume` or grid task on the same run refuses at
//! once, naming the holder's PID, and changes no file. The kernel releases the lock
//! when its holder dies, so a killed run never blocks its resume.
//!
//! # Resume is safe at any instant
//!
//! Every file is written to a temporary name and
//! renamed. Checkpoints are written once, before anything names them, and never change;
//! `state.json`, written last and atomically after every step (the initialization, θ⁰'s
//! samples, each iteration), is the run: it names the checkpoint that holds θ*, every
//! sampled policy with the seed of its samples, the history and every logged number.
//! `--resume` reads it, rebuilds the sample set by replaying every sampled policy's
//! rollouts from its checkpoint and seed (rapier is deterministic), repeats the step the
//! kill interrupted, and rewrites `metrics.jsonl` and the event file from the state, so
//! they hold every step exactly once (θ*'s pictures in TensorBoard's Images are drawn again
//! from the checkpoints each step's log names); `best.bpk` is never read back. It compares the
//! whole config with the run's and refuses any difference, naming the keys and both
//! values (`gps.wr_initial (1.0 → 2.0)`), except `gps.iterations`, which may grow to
//! extend a run; a refusal changes no file. A run that never committed its first state
//! starts over under `--resume`; an existing run is never overwritten without it.
//! `tests/train/kills.rs` kills a smoke run with SIGKILL at 17 instants spread over the whole
//! run — two inside DDP, the supervised fit, each file write before and after its
//! rename (`init.bpk`, `policy.json`, `state.json`, `iter-002.bpk`, `best.bpk`,
//! `result.json`), the evaluations, sampling, the optimization of Φ, a log append —
//! using a test-only hook (`GPS_BIPED_KILL_AT=N` stops the process at its N-th kill
//! point, `GPS_BIPED_KILL_POINTS=list` lists them), resumes each, and checks that the
//! final JSON, `result.json`, and the whole per-iteration history, sampled policies and
//! logged numbers equal an uninterrupted run's, with one event file and one
//! `metrics.jsonl` line per step. `cargo test --release --test train -- --ignored` kills
//! it at every one of its ~690 instants instead (about 5 s each).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use super::config::TrainConfig;
use super::logger::Metrics;
use crate::policy::Policy;

/// The run's state, in its model directory.
const STATE_FILE: &str = "state.json";

/// The version of `state.json`'s layout; a state of another version is not resumed.
pub const FORMAT: u32 = 2;

/// Config keys a resume may change: more iterations extend a run.
pub const RESUMABLE_KEYS: &[&str] = &["gps.iterations"];

/// One iteration's numbers, as logged.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IterationLog {
    pub iteration: usize,
    /// The checkpoint holding θ* after this iteration.
    pub best_checkpoint: String,
    pub phi: f64,
    /// Estimated return of the new policy per training terrain (Φ without regularizer).
    pub estimated_return: f64,
    /// The same for the best policy before this iteration, on the same samples.
    pub best_estimated_return: f64,
    /// The plain mean return per terrain of the new policy's own samples, and of θ*'s
    /// own samples on the same terrains (none in state files from before them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub own_return: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_own_return: Option<f64>,
    /// The fractions of those samples that succeeded, likewise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub own_success: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_own_success: Option<f64>,
    pub wr: f64,
    pub accepted: bool,
    pub samples: usize,
    pub on_policy_success: f64,
    /// The new policy's effective number of samples per terrain, `1 / Σ_i (w_t^i)²`
    /// averaged over the steps and terrains (state files from before it: 0).
    #[serde(default)]
    pub effective_samples: f64,
    /// The share of its importance weight on the guiding samples, averaged likewise.
    #[serde(default)]
    pub guiding_weight: f64,
    /// The new policy's importance weights in full: on guiding, earlier and its own
    /// samples, over time, per terrain (none in state files from before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight_shares: Option<super::weight_shares::WeightShares>,
    /// With a curriculum, the terrains this iteration trained on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curriculum_terrains: Option<usize>,
    pub train_success: f64,
    pub val_success: f64,
    pub test_success: f64,
    pub optimizer_evaluations: usize,
    pub optimize_seconds: f64,
    pub sample_seconds: f64,
    pub eval_seconds: f64,
    /// The adaptive guiding samples' success and DDP's seconds (none and 0 without).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptive_guiding_success: Option<f64>,
    #[serde(default)]
    pub adaptive_seconds: f64,
}

/// A source of samples in the set, in the order it joined: a policy's on-policy
/// samples (its checkpoint and their seed), or, with `guiding`, the adaptive guiding
/// distributions DDP made against that policy (saved under `guiding/`) and their
/// samples' seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampledPolicy {
    pub checkpoint: String,
    pub seed: u64,
    /// The directory, in the run's, of the adapted distributions (`<terrain>.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guiding: Option<String>,
    /// With a curriculum, the first this many terrains of its order were active when
    /// the policy drew (none: all of them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub terrains: Option<usize>,
}

/// What survives between steps (`state.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunState {
    pub format: u32,
    pub config: TrainConfig,
    /// GPS iterations completed.
    pub completed: usize,
    pub wr: f64,
    pub best_iteration: usize,
    /// The checkpoint holding θ* (`init` or `iter-KKK`).
    pub best_checkpoint: String,
    pub supervised_loss: f64,
    pub initial_estimate: f64,
    pub history: Vec<IterationLog>,
    /// Every policy sampled so far, in order.
    pub sampled: Vec<SampledPolicy>,
    /// Every step's logged numbers, in order.
    pub metrics: Vec<Metrics>,
    /// Wall-clock seconds spent on the run so far, over all its processes.
    pub seconds: f64,
    /// CPU seconds spent on it so far; none for a run begun before they were recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_seconds: Option<f64>,
    /// The curriculum's order and stage (none without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curriculum: Option<super::curriculum::CurriculumState>,
    /// Mirror-descent GPS's state between iterations (none for importance-sampled GPS).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mdgps: Option<MdgpsState>,
}

/// What mirror-descent GPS carries from one iteration to the next; its per-iteration
/// numbers are in [`RunState::metrics`] (`mdgps/*`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MdgpsState {
    /// The C-step's KL bound now: `mdgps.epsilon`, halved by every undone step.
    pub epsilon: f64,
    /// The last policy whose own samples passed the guard, and how often they walked.
    pub accepted: Option<Accepted>,
    /// On-policy samples drawn so far (trajectories).
    pub on_policy_samples: usize,
    /// The checkpoint holding the policy after each iteration, in order.
    pub policies: Vec<String>,
    /// With `mdgps.step_rule`, each training terrain's bound multiplier and what its last
    /// step predicted and its samples returned.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub steps: Vec<TerrainStepRule>,
}

/// One terrain's step rule between iterations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainStepRule {
    /// The multiplier of `mdgps.epsilon` for its next C-step.
    pub multiplier: f64,
    /// The gain in return the last C-step predicted (none if it did not step).
    pub predicted_gain: Option<f64>,
    /// The mean return of the last iteration's samples that walked there.
    pub walked_return: Option<f64>,
}

/// A policy the guard accepted: its checkpoint and its own samples' success.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Accepted {
    pub checkpoint: String,
    /// The iteration that made it (0: θ⁰).
    pub iteration: usize,
    pub walked: f64,
}

/// The name of the checkpoint of GPS iteration `k`'s policy (0: the initialization).
pub fn checkpoint_name(k: usize) -> String {
    if k == 0 {
        "init".to_string()
    } else {
        format!("iter-{k:03}")
    }
}

/// A run's directory, held by this process alone while the value lives.
pub struct RunDir {
    dir: PathBuf,
    _lock: crate::io::RunLock,
}

/// The lock file of the run in `model_dir`: beside it, so that it is no file of the run.
pub fn lock_path(model_dir: &Path) -> PathBuf {
    let name = model_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".to_string());
    model_dir.with_file_name(format!(".{name}.lock"))
}

impl RunDir {
    /// Opens `model_dir` for a new run (refusing one that holds any run or files) or,
    /// with `resume`, for continuing the run there: returns its committed state, or
    /// `None` when it never committed one (it is started over). A resume refuses a config
    /// that differs from the run's in any key but [`RESUMABLE_KEYS`], naming them; a
    /// refusal changes no file. `log_dir` must not hold the logs of another run.
    pub fn open(
        model_dir: &Path,
        log_dir: &Path,
        config: &TrainConfig,
        resume: bool,
    ) -> Result<(Self, Option<RunState>)> {
        let lock = crate::io::RunLock::take(
            &lock_path(model_dir),
            &format!("the run in {}", model_dir.display()),
        )?;
        let run = Self {
            dir: model_dir.to_path_buf(),
            _lock: lock,
        };
        let state_path = run.state_path();
        if state_path.exists() {
            ensure!(
                resume,
                "{} already holds a run; pass --resume to continue it, or choose another --out or name",
                model_dir.display()
            );
            let state = RunState::read(&state_path)?;
            check_resumable(&state, config, model_dir)?;
            remove_stale_temporaries(model_dir)?;
            return Ok((run, Some(state)));
        }
        let has_files = std::fs::read_dir(model_dir)
            .map(|mut d| d.next().is_some())
            .unwrap_or(false);
        if resume {
            ensure!(
                model_dir.is_dir(),
                "--resume: there is no run in {} to resume",
                model_dir.display()
            );
            crate::say!(
                "{} holds no committed state yet (the run stopped before its initialization was saved): starting it over",
                model_dir.display()
            );
        } else {
            ensure!(
                !has_files,
                "{} holds files of a run that never committed a state; pass --resume to start that run over, or choose another --out or name",
                model_dir.display()
            );
        }
        if let Some(f) = super::logger::Logger::existing_logs(log_dir)?.first() {
            bail!(
                "{} holds the logs of an earlier run ({}), but {} holds no run state; remove {} or choose another --out or name",
                log_dir.display(),
                f.display(),
                model_dir.display(),
                log_dir.display()
            );
        }
        remove_stale_temporaries(model_dir)?;
        std::fs::create_dir_all(model_dir)
            .with_context(|| format!("cannot create {}", model_dir.display()))?;
        Ok((run, None))
    }

    /// The run's directory, `models/<name>/`.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The directory of adaptive guiding distributions named `name` in a state.
    pub fn guiding_dir(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    pub fn checkpoint(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.bpk"))
    }

    pub fn state_path(&self) -> PathBuf {
        self.dir.join(STATE_FILE)
    }

    /// The copy of θ* for users (`eval --model …/best.bpk`).
    pub fn best_export(&self) -> PathBuf {
        self.checkpoint("best")
    }

    /// The final summary, written when the run ends.
    pub fn result_path(&self) -> PathBuf {
        self.dir.join("result.json")
    }

    /// The one transition of a step: `state.json`, atomically; then θ*'s copy.
    pub fn commit(&self, state: &RunState) -> Result<()> {
        crate::io::write_atomic(
            &self.state_path(),
            serde_json::to_string_pretty(state)?.as_bytes(),
        )?;
        self.export_best(state)
    }

    /// Refreshes `best.bpk` from the checkpoint the state names.
    pub fn export_best(&self, state: &RunState) -> Result<()> {
        let source = self.checkpoint(&state.best_checkpoint);
        let bytes = std::fs::read(&source)
            .with_context(|| format!("cannot read the checkpoint {}", source.display()))?;
        crate::io::write_atomic(&self.best_export(), &bytes)
    }

    /// The run's policy with the weights of checkpoint `name`.
    pub fn load_policy(&self, name: &str, device: &Device) -> Result<Policy> {
        let mut policy = Policy::load(&self.checkpoint("init"), device)?;
        if name != "init" {
            policy.net = Policy::load_weights(policy.net, &self.checkpoint(name))?;
        }
        Ok(policy)
    }
}

/// Removes the temporary files (`.NAME.tmp-PID`) a killed process left in `dir` before
/// their rename; none of them is named by any state.
fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    let mine = format!(".tmp-{}", std::process::id());
    for entry in entries {
        let path = entry?.path();
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        if name.starts_with('.') && name.contains(".tmp-") && !name.ends_with(&mine) {
            std::fs::remove_file(&path)
                .with_context(|| format!("cannot remove {}", path.display()))?;
        }
    }
    Ok(())
}

impl RunState {
    /// The checkpoint of θ* after committed step `step` (0: θ⁰).
    pub fn policy_after(&self, step: usize) -> String {
        match (step, &self.mdgps) {
            (0, _) => checkpoint_name(0),
            (k, Some(m)) => m.policies[k - 1].clone(),
            (k, None) => self.history[k - 1].best_checkpoint.clone(),
        }
    }

    /// θ⁰'s success as logged at step 0; none if the run has not evaluated it.
    pub fn initial_success(&self) -> Option<crate::evaluation::Success> {
        let step0 = self.metrics.iter().find(|m| m.step == 0)?;
        let value = |key: &str| step0.values.get(key).copied();
        Some(crate::evaluation::Success {
            train: value("eval/train_success")?,
            val: value("eval/val_success")?,
            test: value("eval/test_success")?,
        })
    }

    /// The committed state of the run in `model_dir`.
    pub fn load(model_dir: &Path) -> Result<Self> {
        Self::read(&model_dir.join(STATE_FILE))
    }

    fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a run state", path.display()))?;
        let format = value.get("format").and_then(|f| f.as_u64()).unwrap_or(1);
        ensure!(
            format == u64::from(FORMAT),
            "{} was written by another version of train (state format {format}, this one reads {FORMAT}); it cannot be resumed: start a new run",
            path.display()
        );
        serde_json::from_value(value)
            .with_context(|| format!("{} is not a run state", path.display()))
    }
}

/// Refuses to resume `state` with `config` if they differ in any key but
/// [`RESUMABLE_KEYS`], or if the config asks for fewer iterations than were done.
fn check_resumable(state: &RunState, config: &TrainConfig, dir: &Path) -> Result<()> {
    let changed: Vec<String> = state
        .config
        .differing_keys(config)?
        .into_iter()
        .filter(|k| !RESUMABLE_KEYS.contains(&k.as_str()))
        .collect();
    if !changed.is_empty() {
        let (old, new) = (
            serde_json::to_value(&state.config)?,
            serde_json::to_value(config)?,
        );
        let show = |v: &serde_json::Value, key: &str| {
            key.split('.')
                .try_fold(v, |v, k| v.get(k))
                .map_or("(absent)".to_string(), |x| x.to_string())
        };
        let list: Vec<String> = changed
            .iter()
            .map(|k| format!("{k} ({} → {})", show(&old, k), show(&new, k)))
            .collect();
        bail!(
            "--resume: the run in {} was made with another config; these keys differ: {}. Only {} may change on a resume",
            dir.display(),
            list.join(", "),
            RESUMABLE_KEYS.join(", ")
        );
    }
    ensure!(
        config.gps.iterations >= state.completed,
        "--resume: the run in {} has completed {} iterations; gps.iterations = {} would undo some",
        dir.display(),
        state.completed,
        config.gps.iterations
    );
    Ok(())
}
