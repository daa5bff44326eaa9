//! Turns a SIMBICON demonstration on a terrain into a linear-Gaussian distribution of
//! good trajectories with DDP (cached per terrain and settings), draws guiding samples
//! from it under motor noise, and prints, as the last line, a JSON summary.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use clap::Parser;
use gps_biped::ddp::LinearGaussian;
use gps_biped::ddp::biped::{
    BaseLaw, DdpSettings, DynamicsModel, PolicyPrior, adapt, cached_distribution, guiding_samples,
    mean_trajectory, optimize, policy_distance,
};
use gps_biped::ddp::cache;
use gps_biped::gps::GpsSettings;
use gps_biped::mdgps::kl_ddp::{self, Settings as KlSettings};
use gps_biped::mdgps::verdict;
use gps_biped::policy::{InferencePolicy, Policy};
use gps_biped::render::{check_path, render};
use gps_biped::rollout::{RolloutConfig, Trajectory};
use gps_biped::seeds;
use gps_biped::simbicon::Gait;
use gps_biped::simulator::SimConfig;
use gps_biped::terrain::{self, Terrain};

#[derive(Parser, Debug)]
#[command(about = "DDP from a SIMBICON demonstration, and guiding samples from its distribution")]
struct Args {
    #[command(flatten)]
    data: gps_biped::cli::DataDir,
    /// A fixed terrain's name (train-03) or a terrain file.
    #[arg(long, default_value = "train-00")]
    terrain: String,
    /// Most DDP iterations.
    #[arg(long, default_value_t = DdpSettings::default().solver.iterations)]
    iterations: usize,
    /// Guiding samples to draw.
    #[arg(long, default_value_t = 80)]
    samples: usize,
    /// Covariance multiplier of the distribution (Σ = T · (−Q_uu)⁻¹). With the
    /// paper's torque weight, (−Q_uu)⁻¹ is of order 1/(2·10⁻⁴) N²m²: T = 10⁻³ gives
    /// torque noise of a few N·m.
    #[arg(long, default_value_t = DdpSettings::default().temperature)]
    temperature: f64,
    /// Control steps (the paper's 700).
    #[arg(long, default_value_t = 700)]
    steps: usize,
    /// Also write the distribution here (JSON).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Render DDP's mean trajectory and the first three samples.
    #[arg(long)]
    render: Option<PathBuf>,
    /// Base seed of the samples.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Noisy trials that score each line-search candidate.
    #[arg(long, default_value_t = DdpSettings::default().robust_trials)]
    robust_trials: usize,
    /// How to linearize the dynamics: central finite differences through the simulator,
    /// one-sided ones (`forward`), or least squares on noisy rollouts.
    #[arg(long, value_enum, default_value = "fd")]
    dynamics: Dynamics,
    /// Noisy rollouts per least-squares fit.
    #[arg(long, default_value_t = 40)]
    ls_rollouts: usize,
    /// Steps on either side pooled by each least-squares fit.
    #[arg(long, default_value_t = 2)]
    ls_window: usize,
    /// What DDP's offsets add to: SIMBICON itself, its state machine switching on each
    /// trajectory, or its feedback linearized once along the demonstration (as first
    /// built; its samples fall more under motor noise)
    #[arg(long, value_enum, default_value = "demonstrator")]
    base: Base,
    /// Recompute even if the cache has this terrain's distribution.
    #[arg(long)]
    no_cache: bool,
    /// Where cached distributions live.
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// Then run DDP again from the distribution, rewarded also by λ log π of this
    /// policy (a checkpoint, `…/best.bpk`): GPS's adaptive guiding step. The samples
    /// are drawn from the adapted distribution.
    #[arg(long)]
    toward: Option<PathBuf>,
    /// λ, the weight of log π in that reward.
    #[arg(long, default_value_t = GpsSettings::default().adaptive_weight)]
    weight: f64,
    /// DDP iterations of the adaptive step.
    #[arg(long, default_value_t = GpsSettings::default().adaptive_ddp_iterations)]
    adapt_iterations: usize,
    /// Noisy trials scoring the adaptive step's line-search candidates.
    #[arg(long, default_value_t = GpsSettings::default().adaptive_robust_trials)]
    adapt_robust_trials: usize,
    /// What the line-search step α moves: the offsets alone with the new feedback at
    /// full strength (`full-feedback`, the default), or the whole law (`interpolated`:
    /// α → 0 returns to the incumbent law).
    #[arg(long, value_enum, default_value = "full-feedback")]
    line_search: LineSearchArg,
    /// Print every line-search candidate (μ, α, predicted and actual change, noisy change,
    /// successes lost) and add them to the JSON; DDP runs without the cache.
    #[arg(long)]
    candidates: bool,
    /// Then improve the distribution by DDP's KL mode: this many rounds of KL-bounded
    /// steps from its own noisy samples (0: off). The samples are drawn from the result.
    #[arg(long, default_value_t = 0)]
    kl_rounds: usize,
    /// Noisy samples of each law per KL round.
    #[arg(long, default_value_t = KlSettings::default().samples)]
    kl_samples: usize,
    /// The KL mode's bound on the mean KL per step at the start, nats.
    #[arg(long, default_value_t = KlSettings::default().epsilon)]
    kl_epsilon: f64,
    /// The torque weight of the KL mode's cost (default: the return's).
    #[arg(long)]
    kl_torque_weight: Option<f64>,
    #[command(flatten)]
    reward: gps_biped::cli::RewardArgs,
}

