//! Benchmarks that print their figures; the last line of standard output is JSON.
//!
//! `bench sim`: simulation speed on one thread, the biped walking under SIMBICON on a
//! fixed terrain (the whole 700-step trial is simulated even after a fall).

use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use clap::{Parser, Subcommand};
use gps_biped::rollout::{RolloutConfig, run_trial};
use gps_biped::simbicon::{Gait, Simbicon};
use gps_biped::simulator::SimConfig;
use gps_biped::terrain;

#[derive(Parser, Debug)]
#[command(about = "Benchmarks of the simulator and the learning code")]
struct Args {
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
    /// One DDP iteration on the biped's 700-step demonstration, by phase.
    Ddp {
        #[arg(long, default_value = "train-00")]
        terrain: String,
        /// Repetitions; the median sets the figures.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
    },
}

/// The biped's DDP problem on a fixed terrain with the default settings, and the
/// SIMBICON demonstration it starts from.
fn demonstration(
    terrain: &str,
) -> Result<(
    gps_biped::ddp::biped::BipedProblem,
    gps_biped::ddp::Rollout<gps_biped::ddp::biped::Steps>,
)> {
    use gps_biped::ddp::biped::{BipedProblem, DdpSettings};
    let terrain = Arc::new(terrain::resolve(terrain)?);
    let gait = Gait::load(&Gait::default_path())?;
    let rollout = RolloutConfig::default();
    let mut problem = BipedProblem::new(
        terrain.clone(),
        SimConfig::default(),
        rollout.reward,
        rollout.steps,
    )
    .with_settings(&DdpSettings::default());
    let demo = problem.demonstration(Simbicon::new(gait, terrain))?;
    Ok((problem, demo))
}

fn dynamics(terrain: &str, train: usize, test: usize, window: usize) -> Result<()> {
    use gps_biped::ddp::biped::DdpSettings;
    use gps_biped::ddp::{Feedback, Linearization, Matrix, Problem, Vector};
    let (mut problem, demo) = demonstration(terrain)?;
    let (n, m, h) = (18, 6, demo.actions.len());
    let zeros_k = vec![Vector::zeros(m); h];
    let zeros_gain = vec![Matrix::zeros(m, n); h];
    let law = Feedback {
        states: &demo.states,
        actions: &demo.actions,
        k: &zeros_k,
        gains: &zeros_gain,
        alpha: 0.0,
    };
    // Deviations (δx_t, δv_t, δx_{t+1}) from the nominal, for the steps before a failure.
    let deviations =
        |trajs: &[gps_biped::rollout::Trajectory]| -> Vec<Vec<(Vector, Vector, Vector)>> {
            trajs
                .iter()
                .map(|tr| {
                    let end = tr
                        .outcome
                        .failure
                        .map_or(h, |f| f.1.min(h))
                        .saturating_sub(1);
                    (0..end)
                        .map(|t| {
                            let x = Vector::from_column_slice(&tr.states[t]);
                            let u = Vector::from_column_slice(&tr.actions[t]);
                            let v = problem.offset(t, &x, &u);
                            let x1 = Vector::from_column_slice(&tr.states[t + 1]);
                            (
                                x - &demo.states[t],
                                v - &demo.actions[t],
                                x1 - &demo.states[t + 1],
                            )
                        })
                        .collect()
                })
                .collect()
        };
    let train_dev = deviations(&problem.noisy_rollouts(&law, train, 1000)?);
    let test_dev = deviations(&problem.noisy_rollouts(&law, test, 5000)?);
    let error = |predict: &dyn Fn(usize, &Vector, &Vector) -> Vector| -> f64 {
        let (mut err, mut size) = (0.0, 0.0);
        for tr in &test_dev {
            for (t, (dx, dv, dx1)) in tr.iter().enumerate() {
                err += (predict(t, dx, dv) - dx1).norm();
                size += dx1.norm();
            }
        }
        err / size
    };
    let mut rows = vec![(
        "no change (δx' = δx)".to_string(),
        error(&|_, dx, _| dx.clone()),
    )];
    let defaults = DdpSettings::default();
    for (eps_x, eps_u) in [(1e-6, 1e-4), (defaults.eps_state, defaults.eps_action)] {
        problem.eps_state = eps_x;
        problem.eps_action = eps_u;
        let lin: Vec<Linearization> = problem.linearize(&demo)?;
        rows.push((
            format!("finite differences, eps {eps_x:e} / {eps_u:e} N·m"),
            error(&|t, dx, dv| &lin[t].fx * dx + &lin[t].fu * dv),
        ));
    }
    // Least squares: δx_{s+1} ≈ A δx_s + B δv_s + c over |s − t| ≤ window, ridge-regularized.
    let fits: Vec<Matrix> = (0..h)
        .map(|t| {
            let lo = t.saturating_sub(window);
            let hi = (t + window).min(h - 1);
            let mut gram = Matrix::identity(n + m + 1, n + m + 1) * 1e-6;
            let mut cross = Matrix::zeros(n + m + 1, n);
            for tr in &train_dev {
                for (dx, dv, dx1) in tr.iter().take(hi + 1).skip(lo) {
                    let z = Vector::from_iterator(
                        n + m + 1,
                        dx.iter().chain(dv.iter()).copied().chain([1.0]),
                    );
                    gram += &z * z.transpose();
                    cross += &z * dx1.transpose();
                }
            }
            gram.cholesky()
                .map_or(Matrix::zeros(n + m + 1, n), |c| c.solve(&cross))
        })
        .collect();
    rows.push((
        format!("least squares, {train} rollouts, window ±{window}"),
        error(&|t, dx, dv| {
            let z =
                Vector::from_iterator(n + m + 1, dx.iter().chain(dv.iter()).copied().chain([1.0]));
            fits[t].transpose() * z
        }),
    ));
    for (name, e) in &rows {
        println!("{name:<50} one-step relative error {e:.4}");
    }
    println!(
        "{}",
        serde_json::json!({
            "bench": "dynamics",
            "terrain": problem.terrain.name,
            "train_rollouts": train,
            "test_rollouts": test,
            "models": rows.iter().map(|(k, e)| serde_json::json!({"model": k, "relative_error": e})).collect::<Vec<_>>(),
        })
    );
    Ok(())
}

