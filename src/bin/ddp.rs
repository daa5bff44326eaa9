//! Turns a SIMBICON demonstration on a terrain into a linear-Gaussian distribution of
//! good trajectories with DDP, draws guiding samples from it under motor noise, and
//! prints, as the last line, a JSON summary.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use clap::Parser;
use gps_biped::ddp::biped::BipedProblem;
use gps_biped::ddp::{DdpConfig, LinearGaussian, LinearGaussianController, solve};
use gps_biped::evaluation::trial_seed;
use gps_biped::render::{check_path, render};
use gps_biped::rollout::{RolloutConfig, Trajectory, run_trial};
use gps_biped::simbicon::{Gait, Simbicon};
use gps_biped::simulator::SimConfig;
use gps_biped::terrain::{self, Terrain};
use rayon::prelude::*;

#[derive(Parser, Debug)]
#[command(about = "DDP from a SIMBICON demonstration, and guiding samples from its distribution")]
struct Args {
    /// A fixed terrain's name (train-03) or a terrain file.
    #[arg(long, default_value = "train-00")]
    terrain: String,
    /// Most DDP iterations.
    #[arg(long, default_value_t = DdpConfig::default().iterations)]
    iterations: usize,
    /// Guiding samples to draw.
    #[arg(long, default_value_t = 80)]
    samples: usize,
    /// Covariance multiplier of the distribution (Σ = T · (−Q_uu)⁻¹). With the
    /// paper's torque weight, (−Q_uu)⁻¹ is of order 1/(2·10⁻⁴) N²m²: T = 10⁻³ gives
    /// torque noise of a few N·m.
    #[arg(long, default_value_t = 1e-3)]
    temperature: f64,
    /// Control steps (the paper's 700).
    #[arg(long, default_value_t = 700)]
    steps: usize,
    /// Write the distribution here (JSON).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Render the demonstration, DDP's mean trajectory and a few samples.
    #[arg(long)]
    render: Option<PathBuf>,
    /// Base seed of the samples.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Initial regularization of Q_uu.
    #[arg(long, default_value_t = DdpConfig::default().mu_init)]
    mu_init: f64,
    /// Smallest non-zero regularization.
    #[arg(long, default_value_t = DdpConfig::default().mu_min)]
    mu_min: f64,
    /// Largest regularization before giving up.
    #[arg(long, default_value_t = DdpConfig::default().mu_max)]
    mu_max: f64,
    /// Least regularization of the backward pass that makes the distribution.
    #[arg(long, default_value_t = DdpConfig::default().distribution_mu)]
    distribution_mu: f64,
}

fn run(args: Args) -> Result<()> {
    if let Some(p) = &args.render {
        check_path(p)?;
    }
    ensure!(args.steps > 0, "--steps must be at least 1");
    let terrain = Arc::new(terrain::resolve(&args.terrain)?);
    let gait = Gait::load(&Gait::default_path())?;
    let sim = SimConfig::default();
    let rollout_config = RolloutConfig {
        steps: args.steps,
        ..RolloutConfig::default()
    };
    let mut problem = BipedProblem::new(terrain.clone(), sim, rollout_config.reward, args.steps);
    let demo = problem.demonstration(Simbicon::new(gait, terrain.clone()))?;
    let demo_return = demo.total_reward();
    println!("demonstration: return {demo_return:.1}");

    let config = DdpConfig {
        iterations: args.iterations,
        mu_init: args.mu_init,
        mu_min: args.mu_min,
        mu_max: args.mu_max,
        distribution_mu: args.distribution_mu,
        ..DdpConfig::default()
    };
    let start = Instant::now();
    let solution = solve(&problem, demo, &config, |it| {
        println!(
            "iteration {:>3}: return {:>10.2}  noisy {:>10.2}  improvement {:>9.3}  alpha {:.4}  mu {:.2e}  {:.2} s",
            it.iteration, it.expected_return, it.score, it.improvement, it.alpha, it.mu, it.seconds
        );
    })?;
    let seconds = start.elapsed().as_secs_f64();
    let ddp_gain = solution
        .gains
        .gains
        .iter()
        .map(|k| k.amax())
        .fold(0.0, f64::max);
    let iterations = solution.history.len();
    let ddp_return = solution.rollout.total_reward();
    let dist = problem.torque_distribution(LinearGaussian::from_solution(
        &solution.rollout,
        &solution.gains,
        args.temperature,
    )?);
    if let Some(path) = &args.out {
        dist.save(path)
            .with_context(|| format!("cannot save {}", path.display()))?;
    }

    let samples: Vec<Trajectory> = (0..args.samples)
        .into_par_iter()
        .map(|k| {
            let seed = trial_seed(args.seed, &terrain.name, k);
            let mut controller = LinearGaussianController::new(&dist, true, seed ^ 0x5eed);
            run_trial(&terrain, &sim, &mut controller, &rollout_config, seed)
        })
        .collect::<Result<_>>()?;
    let successes = samples.iter().filter(|t| t.outcome.success).count();
    let mean_return =
        samples.iter().map(Trajectory::total_reward).sum::<f64>() / samples.len().max(1) as f64;
    println!(
        "samples: {successes}/{} succeed, mean return {mean_return:.1}",
        samples.len()
    );
    if let Some(path) = &args.render {
        let mean = run_trial(
            &terrain,
            &SimConfig {
                motor_noise: 0.0,
                ..sim
            },
            &mut LinearGaussianController::new(&dist, false, 0),
            &rollout_config,
            0,
        )?;
        let mut shown: Vec<&Trajectory> = vec![&mean];
        shown.extend(samples.iter().take(3));
        let terrains: Vec<&Terrain> = vec![terrain.as_ref()];
        render(path, &terrains, &shown)?;
        eprintln!("wrote {}", path.display());
    }
    let summary = serde_json::json!({
        "terrain": terrain.name,
        "demo_return": demo_return,
        "ddp_return": ddp_return,
        "iterations": iterations,
        "samples": samples.len(),
        "sample_success_rate": successes as f64 / samples.len().max(1) as f64,
        "sample_mean_return": mean_return,
        "seconds_per_iteration": seconds / iterations.max(1) as f64,
        "temperature": args.temperature,
        "max_ddp_gain": ddp_gain,
        "max_gain": dist.gains.iter().flatten().fold(0.0f64, |a, b| a.max(b.abs())),
        "max_std": dist.cov_chol.iter().flatten().fold(0.0f64, |a, b| a.max(b.abs())),
    });
    println!("{summary}");
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