impl Args {
    /// The KL mode's settings, if it is on.
    fn kl(&self) -> Option<KlSettings> {
        (self.kl_rounds > 0).then(|| KlSettings {
            rounds: self.kl_rounds,
            samples: self.kl_samples,
            epsilon: self.kl_epsilon,
            cost_torque_weight: self.kl_torque_weight,
            ..KlSettings::default()
        })
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum LineSearchArg {
    FullFeedback,
    Interpolated,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum Base {
    Demonstrator,
    Linearized,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum Dynamics {
    Fd,
    Forward,
    Ls,
}

/// Refuses bad options before any work.
fn check(args: &Args) -> Result<()> {
    if let Some(p) = &args.render {
        check_path(p)?;
    }
    gps_biped::rollout::check_steps(args.steps).context("--steps")?;
    if let Some(kl) = args.kl() {
        kl.validate()
            .context("--kl-rounds, --kl-samples, --kl-epsilon, --kl-torque-weight")?;
    }
    if let Some(path) = &args.toward {
        ensure!(
            args.weight > 0.0 && args.weight.is_finite(),
            "--weight must be positive"
        );
        ensure!(
            path.is_file(),
            "--toward {}: no such checkpoint",
            path.display()
        );
    }
    Ok(())
}

/// DDP's settings as the options give them, validated.
fn settings(args: &Args) -> Result<DdpSettings> {
    let mut settings = DdpSettings::default();
    settings.solver.line_search = match args.line_search {
        LineSearchArg::FullFeedback => gps_biped::ddp::LineSearch::FullFeedback,
        LineSearchArg::Interpolated => gps_biped::ddp::LineSearch::Interpolated,
    };
    settings.solver.iterations = args.iterations;
    settings.temperature = args.temperature;
    settings.robust_trials = args.robust_trials;
    settings.base = match args.base {
        Base::Demonstrator => BaseLaw::Demonstrator,
        Base::Linearized => BaseLaw::Linearized,
    };
    settings.dynamics = match args.dynamics {
        Dynamics::Fd => DynamicsModel::FiniteDifferences,
        Dynamics::Forward => DynamicsModel::ForwardDifferences,
        Dynamics::Ls => {
            ensure!(args.ls_rollouts >= 2, "--ls-rollouts must be at least 2");
            DynamicsModel::LeastSquares {
                rollouts: args.ls_rollouts,
                window: args.ls_window,
            }
        }
    };
    settings.validate()?;
    Ok(settings)
}

/// SIMBICON's own `count` trials on `terrain` with the guiding samples' motor-noise
/// seeds from `stream` (noise DDP never scored with): what DDP's distribution is
/// compared against out of sample. With no motor noise, the demonstration itself.
fn simbicon_trials(
    terrain: &Arc<Terrain>,
    gait: Gait,
    sim: &SimConfig,
    rollout: &RolloutConfig,
    count: usize,
    stream: u64,
) -> Result<Vec<Trajectory>> {
    (0..count)
        .map(|k| {
            let mut simbicon = gps_biped::simbicon::Simbicon::new(gait, terrain.clone());
            let seed = if sim.motor_noise == 0.0 {
                0
            } else {
                seeds::trial(stream, &terrain.name, k)
            };
            gps_biped::rollout::run_trial(terrain, sim, &mut simbicon, rollout, seed)
        })
        .collect()
}

/// What every step of a run shares: the terrain, the demonstrator, the simulator, the
/// rollout (with its return) and DDP's settings.
struct Task {
    terrain: Arc<Terrain>,
    gait: Gait,
    sim: SimConfig,
    rollout: RolloutConfig,
    settings: DdpSettings,
}

impl Task {
    fn of(args: &Args) -> Result<Self> {
        let rollout = RolloutConfig {
            steps: args.steps,
            reward: args.reward.config(),
            ..RolloutConfig::default()
        };
        rollout.reward.validate()?;
        Ok(Self {
            terrain: Arc::new(terrain::resolve(&args.terrain)?),
            gait: Gait::committed()?,
            sim: SimConfig::default(),
            rollout,
            settings: settings(args)?,
        })
    }
}

/// DDP's distribution and where it came from.
struct Solved {
    dist: LinearGaussian,
    /// The noiseless demonstration's return, when DDP ran (not when cached).
    demo_return: Option<f64>,
    cached: bool,
    candidates: Vec<gps_biped::ddp::Candidate>,
    /// Control steps simulated, when DDP ran.
    simulator_steps: Option<u64>,
}

fn run(args: Args) -> Result<()> {
    args.data.apply()?;
    check(&args)?;
    let task = Task::of(&args)?;
    let start = Instant::now();
    let mut history = Vec::new();
    let mut report = |it: &gps_biped::ddp::Iteration| {
        history.push(*it);
        print_iteration(it);
    };
    let solved = solve(&args, &task, &mut report)?;
    let seconds = start.elapsed().as_secs_f64();
    print_provenance(&solved, &task, args.steps);
    let (dist, toward) = match &args.toward {
        None => (solved.dist.clone(), None),
        Some(path) => adapt_toward(path, &solved.dist, &args, &task, &mut report)?,
    };
    let (start, dist, kl) = match args.kl() {
        None => (None, dist, None),
        Some(settings) => {
            let improved = kl_ddp::improve(
                &dist,
                &task.terrain,
                (&task.sim, &task.rollout),
                &settings,
                &mut print_round,
            )?;
            // The starting law on the same out-of-sample noise as the result: paired.
            let start = out_of_sample_samples(&dist, &args, &task)?;
            let (rate, mean) = success_and_return(&start);
            println!(
                "KL mode: {} steps accepted; the starting law's samples walk {rate:.3}, mean return {mean:.1}",
                improved.accepted()
            );
            let accepted = improved.accepted();
            (
                Some(start),
                improved.dist,
                Some((improved.rounds, accepted)),
            )
        }
    };
    if let Some(path) = &args.out {
        dist.save(path)
            .with_context(|| format!("cannot save {}", path.display()))?;
    }
    let demo_return = match solved.demo_return {
        Some(r) => r,
        None => noiseless_demonstration_return(&task)?,
    };
    let mean = mean_trajectory(&dist, &task.terrain, &task.sim, &task.rollout)?;
    let checked = OutOfSample::measure(&dist, &args, &task)?;
    if let Some(path) = &args.render {
        let mut shown: Vec<&Trajectory> = vec![&mean];
        shown.extend(checked.samples.iter().take(3));
        render(path, &[task.terrain.as_ref()], &shown)?;
        eprintln!("wrote {}", path.display());
    }
    let summary = serde_json::json!({
        "terrain": task.terrain.name,
        "demo_return": demo_return,
        "ddp_return": mean.total_reward(),
        "iterations": history.len(),
        "cached": solved.cached,
        "simulator_steps": solved.simulator_steps,
        "samples": checked.samples.len(),
        "sample_success_rate": checked.success_rate,
        "sample_mean_return": checked.mean_return,
        "demo_sample_success_rate": checked.demo_success_rate,
        "demo_sample_mean_return": checked.demo_mean_return,
        "seconds_per_iteration": if history.is_empty() { 0.0 } else { history.iter().map(|i| i.seconds).sum::<f64>() / history.len() as f64 },
        "seconds": seconds,
        "temperature": args.temperature,
        "dynamics": task.settings.dynamics,
        "base": task.settings.base,
        "policy_distance_before": toward.map(|t| t.0),
        "policy_distance_after": toward.map(|t| t.1),
        "return": task.rollout.reward.name(),
        "line_search": task.settings.solver.line_search,
        "accepted_steps": history.iter().filter(|i| i.alpha > 0.0).count(),
        "candidates": args.candidates.then_some(&solved.candidates),
        "kl": kl.map(|(rounds, accepted)| serde_json::json!({
            "rounds": rounds,
            "accepted_steps": accepted,
            "start_sample_success_rate": start.as_deref().map(|s| success_and_return(s).0),
            "start_sample_mean_return": start.as_deref().map(|s| success_and_return(s).1),
            "paired_gain": start.as_deref().map(|s| paired_gain(&checked.samples, s)),
        })),
    });
    println!("{summary}");
    Ok(())
}

fn print_round(r: &kl_ddp::Round) {
    let opt = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.4}"));
    let candidate = r.candidate.map_or("–".to_string(), |c| {
        format!("{:.1} ({} walked)", c.mean_return, c.walked)
    });
    println!(
        "KL round {:>2}: accepted law {:>9.1} ({} walked)  candidate {candidate}  {}  next: ε {:.4}  KL {}  η {}  predicted gain {}  {:.1} s",
        r.round,
        r.incumbent.mean_return,
        r.incumbent.walked,
        if r.accepted { "accepted" } else { "kept" },
        r.epsilon,
        opt(r.kl),
        opt(r.eta),
        opt(r.predicted_gain),
        r.seconds
    );
}

fn print_iteration(it: &gps_biped::ddp::Iteration) {
    println!(
        "iteration {:>3}: return {:>10.2}  noisy return {:>10.2} ({} walked)  improvement {:>9.3}  alpha {:.4}  mu {:.2e}  {:.2} s",
        it.iteration,
        it.expected_return,
        it.score,
        it.successes,
        it.improvement,
        it.alpha,
        it.mu,
        it.seconds
    );
}

/// DDP from the demonstration, or its distribution from the cache (never the cache with
/// `--no-cache`, nor when the candidates are asked for: only a run logs them).
fn solve(
    args: &Args,
    task: &Task,
    report: &mut dyn FnMut(&gps_biped::ddp::Iteration),
) -> Result<Solved> {
    let steps_before = gps_biped::simulator::control_steps_taken();
    if args.no_cache || args.candidates {
        let result = optimize(
            &task.terrain,
            task.gait,
            task.sim,
            task.rollout.reward,
            args.steps,
            &task.settings,
            report,
        )?;
        if args.candidates {
            print_candidates(&result.candidates);
        }
        // The demonstration, the finite differences, the line searches and their noisy
        // scoring trials: DDP's whole cost in simulation.
        let simulator_steps = gps_biped::simulator::control_steps_taken() - steps_before;
        return Ok(Solved {
            dist: result.dist,
            demo_return: Some(result.demo_return),
            cached: false,
            candidates: result.candidates,
            simulator_steps: Some(simulator_steps),
        });
    }
    let dir = args.cache_dir.clone().unwrap_or_else(cache::default_dir);
    let (dist, demo_return, cached) = cached_distribution(
        &task.terrain,
        task.gait,
        task.sim,
        &task.rollout,
        &task.settings,
        &dir,
        report,
    )?;
    Ok(Solved {
        dist,
        demo_return,
        cached,
        candidates: Vec::new(),
        simulator_steps: (!cached)
            .then(|| gps_biped::simulator::control_steps_taken() - steps_before),
    })
}

fn print_provenance(solved: &Solved, task: &Task, steps: usize) {
    if let Some(r) = solved.demo_return {
        println!("demonstration: return {r:.1}");
    }
    if let Some(n) = solved.simulator_steps {
        println!(
            "DDP simulated {n} control steps ({:.1} trials of {steps} steps)",
            n as f64 / steps as f64,
        );
    }
    if solved.cached {
        println!("distribution for {} from the cache", task.terrain.name);
    }
}

/// `--toward`: DDP again from `dist` with the checkpoint's policy as a prior, and the
/// mean distance from its actions before and after.
fn adapt_toward(
    path: &std::path::Path,
    dist: &LinearGaussian,
    args: &Args,
    task: &Task,
    report: &mut dyn FnMut(&gps_biped::ddp::Iteration),
) -> Result<(LinearGaussian, Option<(f64, f64)>)> {
    // --weight was checked with --toward before any work.
    let policy = Policy::load(path, &burn::tensor::Device::flex())?;
    let policy = Arc::new(InferencePolicy::new(&policy));
    let distance = |d: &LinearGaussian| {
        policy_distance(d, &task.terrain, &task.sim, &task.rollout, policy.as_ref())
    };
    let before = distance(dist)?;
    let prior = PolicyPrior {
        policy: policy.clone(),
        weight: args.weight,
    };
    let t0 = Instant::now();
    let mut settings = task.settings;
    settings.solver.iterations = args.adapt_iterations;
    settings.robust_trials = args.adapt_robust_trials;
    let adapted = adapt(
        dist,
        &task.terrain,
        task.gait,
        task.sim,
        task.rollout.reward,
        &settings,
        Some(prior),
        report,
    )?;
    let after = distance(&adapted.dist)?;
    println!(
        "toward {}: mean |u − μ_θ(x)| {before:.2} → {after:.2} N·m per joint ({:.1} s)",
        path.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok((adapted.dist, Some((before, after))))
}

/// The demonstration's return without noise (a cached run did not simulate it).
fn noiseless_demonstration_return(task: &Task) -> Result<f64> {
    let quiet = SimConfig {
        motor_noise: 0.0,
        ..task.sim
    };
    Ok(simbicon_trials(&task.terrain, task.gait, &quiet, &task.rollout, 1, 0)?[0].total_reward())
}

/// Guiding samples from DDP's distribution beside SIMBICON under the same motor noise
/// (noise DDP never scored with): how the distribution compares out of sample.
struct OutOfSample {
    samples: Vec<Trajectory>,
    success_rate: f64,
    mean_return: f64,
    demo_success_rate: f64,
    demo_mean_return: f64,
}

/// `dist`'s samples on the out-of-sample noise.
fn out_of_sample_samples(
    dist: &LinearGaussian,
    args: &Args,
    task: &Task,
) -> Result<Vec<Trajectory>> {
    let stream = seeds::stream(args.seed, seeds::Purpose::GuidingSamples, 0);
    guiding_samples(
        dist,
        &task.terrain,
        &task.sim,
        &task.rollout,
        args.samples,
        stream,
    )
}

impl OutOfSample {
    fn measure(dist: &LinearGaussian, args: &Args, task: &Task) -> Result<Self> {
        let stream = seeds::stream(args.seed, seeds::Purpose::GuidingSamples, 0);
        let samples = out_of_sample_samples(dist, args, task)?;
        let demo = simbicon_trials(
            &task.terrain,
            task.gait,
            &task.sim,
            &task.rollout,
            args.samples,
            stream,
        )?;
        let (success_rate, mean_return) = success_and_return(&samples);
        let (demo_success_rate, demo_mean_return) = success_and_return(&demo);
        println!(
            "samples: {}/{} succeed, mean return {mean_return:.1}",
            successes(&samples),
            samples.len()
        );
        println!(
            "SIMBICON under the same noise: {}/{} succeed, mean return {demo_mean_return:.1}",
            successes(&demo),
            demo.len()
        );
        Ok(Self {
            samples,
            success_rate,
            mean_return,
            demo_success_rate,
            demo_mean_return,
        })
    }
}

/// The paired gain in return of `after` over `before` (drawn on the same noise).
fn paired_gain(after: &[Trajectory], before: &[Trajectory]) -> serde_json::Value {
    let (mean, standard_error) =
        verdict::paired_gain(&verdict::returns(after), &verdict::returns(before));
    serde_json::json!({ "mean": mean, "standard_error": standard_error })
}

fn successes(trials: &[Trajectory]) -> usize {
    trials.iter().filter(|t| t.outcome.success).count()
}

/// The share of `trials` that walk, and their mean return.
fn success_and_return(trials: &[Trajectory]) -> (f64, f64) {
    let n = trials.len().max(1) as f64;
    (
        successes(trials) as f64 / n,
        trials.iter().map(Trajectory::total_reward).sum::<f64>() / n,
    )
}

/// One line per line-search candidate.
fn print_candidates(candidates: &[gps_biped::ddp::Candidate]) {
    let opt = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.1}"));
    for c in candidates {
        println!(
            "candidate: iteration {:>2}  mu {:.2e}  alpha {:.4}  predicted {:>9.1}  actual {:>9}  noisy change {:>9}  successes lost {:>3}  {}",
            c.iteration,
            c.mu,
            c.alpha,
            c.predicted,
            opt(c.actual),
            opt(c.noisy_change),
            c.successes_lost.map_or("–".to_string(), |l| l.to_string()),
            if c.accepted { "accepted" } else { "rejected" }
        );
    }
}

fn main() -> ExitCode {
    gps_biped::cli::exit_quietly_on_closed_pipe();
    gps_biped::cli::finish(run(Args::parse()))
}