fn ddp(terrain: &str, repeats: usize) -> Result<()> {
    use gps_biped::ddp::{Feedback, Problem, backward_pass};
    anyhow::ensure!(repeats > 0, "--repeats must be at least 1");
    let (problem, demo) = demonstration(terrain)?;
    let rollout = RolloutConfig::default();
    let mut phases: Vec<[f64; 4]> = Vec::new();
    for _ in 0..repeats {
        let t0 = Instant::now();
        let lin = problem.linearize(&demo)?;
        let quad = problem.quadratize(&demo);
        let t1 = Instant::now();
        let gains = backward_pass(&lin, &quad, 1e-4)?;
        let t2 = Instant::now();
        let law = Feedback {
            states: &demo.states,
            actions: &demo.actions,
            k: &gains.k,
            gains: &gains.gains,
            alpha: 0.5,
        };
        let candidate = problem.rollout(&law)?;
        let t3 = Instant::now();
        problem.score(&law, &candidate, 0)?;
        let t4 = Instant::now();
        phases.push([t1 - t0, t2 - t1, t3 - t2, t4 - t3].map(|d| d.as_secs_f64()));
    }
    phases.sort_by(|a, b| a.iter().sum::<f64>().total_cmp(&b.iter().sum::<f64>()));
    let [lin, back, fwd, score] = phases[phases.len() / 2];
    let total = lin + back + fwd + score;
    println!(
        "one DDP iteration ({} steps, {} threads): linearize {lin:.2} s, backward {back:.3} s, forward {fwd:.3} s, noisy score {score:.2} s; {total:.2} s with one line-search step",
        rollout.steps,
        rayon::current_num_threads()
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "ddp",
            "terrain": problem.terrain.name,
            "steps": rollout.steps,
            "threads": rayon::current_num_threads(),
            "linearize_seconds": lin,
            "backward_seconds": back,
            "forward_seconds": fwd,
            "score_seconds": score,
            "iteration_seconds": total,
        })
    );
    Ok(())
}

fn sim(
    terrain: &str,
    trials: usize,
    substeps: Option<usize>,
    solver_iterations: Option<usize>,
    flush_denormals: bool,
) -> Result<()> {
    anyhow::ensure!(trials > 0, "--trials must be at least 1");
    let flushed = flush_denormals && gps_biped::fpu::flush_denormals();
    let terrain = Arc::new(terrain::resolve(terrain)?);
    let gait = Gait::load(&Gait::default_path())?;
    let mut config = SimConfig::default();
    config.substeps = substeps.unwrap_or(config.substeps);
    config.solver_iterations = solver_iterations.unwrap_or(config.solver_iterations);
    let rollout = RolloutConfig::default();
    let mut seconds = Vec::with_capacity(trials);
    let mut successes = 0;
    for k in 0..trials {
        let mut controller = Simbicon::new(gait, terrain.clone());
        let start = Instant::now();
        let traj = run_trial(&terrain, &config, &mut controller, &rollout, k as u64)?;
        seconds.push(start.elapsed().as_secs_f64());
        successes += usize::from(traj.outcome.success);
    }
    seconds.sort_by(f64::total_cmp);
    let median = seconds[seconds.len() / 2];
    let steps_per_second = rollout.steps as f64 / median;
    let realtime = steps_per_second * config.control_dt;
    println!(
        "{} control steps ({} physics steps each) in {:.4} s: {:.0} control steps/s, {:.1} simulated s per wall s ({} of {} trials walked)",
        rollout.steps, config.substeps, median, steps_per_second, realtime, successes, trials
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "sim",
            "terrain": terrain.name,
            "threads": 1,
            "control_steps_per_second": steps_per_second,
            "physics_steps_per_second": steps_per_second * config.substeps as f64,
            "simulated_seconds_per_second": realtime,
            "seconds_per_trial": median,
            "trials": trials,
            "substeps": config.substeps,
            "solver_iterations": config.solver_iterations,
            "flush_denormals": flushed,
        })
    );
    Ok(())
}

fn main() -> ExitCode {
    let result = match Args::parse().what {
        What::Sim {
            terrain,
            trials,
            substeps,
            solver_iterations,
            flush_denormals,
        } => sim(
            &terrain,
            trials,
            substeps,
            solver_iterations,
            flush_denormals,
        ),
        What::Ddp { terrain, repeats } => ddp(&terrain, repeats),
        What::Dynamics {
            terrain,
            train,
            test,
            window,
        } => dynamics(&terrain, train, test, window),
    };
    gps_biped::cli::finish(result)
}
