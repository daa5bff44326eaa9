//! Benchmarks that print their figures; the last line of standard output is JSON.
//!
//! `bench sim`: simulation speed on one thread, the biped walking under SIMBICON on a
//! fixed terrain (the whole 700-step trial is simulated even after a fall).

use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use clap::{Parser, Subcommand};
use gps_biped::biped::ACTION_DIM;
use gps_biped::gps::objective::{loss_and_gradient_by_chunks, loss_and_gradient_by_parts};
use gps_biped::gps::{ImportanceBatch, gps_objective};
use gps_biped::policy::{
    Activation, Architecture, InferencePolicy, Normalization, Policy, PolicyConfig, TrajectoryBatch,
};
use gps_biped::rollout::{RolloutConfig, run_trial};
use gps_biped::seeds;
use gps_biped::simbicon::{Gait, Simbicon};
use gps_biped::simulator::SimConfig;
use gps_biped::task::FEATURE_DIM;
use gps_biped::terrain;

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
    let gait = Gait::committed()?;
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
                    let offsets = problem.offsets(tr);
                    let end = tr
                        .outcome
                        .failure
                        .map_or(h, |f| f.1.min(h))
                        .saturating_sub(1);
                    (0..end)
                        .map(|t| {
                            let x = Vector::from_column_slice(&tr.states[t]);
                            let v = offsets[t].clone();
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
    let fit = |index| seeds::stream(seeds::DDP_SEED, seeds::Purpose::DdpDynamicsFit, index);
    let train_dev = deviations(&problem.noisy_rollouts(&law, train, fit(0))?);
    let test_dev = deviations(&problem.noisy_rollouts(&law, test, fit(1))?);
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
    let gait = Gait::committed()?;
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

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum ActivationArg {
    Softplus,
    Relu,
}

fn policy_config(arch: &str, activation: ActivationArg) -> Result<PolicyConfig> {
    let mut config = PolicyConfig::preset(arch)?;
    config.activation = match activation {
        ActivationArg::Softplus => Activation::Softplus,
        ActivationArg::Relu => Activation::Relu,
    };
    Ok(config)
}

/// Multiply-adds of one forward pass for one sample.
fn forward_macs(config: &PolicyConfig) -> usize {
    let (f, h, a) = (FEATURE_DIM, config.hidden, ACTION_DIM);
    match config.architecture {
        Architecture::Shallow => f * h + h * a,
        Architecture::Deep | Architecture::Recurrent => f * h + h * h + h * a,
    }
}

/// Synthetic samples shaped like GPS's: standardized inputs and actions, per-step log q
/// that drifts away from the policy (so the weights collapse as in real runs), rewards
/// of the biped's size.
#[allow(clippy::type_complexity)]
fn synthetic(
    n: usize,
    steps: usize,
    terrains: usize,
    device: &Device,
) -> Result<(TrajectoryBatch, ImportanceBatch)> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(7);
    let normal = rand_distr::StandardNormal;
    let mut x = vec![0f32; steps * n * FEATURE_DIM];
    let mut u = vec![0f32; steps * n * ACTION_DIM];
    for v in x.iter_mut().chain(u.iter_mut()) {
        *v = rng.sample::<f32, _>(normal);
    }
    let mut log_q: Vec<Vec<f64>> = Vec::with_capacity(n);
    let mut rewards: Vec<Vec<f64>> = Vec::with_capacity(n);
    for _ in 0..n {
        let mut acc = 0.0;
        let drift: f64 = rng.random_range(-12.0..-6.0);
        log_q.push(
            (0..steps)
                .map(|_| {
                    acc += drift + rng.sample::<f64, _>(normal);
                    acc
                })
                .collect::<Vec<_>>(),
        );
        rewards.push(
            (0..steps)
                .map(|_| -10.0 - rng.random::<f64>() * 5.0)
                .collect(),
        );
    }
    let per = n / terrains.max(1);
    let groups = (0..terrains)
        .map(|g| g * per..if g + 1 == terrains { n } else { (g + 1) * per })
        .collect();
    let batch = TrajectoryBatch {
        features: Tensor::from_data(TensorData::new(x, [steps, n, FEATURE_DIM]), device),
        actions: Tensor::from_data(TensorData::new(u, [steps, n, ACTION_DIM]), device),
        steps,
        count: n,
        mask: None,
    };
    let importance = ImportanceBatch::new(&log_q, &rewards, steps, groups, device)?;
    Ok((batch, importance))
}

#[allow(clippy::too_many_arguments)]
fn gps(
    arch: &str,
    activation: ActivationArg,
    n: usize,
    steps: usize,
    terrains: usize,
    backend: gps_biped::backend::Backend,
    repeats: usize,
    flush_denormals: bool,
    chunks: usize,
    by_terrain: bool,
) -> Result<()> {
    anyhow::ensure!(
        (1..=n).contains(&chunks),
        "--chunks must be between 1 and --trajectories"
    );
    anyhow::ensure!(
        repeats > 0 && n >= terrains && terrains > 0 && steps > 0,
        "bad sizes"
    );
    let flushed = flush_denormals && gps_biped::backend::flush_denormals_everywhere();
    let config = policy_config(arch, activation)?;
    let device = backend.autodiff_device()?;
    device.seed(0);
    let net = config.init_net(&device);
    let (batch, importance) = synthetic(n, steps, terrains, &device)?;
    let per_terrain: Vec<ImportanceBatch> = (0..importance.groups.len())
        .map(|g| importance.terrain(g))
        .collect();
    let (parts, terrain_parts) = if by_terrain {
        (Vec::new(), batch.split_groups(&importance.groups, chunks))
    } else {
        (batch.split(chunks), Vec::new())
    };
    let mut seconds = Vec::new();
    let mut phi = 0.0;
    for r in 0..=repeats {
        let start = Instant::now();
        let grads = if by_terrain {
            let (value, grads) = loss_and_gradient_by_parts(
                &net,
                &terrain_parts,
                |m, c| m.log_prob(c.features.clone(), c.actions.clone()),
                |g, log_pi| gps_objective(log_pi, &per_terrain[g], 1e-2).phi,
            );
            phi = value;
            grads
        } else if chunks == 1 {
            let whole = &parts[0];
            let objective = gps_objective(
                net.log_prob(whole.features.clone(), whole.actions.clone()),
                &importance,
                1e-2,
            );
            phi = objective.phi.clone().into_scalar::<f64>();
            GradientsParams::from_grads(objective.phi.backward(), &net)
        } else {
            let (value, grads) = loss_and_gradient_by_chunks(
                &net,
                &parts,
                |m, c| m.log_prob(c.features.clone(), c.actions.clone()),
                |log_pi| gps_objective(log_pi, &importance, 1e-2).phi,
            );
            phi = value;
            grads
        };
        let norm: f64 = grads
            .get::<1>(net.log_std.id)
            .map(|g| g.abs().sum().into_scalar::<f64>())
            .unwrap_or(f64::NAN);
        anyhow::ensure!(norm.is_finite(), "non-finite gradient");
        if r > 0 {
            seconds.push(start.elapsed().as_secs_f64());
        }
    }
    seconds.sort_by(f64::total_cmp);
    let median = seconds[seconds.len() / 2];
    let samples = n * steps;
    // Backward costs about twice the forward pass.
    let gflops = 3.0 * 2.0 * forward_macs(&config) as f64 * samples as f64 / median / 1e9;
    println!(
        "{arch} ({}): Φ + gradient over {samples} samples in {median:.3} s on {} ({gflops:.1} GFLOP/s, Φ = {phi:.1}, {} threads)",
        config.weights_and_biases(),
        backend.name(),
        rayon::current_num_threads()
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "gps",
            "arch": arch,
            "activation": format!("{activation:?}").to_lowercase(),
            "parameters": net.parameters(),
            "weights_and_biases": net.weights_and_biases(),
            "device": backend.name(),
            "samples": samples,
            "trajectories": n,
            "steps": steps,
            "seconds": median,
            "all_seconds": seconds,
            "gflops": gflops,
            "threads": rayon::current_num_threads(),
            "flush_denormals": flushed,
            "chunks": chunks,
            "by_terrain": by_terrain,
        })
    );
    Ok(())
}

