//! What a GPS run fixes before it starts: devices, simulator and rollout settings, the
//! gait, the training, validation and test terrains, and where its files go; plus the
//! small tools every phase uses (progress bars that are kill points, network snapshots
//! for rollouts, the evaluation on the three terrain sets).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use burn::module::Module;
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;

use super::config::TrainConfig;
use crate::evaluation::{self, Report};
use crate::policy::{InferencePolicy, Policy, PolicyController};
use crate::rollout::RolloutConfig;
use crate::seeds::{self, Purpose};
use crate::simbicon::Gait;
use crate::simulator::SimConfig;
use crate::terrain::{self, Terrain};

/// Base seed of the evaluation trials, shared with `eval` and `demo` so their numbers
/// are comparable.
pub const EVAL_SEED: u64 = 0;

/// Options that are not part of the experiment.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Continue the run in `models/<name>/` from its last committed state.
    pub resume: bool,
    /// Where DDP distributions are cached (default `runs/cache/ddp`).
    pub cache_dir: Option<PathBuf>,
}

/// Everything fixed for a run.
pub struct Setup {
    pub config: TrainConfig,
    pub device: Device,
    pub eval_device: Device,
    pub sim: SimConfig,
    pub rollout: RolloutConfig,
    pub gait: Gait,
    pub train: Vec<Arc<Terrain>>,
    pub val: Vec<Arc<Terrain>>,
    pub test: Vec<Arc<Terrain>>,
    pub model_dir: PathBuf,
    pub log_dir: PathBuf,
    pub cache_dir: PathBuf,
}

impl Setup {
    pub fn prepare(config: TrainConfig, options: &TrainOptions) -> Result<Self> {
        config.validate()?;
        let device = config.device.autodiff_device()?;
        let eval_device = config.device.device()?;
        // Network initialization draws from the device's generator.
        let init_seed = seeds::stream(config.seed, Purpose::NetworkInit, 0);
        device.seed(init_seed);
        eval_device.seed(init_seed);
        let sim = SimConfig {
            motor_noise: config.motor_noise,
            ..SimConfig::default()
        };
        let rollout = RolloutConfig {
            steps: config.steps,
            reward: config.reward,
            ..RolloutConfig::default()
        };
        let load = |names: &[String]| -> Result<Vec<Arc<Terrain>>> {
            names
                .iter()
                .map(|n| terrain::resolve(n).map(Arc::new))
                .collect()
        };
        Ok(Self {
            device,
            eval_device,
            sim,
            rollout,
            gait: Gait::committed()?,
            train: load(&config.train_terrains.names()?)?,
            val: load(&config.val_terrains)?,
            test: load(&config.test_terrains)?,
            model_dir: config.models_dir.join(&config.name),
            log_dir: config.runs_dir.join(&config.name),
            cache_dir: options
                .cache_dir
                .clone()
                .unwrap_or_else(crate::ddp::cache::default_dir),
            config,
        })
    }

    /// The stream of `purpose` at `index` for this run's seed.
    pub fn stream(&self, purpose: Purpose, index: usize) -> u64 {
        seeds::stream(self.config.seed, purpose, index as u64)
    }

    /// The paper's protocol on the training, validation and test terrains.
    pub fn evaluate(&self, policy: &Policy) -> Result<Evaluations> {
        let inference = InferencePolicy::new(&snapshot(policy, &self.eval_device));
        let run = |set: &str, terrains: &[Arc<Terrain>]| -> Result<Report> {
            crate::io::kill_point(&format!("evaluate on the {set} terrains"));
            Ok(evaluation::evaluate(
                terrains,
                |_| PolicyController::new(&inference, false, 0),
                self.config.eval_trials,
                &self.sim,
                &self.rollout,
                EVAL_SEED,
            )?
            .0)
        };
        Ok(Evaluations {
            train: run("training", &self.train)?,
            val: run("validation", &self.val)?,
            test: run("test", &self.test)?,
        })
    }
}

impl Setup {
    /// Pictures of `policy`'s first evaluation trial on the first training and the first
    /// test terrain, with their TensorBoard tags.
    pub fn rollout_pictures(&self, policy: &Policy) -> Result<Vec<(String, crate::render::Rgb)>> {
        let inference = InferencePolicy::new(&snapshot(policy, &self.eval_device));
        let mut out = Vec::new();
        for (tag, terrain) in [
            ("rollout/train", &self.train[0]),
            ("rollout/test", &self.test[0]),
        ] {
            let (_, trials) = evaluation::evaluate(
                std::slice::from_ref(terrain),
                |_| PolicyController::new(&inference, false, 0),
                1,
                &self.sim,
                &self.rollout,
                EVAL_SEED,
            )?;
            let rgb = crate::render::render_rgb(&[terrain.as_ref()], &[&trials[0]])?;
            out.push((format!("{tag}/{}", terrain.name), rgb));
        }
        Ok(out)
    }
}

/// A policy evaluated on the three terrain sets.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluations {
    pub train: Report,
    pub val: Report,
    pub test: Report,
}

/// A copy of the policy without autodiff, on the evaluation device.
pub fn snapshot(policy: &Policy, device: &Device) -> Policy {
    Policy {
        net: policy.net.valid().to_device(device),
        ..policy.clone()
    }
}

/// A progress bar for one phase (hidden off a terminal); every tick is a kill point.
pub struct Progress {
    bar: ProgressBar,
    phase: String,
}

impl Progress {
    pub fn new(len: u64, phase: &str) -> Self {
        let bar = if std::io::stdout().is_terminal() {
            ProgressBar::new(len)
        } else {
            ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden())
        };
        bar.set_style(
            ProgressStyle::with_template(
                "{msg:>12} [{bar:30}] {pos}/{len} {elapsed_precise} ({per_sec}, eta {eta})",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        bar.set_message(phase.to_string());
        Self {
            bar,
            phase: phase.to_string(),
        }
    }

    pub fn inc(&self) {
        crate::io::kill_point(&self.phase);
        self.bar.inc(1);
    }

    pub fn set_message(&self, message: String) {
        self.bar.set_message(message);
    }

    pub fn println(&self, line: String) {
        self.bar.println(line);
    }

    pub fn finish(self) {
        self.bar.finish_and_clear();
    }
}
