//! What every command-line program shares: errors go to standard error with their
//! whole chain of causes, and the exit status says whether the command succeeded.

use std::process::ExitCode;

/// Lets a closed standard output end a short command as the shell expects (`eval |
/// head`): Rust ignores SIGPIPE, so `println!` would panic on the closed pipe instead.
/// The long-running commands (`train`, `grid`) keep ignoring it and print with
/// [`say!`](crate::say), which drops what a closed pipe cannot take.
pub fn exit_quietly_on_closed_pipe() {
    // SAFETY: restoring a signal's default disposition at the start of `main`, before
    // any thread is spawned.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// `println!` that drops the line when standard output is gone (`train | head`), so a
/// closed pipe never ends a long run: its work is in its files, not its output.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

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

/// The return options of the commands that score trials outside a config (`bench
/// reward`, `ddp`): the paper's return unless one is asked for.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct RewardArgs {
    /// The failure-aware return: from the first failure, each remaining step costs
    /// --failure-cost.
    #[arg(long)]
    pub failure_aware: bool,
    /// The cost per step after a failure (default: a limp fall's).
    #[arg(long)]
    pub failure_cost: Option<f64>,
    /// Penalize the torques clamped to the motors' limits, not as commanded.
    #[arg(long)]
    pub clamped_torque: bool,
    /// The torque term's weight (default: the paper's 1e-4).
    #[arg(long)]
    pub torque_weight: Option<f64>,
}

impl RewardArgs {
    pub fn config(&self) -> crate::task::RewardConfig {
        let paper = crate::task::RewardConfig::default();
        crate::task::RewardConfig {
            failure_aware: self.failure_aware,
            failure_cost: self.failure_cost.unwrap_or(paper.failure_cost),
            torque: if self.clamped_torque {
                crate::task::TorqueTerm::Clamped
            } else {
                crate::task::TorqueTerm::Commanded
            },
            torque_weight: self.torque_weight.unwrap_or(paper.torque_weight),
            ..paper
        }
    }
}

/// The trials `eval` and `demo` run, and what they draw: everything but the terrain
/// set, whose default differs.
#[derive(clap::Args, Debug, Clone)]
pub struct TrialArgs {
    /// Noisy trials per terrain (the paper's 5).
    #[arg(long, default_value_t = 5)]
    pub trials: usize,
    /// A fixed terrain's name (train-03) or a terrain file; may be repeated.
    #[arg(long)]
    pub terrain: Vec<String>,
    /// Generate terrains on the fly from these seeds; may be repeated.
    #[arg(long)]
    pub terrain_seed: Vec<u64>,
    #[command(flatten)]
    pub render: RenderArgs,
    /// Motor noise standard deviation in N·m (default: the simulator's).
    #[arg(long)]
    pub noise: Option<f64>,
    /// Control steps per trial.
    #[arg(long, default_value_t = 700)]
    pub steps: usize,
    /// Base seed of the trials' motor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl TrialArgs {
    /// Refuses a bad count, length or picture option before any work.
    pub fn check(&self) -> anyhow::Result<()> {
        use anyhow::Context;
        crate::evaluation::check_trials(self.trials).context("--trials")?;
        crate::rollout::check_steps(self.steps).context("--steps")?;
        self.render.check(self.trials)
    }

    /// The simulator with `--noise`, validated.
    pub fn sim(&self) -> anyhow::Result<crate::simulator::SimConfig> {
        let mut sim = crate::simulator::SimConfig::default();
        if let Some(noise) = self.noise {
            sim.motor_noise = noise;
        }
        sim.validate()?;
        Ok(sim)
    }

    /// The rollout of `--steps` steps.
    pub fn rollout(&self) -> crate::rollout::RolloutConfig {
        crate::rollout::RolloutConfig {
            steps: self.steps,
            ..crate::rollout::RolloutConfig::default()
        }
    }
}

/// The picture options `eval` and `demo` share.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct RenderArgs {
    /// Write a picture (.png or .svg: trial --render-trial on each terrain) or an
    /// animation (.gif: that trial on one terrain).
    #[arg(long)]
    pub render: Option<std::path::PathBuf>,
    /// Which trial to draw (0 = the first).
    #[arg(long, default_value_t = 0)]
    pub render_trial: usize,
    /// The terrain of the animation (default: the first evaluated).
    #[arg(long)]
    pub render_terrain: Option<String>,
    /// Playback speed of the animation (1 = real time).
    #[arg(long, default_value_t = 1.0)]
    pub render_speed: f64,
}

impl RenderArgs {
    /// Refuses a bad path or option before any work.
    pub fn check(&self, trials: usize) -> anyhow::Result<()> {
        if let Some(path) = &self.render {
            crate::render::check_path(path)?;
            anyhow::ensure!(
                self.render_trial < trials,
                "--render-trial {} but only {trials} trials per terrain",
                self.render_trial
            );
            anyhow::ensure!(
                self.render_speed.is_finite() && self.render_speed > 0.0,
                "--render-speed must be positive"
            );
        }
        Ok(())
    }

    /// Refuses an animation's `--render-terrain` that is not among the terrains to be
    /// evaluated, before they are.
    pub fn check_terrain(
        &self,
        terrains: &[std::sync::Arc<crate::terrain::Terrain>],
    ) -> anyhow::Result<()> {
        match self.render {
            Some(_) => self.terrain_index(terrains).map(|_| ()),
            None => Ok(()),
        }
    }

    /// The index of the animation's terrain among `terrains` (the first by default).
    fn terrain_index(
        &self,
        terrains: &[std::sync::Arc<crate::terrain::Terrain>],
    ) -> anyhow::Result<usize> {
        let Some(name) = &self.render_terrain else {
            return Ok(0);
        };
        terrains
            .iter()
            .position(|t| &t.name == name)
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "--render-terrain {name} is not among the evaluated terrains ({})",
                    terrains
                        .iter()
                        .map(|t| t.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })
    }

    /// Draws what was asked from `trajectories` (terrain-major, `trials` per terrain,
    /// as [`crate::evaluation::evaluate`] returns them).
    pub fn write(
        &self,
        terrains: &[std::sync::Arc<crate::terrain::Terrain>],
        trajectories: &[crate::rollout::Trajectory],
        trials: usize,
    ) -> anyhow::Result<()> {
        use anyhow::Context;
        let Some(path) = &self.render else {
            return Ok(());
        };
        let k = self.render_trial;
        if path.extension().is_some_and(|e| e == "gif") {
            let index = self.terrain_index(terrains)?;
            let trial = &trajectories[index * trials + k];
            let animation = crate::render::Animation {
                speed: self.render_speed,
            };
            let frames = crate::render::animate(path, &terrains[index], trial, animation)
                .with_context(|| format!("cannot render {}", path.display()))?;
            eprintln!("wrote {} ({frames} frames)", path.display());
        } else {
            let chosen: Vec<_> = trajectories.iter().skip(k).step_by(trials).collect();
            let ts: Vec<&crate::terrain::Terrain> = terrains.iter().map(|t| t.as_ref()).collect();
            crate::render::render(path, &ts, &chosen)
                .with_context(|| format!("cannot render {}", path.display()))?;
            eprintln!("wrote {}", path.display());
        }
        Ok(())
    }
}