fn fit(
    arch: &str,
    activation: ActivationArg,
    size: usize,
    steps: usize,
    backend: gps_biped::backend::Backend,
    chunks: usize,
) -> Result<()> {
    use gps_biped::gps::optimizer::{Method, OptimizerConfig, minimize_stochastic};
    anyhow::ensure!(
        size > 0 && steps > 0 && (1..=size).contains(&chunks),
        "--minibatch-steps and --steps must be positive, --chunks between 1 and --minibatch-steps"
    );
    let config = policy_config(arch, activation)?;
    anyhow::ensure!(
        config.architecture != Architecture::Recurrent,
        "minibatches of time steps are for feed-forward nets"
    );
    let device = backend.autodiff_device()?;
    device.seed(0);
    let net = config.init_net(&device);
    // 800 guiding samples × 700 steps, as one-step trajectories.
    let (batch, _) = synthetic(560_000, 1, 1, &device)?;
    let optimizer = OptimizerConfig {
        method: Method::Adam,
        iterations: steps,
        learning_rate: 1e-3,
        ..OptimizerConfig::default()
    };
    use rand::SeedableRng;
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(3);
    let start = Instant::now();
    minimize_stochastic(&optimizer, net, |m, _| {
        let mini = batch.random_columns(&mut rng, size);
        loss_and_gradient_by_chunks(
            m,
            &mini.split(chunks),
            |m, c| m.log_prob(c.features.clone(), c.actions.clone()),
            gps_biped::gps::supervised_loss,
        )
    })?;
    let seconds = start.elapsed().as_secs_f64() / steps as f64;
    println!(
        "{arch}: one Adam step on {size} time steps in {:.2} ms on {}",
        seconds * 1e3,
        backend.name()
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "fit",
            "arch": arch,
            "activation": format!("{activation:?}").to_lowercase(),
            "device": backend.name(),
            "minibatch_steps": size,
            "steps": steps,
            "chunks": chunks,
            "seconds_per_step": seconds,
            "threads": rayon::current_num_threads(),
        })
    );
    Ok(())
}

