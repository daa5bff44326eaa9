//! Benchmarks that print their figures; the last line of standard output is JSON. Each
//! subcommand is a module of [`gps_biped::bench`]; `experiments/bench/README.md` has the
//! figures.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use gps_biped::bench;
use gps_biped::policy::Activation;

#[derive(Parser, Debug)]
#[command(about = "Benchmarks of the simulator and the learning code")]
struct Args {
    #[command(flatten)]
    data: gps_biped::cli::DataDir,
    #[command(subcommand)]
    what: What,
}

#[derive(Subcommand, Debug)]
enum What {
    /// Control steps per second of the simulator on one thread, SIMBICON walking.
    Sim {
        /// Terrain to walk on.
        #[arg(long, default_value = "train-00")]
        terrain: String,
        /// Trials to time (each 700 steps); the median trial sets the figure.
        #[arg(long, default_value_t = 10)]
        trials: usize,
        /// Physics steps per control step (default: the simulator's).
        #[arg(long)]
        substeps: Option<usize>,
        /// Rapier solver substeps per physics step (default: the simulator's).
        #[arg(long)]
        solver_iterations: Option<usize>,
        /// Flush denormal floats to zero (FTZ/DAZ) while timing.
        #[arg(long)]
        flush_denormals: bool,
    },
    /// One-step prediction error of linear dynamics models on held-out noisy rollouts
    /// around the demonstration: finite differences (fine and coarse) and least squares.
    Dynamics {
        #[arg(long, default_value = "train-00")]
        terrain: String,
        /// Noisy rollouts to fit the least-squares model on.
        #[arg(long, default_value_t = 40)]
        train: usize,
        /// Held-out noisy rollouts to measure on.
        #[arg(long, default_value_t = 10)]
        test: usize,
        /// Half-width of the time window each least-squares fit pools.
        #[arg(long, default_value_t = 2)]
        window: usize,
    },
    /// One evaluation of the GPS objective Φ and its gradient on synthetic samples at
    /// the paper's scale (10 terrains × 180 samples × 700 steps).
    Gps {
        /// shallow50, shallow100, deep20, deep50, rnn20, rnn50.
        #[arg(long, default_value = "deep50")]
        arch: String,
        #[arg(long, value_enum, default_value = "softplus")]
        activation: ActivationArg,
        #[arg(long, default_value_t = 1800)]
        trajectories: usize,
        #[arg(long, default_value_t = 700)]
        steps: usize,
        #[arg(long, default_value_t = 10)]
        terrains: usize,
        #[arg(long, value_enum, default_value = "flex")]
        device: gps_biped::backend::Backend,
        /// Timed repetitions after one warm-up; the median sets the figure.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Flush denormal floats to zero (FTZ/DAZ) on every thread while timing.
        #[arg(long)]
        flush_denormals: bool,
        /// Run the network on this many column chunks in parallel threads (1 = one graph).
        #[arg(long, default_value_t = 1)]
        chunks: usize,
        /// One terrain's graphs at a time, each on `--chunks` chunks, as `train` runs Φ
        /// (its sum over terrains); without it, the chunks hold all terrains at once.
        #[arg(long)]
        by_terrain: bool,
    },
    /// The layer products of one chunk of Φ (feed-forward nets), each alone on one
    /// thread, in GFLOP/s: how near they are to the core's arithmetic limit.
    Products {
        #[arg(long, default_value = "deep50")]
        arch: String,
        /// Rows of the chunk (`train`'s at the paper's scale: a terrain's 126 000
        /// time steps on two chunks).
        #[arg(long, default_value_t = 63_000)]
        rows: usize,
        /// Timed repetitions after one warm-up; the minimum sets the figure.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
    },
    /// Steps per second of the supervised initialization's optimizer: Adam on random
    /// minibatches of time steps (the deep 50 config's 4096) out of 560 000.
    Fit {
        #[arg(long, default_value = "deep50")]
        arch: String,
        #[arg(long, value_enum, default_value = "softplus")]
        activation: ActivationArg,
        #[arg(long, default_value_t = 4096)]
        minibatch_steps: usize,
        #[arg(long, default_value_t = 300)]
        steps: usize,
        #[arg(long, value_enum, default_value = "flex")]
        device: gps_biped::backend::Backend,
        /// Run the network on this many column chunks in parallel threads (as `train`).
        #[arg(long, default_value_t = 2)]
        chunks: usize,
    },
    /// Policy evaluations per second for rollouts: the nalgebra copy against the Burn
    /// module called on one state at a time.
    Policy {
        #[arg(long, default_value = "deep50")]
        arch: String,
        #[arg(long, default_value_t = 20000)]
        calls: usize,
        #[arg(long, value_enum, default_value = "flex")]
        device: gps_biped::backend::Backend,
    },
    /// One DDP iteration on the biped's 700-step demonstration, by phase.
    Ddp {
        #[arg(long, default_value = "train-00")]
        terrain: String,
        /// Repetitions; the median sets the figures.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Linearize by one-sided differences (`ddp.dynamics = "forward_differences"`)
        /// instead of central ones.
        #[arg(long)]
        forward_differences: bool,
    },
    /// The reward breakdown of a controller's noisy trials: each term's cost per step
    /// before and after the first failure, the return per trial by how the trials ended
    /// (walked, fell, stopped), and the fall rates at which walking stops paying against
    /// standing still and against the controller's own stopped trials.
    Reward {
        /// `simbicon`, `limp` (no torque) or a checkpoint (models/<run>/best.bpk).
        #[arg(long, default_value = "simbicon")]
        controller: String,
        /// Also the break-even fall rate against this controller's mean return on the
        /// same trials (`simbicon`, `limp` or a checkpoint, e.g. one that stops).
        #[arg(long)]
        against: Option<String>,
        /// Which fixed terrains (ignored when --terrain is given).
        #[arg(long, value_enum, default_value = "train")]
        set: gps_biped::terrain::TerrainSet,
        /// A fixed terrain's name or a terrain file; may be repeated.
        #[arg(long)]
        terrain: Vec<String>,
        /// Noisy trials per terrain.
        #[arg(long, default_value_t = 5)]
        trials: usize,
        /// Base seed of the trials' motor noise (the evaluation's by default).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        reward: gps_biped::cli::RewardArgs,
    },
    /// The parts of one mirror-descent GPS C-step on a policy's own samples on one
    /// terrain: the fitted dynamics' held-out error, the policy linearization's residual,
    /// and the KL-bounded controller's η, KL and predicted improvement at each bound.
    Mdgps {
        /// The policy whose samples are drawn.
        #[arg(long, default_value = "models/reference/deep50/best.bpk")]
        checkpoint: std::path::PathBuf,
        #[arg(long, default_value = "train-00")]
        terrain: String,
        /// On-policy samples the fits use (the walking ones).
        #[arg(long, default_value_t = 20)]
        samples: usize,
        /// Held-out samples the dynamics are judged on.
        #[arg(long, default_value_t = 10)]
        held_out: usize,
        /// The prior's strength, in samples.
        #[arg(long, default_value_t = 1.0)]
        strength: f64,
        /// The samples' action noise, N·m.
        #[arg(long, default_value_t = 10.0)]
        policy_std: f64,
        /// Mean KL bounds per step to solve at; may be repeated.
        #[arg(long, default_values_t = [0.1, 1.0, 10.0])]
        epsilon: Vec<f64>,
        #[arg(long, default_value_t = 700)]
        steps: usize,
        #[command(flatten)]
        reward: gps_biped::cli::RewardArgs,
    },
    /// A few on-policy mirror-descent GPS iterations from a checkpoint on the first
    /// training terrains, with the validation terrains' success after each.
    MdgpsIterations {
        #[arg(long, default_value = "models/reference/deep50-paper/init.bpk")]
        checkpoint: std::path::PathBuf,
        #[arg(long, default_value_t = 10)]
        terrains: usize,
        #[arg(long, default_value_t = 3)]
        iterations: usize,
        /// On-policy samples per terrain and iteration.
        #[arg(long, default_value_t = 20)]
        samples: usize,
        /// The C-step's mean KL bound per step.
        #[arg(long, default_value_t = 1.0)]
        epsilon: f64,
        #[arg(long, default_value_t = 1.0)]
        strength: f64,
        #[arg(long, default_value_t = 10.0)]
        policy_std: f64,
        /// LBFGS iterations of the S-step.
        #[arg(long, default_value_t = 50)]
        s_step_iterations: usize,
        /// Validation trials per terrain after each iteration.
        #[arg(long, default_value_t = 5)]
        eval_trials: usize,
        /// What the S-step regresses onto: the C-step controller's mean (`controller`,
        /// as Berkeley GPS) or the network's own plus the C-step's change (`change`).
        #[arg(long, value_enum, default_value = "controller")]
        target: TargetArg,
        /// Undo a step whose policy's own samples walk less than the one before it
        /// (beyond two standard errors), and halve ε.
        #[arg(long)]
        guard: bool,
        #[command(flatten)]
        reward: gps_biped::cli::RewardArgs,
    },
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum TargetArg {
    Controller,
    Change,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum ActivationArg {
    Softplus,
    Relu,
}

impl From<ActivationArg> for Activation {
    fn from(a: ActivationArg) -> Self {
        match a {
            ActivationArg::Softplus => Activation::Softplus,
            ActivationArg::Relu => Activation::Relu,
        }
    }
}

fn main() -> ExitCode {
    gps_biped::cli::exit_quietly_on_closed_pipe();
    gps_biped::memory::retain_freed_memory();
    let args = Args::parse();
    if let Err(e) = args.data.apply() {
        return gps_biped::cli::finish(Err(e));
    }
    let result = match args.what {
        What::Sim {
            terrain,
            trials,
            substeps,
            solver_iterations,
            flush_denormals,
        } => bench::sim::sim(
            &terrain,
            trials,
            substeps,
            solver_iterations,
            flush_denormals,
        ),
        What::Ddp {
            terrain,
            repeats,
            forward_differences,
        } => bench::ddp::ddp(&terrain, repeats, forward_differences),
        What::Gps {
            arch,
            activation,
            trajectories,
            steps,
            terrains,
            device,
            repeats,
            flush_denormals,
            chunks,
            by_terrain,
        } => bench::gps::gps(
            &arch,
            activation.into(),
            trajectories,
            steps,
            terrains,
            device,
            repeats,
            flush_denormals,
            chunks,
            by_terrain,
        ),
        What::Fit {
            arch,
            activation,
            minibatch_steps,
            steps,
            device,
            chunks,
        } => bench::fit::fit(
            &arch,
            activation.into(),
            minibatch_steps,
            steps,
            device,
            chunks,
        ),
        What::Products {
            arch,
            rows,
            repeats,
        } => bench::products::products(&arch, rows, repeats),
        What::Policy {
            arch,
            calls,
            device,
        } => bench::policy::policy(&arch, calls, device),
        What::Dynamics {
            terrain,
            train,
            test,
            window,
        } => bench::dynamics::dynamics(&terrain, train, test, window),
        What::Mdgps {
            checkpoint,
            terrain,
            samples,
            held_out,
            strength,
            policy_std,
            epsilon,
            steps,
            reward,
        } => bench::mdgps::mdgps(&bench::mdgps::Settings {
            checkpoint: &checkpoint,
            terrain: &terrain,
            samples,
            held_out,
            strength,
            policy_std,
            epsilons: &epsilon,
            steps,
            reward: reward.config(),
        }),
        What::MdgpsIterations {
            checkpoint,
            terrains,
            iterations,
            samples,
            epsilon,
            strength,
            policy_std,
            s_step_iterations,
            eval_trials,
            target,
            guard,
            reward,
        } => bench::mdgps::iterations(&bench::mdgps::IterationSettings {
            checkpoint: &checkpoint,
            terrains,
            iterations,
            step: gps_biped::mdgps::iteration::Settings {
                samples,
                strength,
                epsilon,
                policy_std,
                s_step: gps_biped::gps::OptimizerConfig {
                    iterations: s_step_iterations,
                    ..gps_biped::gps::OptimizerConfig::default()
                },
                target: match target {
                    TargetArg::Controller => gps_biped::gps::config::SStepTarget::Controller,
                    TargetArg::Change => gps_biped::gps::config::SStepTarget::Change,
                },
                multipliers: Vec::new(),
                memory_in_state: false,
            },
            eval_trials,
            reward: reward.config(),
            guard,
        }),
        What::Reward {
            controller,
            against,
            set,
            terrain,
            trials,
            seed,
            reward,
        } => gps_biped::terrain::select(&terrain, &[], set).and_then(|terrains| {
            bench::reward::reward(
                &bench::reward::Subject::parse(&controller),
                against
                    .as_deref()
                    .map(bench::reward::Subject::parse)
                    .as_ref(),
                &terrains,
                trials,
                reward.config(),
                seed,
            )
        }),
    };
    gps_biped::cli::finish(result)
}