fn policy(arch: &str, calls: usize, backend: gps_biped::backend::Backend) -> Result<()> {
    anyhow::ensure!(calls > 0, "--calls must be at least 1");
    let config = PolicyConfig::preset(arch)?;
    let device = backend.device()?;
    let policy = Policy::new(config, Normalization::identity(), &device);
    let inference = InferencePolicy::new(&policy);
    let features: Vec<[f64; FEATURE_DIM]> = (0..calls)
        .map(|k| std::array::from_fn(|i| ((k * 31 + i * 7) % 13) as f64 / 6.5 - 1.0))
        .collect();
    let mut state = inference.initial_state();
    let start = Instant::now();
    let mut checksum = 0.0;
    for f in &features {
        checksum += inference.mean(f, &mut state)[0];
    }
    let nalgebra_rate = calls as f64 / start.elapsed().as_secs_f64();
    let burn_calls = (calls / 10).max(1);
    let start = Instant::now();
    for f in features.iter().take(burn_calls) {
        let x: Vec<f32> = f.iter().map(|&v| v as f32).collect();
        let x = Tensor::<3>::from_data(TensorData::new(x, [1, 1, FEATURE_DIM]), &device);
        let y = policy.net.forward(x).into_data();
        checksum += f64::from(y.as_slice::<f32>().map(|s| s[0]).unwrap_or(0.0));
    }
    let burn_rate = burn_calls as f64 / start.elapsed().as_secs_f64();
    println!(
        "{arch}: {nalgebra_rate:.0} evaluations/s with nalgebra, {burn_rate:.0}/s with Burn ({}) one state at a time (checksum {checksum:.3})",
        backend.name()
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "policy",
            "arch": arch,
            "nalgebra_evaluations_per_second": nalgebra_rate,
            "burn_evaluations_per_second": burn_rate,
            "device": backend.name(),
            "note": "the recurrent nets' Burn figure is a single step, not an unrolled sequence",
        })
    );
    Ok(())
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
        } => sim(
            &terrain,
            trials,
            substeps,
            solver_iterations,
            flush_denormals,
        ),
        What::Ddp { terrain, repeats } => ddp(&terrain, repeats),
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
        } => gps(
            &arch,
            activation,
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
        } => fit(&arch, activation, minibatch_steps, steps, device, chunks),
        What::Policy {
            arch,
            calls,
            device,
        } => policy(&arch, calls, device),
        What::Dynamics {
            terrain,
            train,
            test,
            window,
        } => dynamics(&terrain, train, test, window),
    };
    gps_biped::cli::finish(result)
}
