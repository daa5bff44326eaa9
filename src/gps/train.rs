//! The GPS loop (Algorithm 1 of GPS 2013) end to end: DDP guiding distributions per
//! training terrain, guiding samples, supervised initialization, then K iterations of
//! optimizing Φ, on-policy sampling, and accepting or rejecting the new policy by the
//! estimated return. Logs to TensorBoard and JSON lines, checkpoints every iteration,
//! and resumes from the last complete one.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::TrainConfig;
use super::objective::loss_and_gradient_by_chunks;
use super::objective::{ImportanceBatch, gps_objective, masked_supervised_loss, supervised_loss};
use super::optimizer::{OptimizeReport, OptimizerConfig, minimize_stochastic, minimize_with};
use super::samples::SampleSet;
use crate::ddp::biped::{cached_distribution, guiding_samples};
use crate::ddp::cache;
use crate::evaluation::{self, Report, trial_seed};
use crate::policy::{
    InferencePolicy, Normalization, Policy, PolicyController, PolicyNet, TrajectoryBatch,
};
use crate::rollout::{RolloutConfig, Trajectory, run_trial};
use crate::simbicon::Gait;
use crate::simulator::SimConfig;
use crate::terrain::{self, Terrain};

/// Base seed of the evaluation trials, shared with `eval` and `demo` so their numbers
/// are comparable.
pub const EVAL_SEED: u64 = 0;

/// Options that are not part of the experiment.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Continue from the last complete iteration in `models/<name>/`.
    pub resume: bool,
    /// Where DDP distributions are cached (default `runs/cache/ddp`).
    pub cache_dir: Option<PathBuf>,
}

/// What `train` reports at the end.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub run: String,
    pub architecture: String,
    pub train_terrains: usize,
    pub iterations: usize,
    pub train_success: f64,
    pub test_success: f64,
    /// The estimated returns per training terrain of the supervised initialization and
    /// of the returned policy, both on the final sample set.
    pub initial_estimate: f64,
    pub final_estimate: f64,
    pub best_iteration: usize,
    pub seconds: f64,
    pub checkpoint: PathBuf,
    pub logdir: PathBuf,
    pub train_report: Report,
    pub test_report: Report,
}

/// One iteration's numbers, as logged.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct IterationLog {
    pub iteration: usize,
    pub phi: f64,
    /// Estimated return of the new policy per training terrain (Φ without regularizer).
    pub estimated_return: f64,
    /// The same for the best policy before this iteration, on the same samples.
    pub best_estimated_return: f64,
    pub wr: f64,
    pub accepted: bool,
    pub samples: usize,
    pub on_policy_success: f64,
    pub train_success: f64,
    pub test_success: f64,
    pub optimizer_evaluations: usize,
    pub optimize_seconds: f64,
    pub sample_seconds: f64,
    pub eval_seconds: f64,
}

/// What survives between iterations (`models/<name>/state.json`): with the checkpoints
/// and the fixed seeds it rebuilds the whole sample set on resume.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunState {
    config: TrainConfig,
    completed: usize,
    wr: f64,
    best_iteration: usize,
    supervised_loss: f64,
    initial_estimate: f64,
    history: Vec<IterationLog>,
    /// Every policy sampled so far, in order: its checkpoint and the seed of its samples.
    sampled: Vec<SampledPolicy>,
    seconds: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SampledPolicy {
    checkpoint: String,
    seed: u64,
}

fn bar(len: u64, message: &str) -> ProgressBar {
    let pb = if std::io::stdout().is_terminal() {
        ProgressBar::new(len)
    } else {
        ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden())
    };
    pb.set_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:30}] {pos}/{len} {elapsed_precise} ({per_sec}, eta {eta})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb.set_message(message.to_string());
    pb
}

/// TensorBoard event file plus a plain JSON-lines record of the same numbers.
struct Logger {
    tb: tensorboard_rs::summary_writer::SummaryWriter,
    jsonl: PathBuf,
}

impl Logger {
    fn new(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the log directory {}", dir.display()))?;
        Ok(Self {
            tb: tensorboard_rs::summary_writer::SummaryWriter::new(dir),
            jsonl: dir.join("metrics.jsonl"),
        })
    }

    fn scalars(&mut self, step: usize, values: &[(&str, f64)]) -> Result<()> {
        for (tag, v) in values {
            self.tb.add_scalar(tag, *v as f32, step);
        }
        self.tb.flush();
        let mut record = serde_json::Map::new();
        record.insert("step".into(), step.into());
        for (tag, v) in values {
            record.insert((*tag).into(), serde_json::json!(v));
        }
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.jsonl)
            .with_context(|| format!("cannot write {}", self.jsonl.display()))?;
        writeln!(f, "{}", serde_json::Value::Object(record))?;
        Ok(())
    }
}

/// Everything fixed for a run.
struct Setup {
    config: TrainConfig,
    device: Device,
    eval_device: Device,
    sim: SimConfig,
    rollout: RolloutConfig,
    gait: Gait,
    train: Vec<Arc<Terrain>>,
    test: Vec<Arc<Terrain>>,
    model_dir: PathBuf,
    log_dir: PathBuf,
    cache_dir: PathBuf,
}

impl Setup {
    fn checkpoint(&self, name: &str) -> PathBuf {
        self.model_dir.join(format!("{name}.bpk"))
    }

    fn state_path(&self) -> PathBuf {
        self.model_dir.join("state.json")
    }

    fn guiding_seed(&self) -> u64 {
        self.config.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 0x6775_6964
    }

    fn policy_seed(&self, iteration: usize) -> u64 {
        self.config.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (0x7071_0000 + iteration as u64)
    }
}

/// Runs GPS as `config` says and evaluates the result on the training and test
/// terrains.
pub fn train(config: TrainConfig, options: &TrainOptions) -> Result<Summary> {
    let start = Instant::now();
    let setup = prepare(config, options)?;
    if setup.config.flush_denormals {
        crate::backend::flush_denormals_everywhere();
    }
    let state_path = setup.state_path();
    let resumed: Option<RunState> = if options.resume {
        let text = std::fs::read_to_string(&state_path).with_context(|| {
            format!(
                "--resume: cannot read {} (no run to resume)",
                state_path.display()
            )
        })?;
        let state: RunState = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a run state", state_path.display()))?;
        ensure!(
            state.config.name == setup.config.name
                && state.config.policy == setup.config.policy
                && state.config.train_terrains == setup.config.train_terrains
                && state.config.gps.guiding_samples == setup.config.gps.guiding_samples
                && state.config.gps.on_policy_samples == setup.config.gps.on_policy_samples
                && state.config.seed == setup.config.seed
                && state.config.steps == setup.config.steps,
            "--resume: the run in {} was made with a different config (network, terrains, samples, steps or seed)",
            setup.model_dir.display()
        );
        Some(state)
    } else {
        if state_path.exists() {
            bail!(
                "{} already holds a run; pass --resume to continue it, or choose another --out or name",
                setup.model_dir.display()
            );
        }
        None
    };
    let mut logger = Logger::new(&setup.log_dir)?;
    std::fs::create_dir_all(&setup.model_dir)
        .with_context(|| format!("cannot create {}", setup.model_dir.display()))?;

    // 1–2. DDP distributions and guiding samples.
    let t0 = Instant::now();
    let guiding = guiding_set(&setup)?;
    let ddp_seconds = t0.elapsed().as_secs_f64();
    let mut set = SampleSet::new(guiding, setup.config.steps);
    let guiding_success = fraction(set.terrains.iter().flat_map(|t| &t.samples));
    println!(
        "{} guiding samples on {} terrains ({:.0}% walk) in {:.1} s",
        set.len(),
        set.terrains.len(),
        100.0 * guiding_success,
        ddp_seconds
    );

    // 3. Supervised initialization (or the state of the interrupted run).
    let mut state;
    let mut best: Policy;
    match resumed {
        Some(s) => {
            state = s;
            best = Policy::load(&setup.checkpoint("init"), &setup.device)?;
            replay(&setup, &mut set, &state)?;
            best.net = Policy::load_weights(best.net, &setup.checkpoint("best"))?;
            println!(
                "resumed {} after iteration {} (w_r {:.3e}, best from iteration {})",
                setup.config.name, state.completed, state.wr, state.best_iteration
            );
        }
        None => {
            let t0 = Instant::now();
            let normalization = Normalization::fit(&init_samples(&setup, &set))?;
            let policy = Policy::new(setup.config.policy, normalization, &setup.device);
            let (mut policy, mut report) = supervised_init(&setup, policy, &set)?;
            if setup.config.dagger.rounds > 0 {
                let first = report.initial_loss;
                (policy, report) = dagger(&setup, policy, &set)?;
                report.initial_loss = first;
            }
            if let Some(std) = setup.config.gps.policy_std {
                policy.set_torque_std(std, &setup.device);
            }
            let init_seconds = t0.elapsed().as_secs_f64();
            policy.save(&setup.checkpoint("init"))?;
            policy.save_weights(&setup.checkpoint("best"))?;
            let initial_estimate = estimate(&policy, &set, &setup.eval_device)?;
            let (train_eval, test_eval) = evaluate_both(&setup, &policy)?;
            println!(
                "supervised initialization: loss {:.3} → {:.3} ({} evaluations, {:.1} s); estimated return {:.1}; success train {:.2} test {:.2}",
                report.initial_loss,
                report.final_loss,
                report.evaluations,
                init_seconds,
                initial_estimate,
                train_eval.success_rate,
                test_eval.success_rate
            );
            logger.scalars(
                0,
                &[
                    ("init/supervised_loss", report.final_loss),
                    ("gps/estimated_return", initial_estimate),
                    ("gps/samples", set.len() as f64),
                    ("gps/wr", setup.config.gps.wr_initial),
                    ("eval/train_success", train_eval.success_rate),
                    ("eval/test_success", test_eval.success_rate),
                    ("eval/guiding_success", guiding_success),
                    ("time/ddp_seconds", ddp_seconds),
                    ("time/init_seconds", init_seconds),
                ],
            )?;
            state = RunState {
                config: setup.config.clone(),
                completed: 0,
                wr: setup.config.gps.wr_initial,
                best_iteration: 0,
                supervised_loss: report.final_loss,
                initial_estimate,
                history: Vec::new(),
                sampled: Vec::new(),
                seconds: start.elapsed().as_secs_f64(),
            };
            save_state(&setup, &state)?;
            best = policy;
        }
    }
    let seconds_before = state.seconds - start.elapsed().as_secs_f64();

    // 4. GPS iterations.
    let gps = setup.config.gps;
    if gps.sample_initial && state.sampled.is_empty() && state.completed < gps.iterations {
        add_samples(
            &setup,
            &mut set,
            &mut state,
            &best,
            "init",
            setup.policy_seed(0),
        )?;
        save_state(&setup, &state)?;
    }
    for k in state.completed + 1..=gps.iterations {
        let t0 = Instant::now();
        let selection = working_set(&setup, &set, k);
        let (phi, candidate, report) = optimize_phi(&setup, &best, &set, &selection, state.wr)?;
        let optimize_seconds = t0.elapsed().as_secs_f64();

        let t0 = Instant::now();
        let name = format!("iter-{k:03}");
        candidate.save_weights(&setup.checkpoint(&name))?;
        let seed = setup.policy_seed(k);
        let fresh = add_samples(&setup, &mut set, &mut state, &candidate, &name, seed)?;
        let on_policy_success = fraction(fresh.iter());
        let mut sample_seconds = t0.elapsed().as_secs_f64();

        // Compare by the estimate without the regularizer, on every sample.
        let new_estimate = estimate(&candidate, &set, &setup.eval_device)?;
        let best_estimate = estimate(&best, &set, &setup.eval_device)?;
        let accepted = new_estimate > best_estimate;
        if accepted {
            best = candidate;
            state.best_iteration = k;
            state.wr = (state.wr * gps.wr_decrease).max(gps.wr_min);
        } else {
            state.wr = (state.wr * gps.wr_increase).min(gps.wr_max);
            if gps.resample_best {
                // θ* is judged by its own samples too, not only by off-policy ones.
                let t0 = Instant::now();
                let name = checkpoint_name(state.best_iteration);
                add_samples(
                    &setup,
                    &mut set,
                    &mut state,
                    &best,
                    &name,
                    setup.policy_seed(k) ^ 0xbe57,
                )?;
                sample_seconds += t0.elapsed().as_secs_f64();
            }
        }
        let t0 = Instant::now();
        let (train_eval, test_eval) = evaluate_both(&setup, &best)?;
        let eval_seconds = t0.elapsed().as_secs_f64();
        let log = IterationLog {
            iteration: k,
            phi,
            estimated_return: new_estimate,
            best_estimated_return: best_estimate,
            wr: state.wr,
            accepted,
            samples: set.len(),
            on_policy_success,
            train_success: train_eval.success_rate,
            test_success: test_eval.success_rate,
            optimizer_evaluations: report.evaluations,
            optimize_seconds,
            sample_seconds,
            eval_seconds,
        };
        println!(
            "iteration {k:>3}: Φ {:>12.1} → {:>12.1} ({} evaluations)  estimate {:>9.1} vs best {:>9.1} → {}  w_r {:.2e}  samples {}  on-policy walk {:.2}  success train {:.2} test {:.2}  ({:.0} s optimize, {:.0} s sample)",
            -report.initial_loss * (set.steps * set.terrains.len()) as f64,
            log.phi,
            report.evaluations,
            new_estimate,
            best_estimate,
            if accepted { "accepted" } else { "rejected" },
            state.wr,
            set.len(),
            on_policy_success,
            log.train_success,
            log.test_success,
            optimize_seconds,
            sample_seconds
        );
        logger.scalars(
            k,
            &[
                ("gps/phi", log.phi),
                ("gps/estimated_return", log.estimated_return),
                ("gps/best_estimated_return", log.best_estimated_return),
                ("gps/wr", log.wr),
                ("gps/accepted", f64::from(u8::from(accepted))),
                ("gps/samples", log.samples as f64),
                ("gps/on_policy_success", on_policy_success),
                ("eval/train_success", log.train_success),
                ("eval/test_success", log.test_success),
                ("init/supervised_loss", state.supervised_loss),
                ("time/optimize_seconds", optimize_seconds),
                ("time/sample_seconds", sample_seconds),
                ("time/eval_seconds", eval_seconds),
            ],
        )?;
        // Checkpoint: the best weights, then the state that points at them.
        best.save_weights(&setup.checkpoint("best"))?;
        state.completed = k;
        state.history.push(log);
        state.seconds = seconds_before + start.elapsed().as_secs_f64();
        save_state(&setup, &state)?;
    }

    // 5. The best policy, evaluated as the paper does.
    let (train_report, test_report) = evaluate_both(&setup, &best)?;
    // Both on the final sample set, so the two numbers are comparable.
    let final_estimate = estimate(&best, &set, &setup.eval_device)?;
    let init = Policy::load(&setup.checkpoint("init"), &setup.eval_device)?;
    let initial_estimate = estimate(&init, &set, &setup.eval_device)?;
    Ok(Summary {
        run: setup.config.name.clone(),
        architecture: architecture_name(&setup.config),
        train_terrains: setup.train.len(),
        iterations: state.completed,
        train_success: train_report.success_rate,
        test_success: test_report.success_rate,
        initial_estimate,
        final_estimate,
        best_iteration: state.best_iteration,
        seconds: seconds_before + start.elapsed().as_secs_f64(),
        checkpoint: setup.checkpoint("best"),
        logdir: setup.log_dir.clone(),
        train_report,
        test_report,
    })
}

/// `deep50-softplus` and the like.
pub fn architecture_name(config: &TrainConfig) -> String {
    let p = &config.policy;
    format!(
        "{}{}-{}",
        serde_json::to_value(p.architecture)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default(),
        p.hidden,
        serde_json::to_value(p.activation)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default()
    )
}

fn prepare(config: TrainConfig, options: &TrainOptions) -> Result<Setup> {
    config.validate()?;
    let device = config.device.autodiff_device()?;
    let eval_device = config.device.device()?;
    // Network initialization draws from the device's generator.
    device.seed(config.seed);
    eval_device.seed(config.seed);
    let sim = SimConfig {
        motor_noise: config.motor_noise,
        ..SimConfig::default()
    };
    let rollout = RolloutConfig {
        steps: config.steps,
        ..RolloutConfig::default()
    };
    let gait = Gait::load(&Gait::default_path())?;
    let load = |names: &[String]| -> Result<Vec<Arc<Terrain>>> {
        names
            .iter()
            .map(|n| terrain::resolve(n).map(Arc::new))
            .collect()
    };
    let train = load(&config.train_terrains.names()?)?;
    let test = load(&config.test_terrains)?;
    let model_dir = config.models_dir.join(&config.name);
    let log_dir = config.runs_dir.join(&config.name);
    Ok(Setup {
        device,
        eval_device,
        sim,
        rollout,
        gait,
        train,
        test,
        model_dir,
        log_dir,
        cache_dir: options.cache_dir.clone().unwrap_or_else(cache::default_dir),
        config,
    })
}

fn save_state(setup: &Setup, state: &RunState) -> Result<()> {
    crate::io::write_atomic(
        &setup.state_path(),
        serde_json::to_string_pretty(state)?.as_bytes(),
    )
}

fn fraction<'a>(samples: impl Iterator<Item = &'a Trajectory>) -> f64 {
    let (mut ok, mut n) = (0usize, 0usize);
    for s in samples {
        n += 1;
        ok += usize::from(s.outcome.success);
    }
    if n == 0 { 0.0 } else { ok as f64 / n as f64 }
}

/// DDP (from the cache when present) and its guiding samples on every training terrain.
fn guiding_set(setup: &Setup) -> Result<Vec<super::samples::Guiding>> {
    let pb = bar(setup.train.len() as u64, "DDP");
    let mut out = Vec::new();
    for terrain in &setup.train {
        pb.set_message(format!("DDP {}", terrain.name));
        let (dist, _, cached) = cached_distribution(
            terrain,
            setup.gait,
            setup.sim,
            &setup.rollout,
            &setup.config.ddp,
            &setup.cache_dir,
            |_| {},
        )?;
        if !cached {
            pb.println(format!("DDP on {} computed and cached", terrain.name));
        }
        let samples = guiding_samples(
            &dist,
            terrain,
            &setup.sim,
            &setup.rollout,
            setup.config.gps.guiding_samples,
            setup.guiding_seed(),
        )
        .with_context(|| format!("guiding samples on {}", terrain.name))?;
        out.push((terrain.clone(), dist, samples));
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(out)
}

/// `log π(u | x)` in torque units for a batch, through any network (the closure form
/// the optimizers need).
fn log_prob(net: &PolicyNet, norm: &Normalization, batch: &TrajectoryBatch) -> Tensor<2> {
    net.log_prob(batch.features.clone(), batch.actions.clone())
        .add_scalar(norm.log_jacobian())
}

/// Adam or SGD on `size` random columns of `batch` per step: time steps of a
/// [`TrajectoryBatch::steps_of`] batch (feed-forward nets) or whole trajectories
/// (recurrent nets need them); padded steps (the batch's mask) count for nothing. The
/// report's final loss is on every real step.
#[allow(clippy::too_many_arguments)]
fn fit_minibatches(
    setup: &Setup,
    net: PolicyNet,
    norm: &Normalization,
    batch: &TrajectoryBatch,
    size: usize,
    config: &OptimizerConfig,
    seed: u64,
    pb: &ProgressBar,
) -> Result<(PolicyNet, OptimizeReport)> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x1417);
    let size = size.min(batch.count);
    let (net, mut report) = minimize_stochastic(config, net, |m, _| {
        pb.inc(1);
        let chosen: Vec<i64> = rand::seq::index::sample(&mut rng, batch.count, size)
            .into_iter()
            .map(|i| i as i64)
            .collect();
        let index = Tensor::<1, burn::tensor::Int>::from_data(
            burn::tensor::TensorData::new(chosen, [size]),
            &setup.device,
        );
        let mini = batch.columns(index);
        masked_supervised_loss(log_prob(m, norm, &mini), mini.mask.as_ref())
    })?;
    report.final_loss = masked_supervised_loss(log_prob(&net, norm, batch), batch.mask.as_ref())
        .into_scalar::<f64>();
    Ok((net, report))
}

/// DAgger rounds after the first fit (`[dagger]`): the network's own trials, relabeled
/// by SIMBICON, join the guiding samples that walked, and the network is refitted.
fn dagger(setup: &Setup, mut policy: Policy, set: &SampleSet) -> Result<(Policy, OptimizeReport)> {
    let settings = &setup.config.dagger;
    let mut corrections: Vec<Trajectory> = Vec::new();
    let mut last = None;
    let rollout = RolloutConfig {
        stop_at_failure: true,
        ..setup.rollout
    };
    let seed_of = |round: usize| {
        setup.config.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (0xda99e5 + round as u64)
    };
    let run = |policy: &Policy, seed: u64| {
        let inference = InferencePolicy::new(&snapshot(policy, &setup.eval_device));
        super::dagger::corrections(
            &inference,
            &setup.train,
            setup.gait,
            &setup.sim,
            &rollout,
            settings.trials,
            seed,
        )
    };
    // (how often the network's trials walked, the round that fitted it, the network)
    let mut best: Option<(f64, usize, PolicyNet)> = None;
    for round in 1..=settings.rounds {
        let seed = seed_of(round);
        let (new, walked) = run(&policy, seed);
        if settings.keep_best && best.as_ref().is_none_or(|b| walked > b.0) {
            best = Some((walked, round - 1, policy.net.clone()));
        }
        corrections.extend(new);
        let mut data = init_samples(setup, set);
        data.extend(corrections.iter());
        let pb = bar(settings.optimizer.iterations as u64, "dagger");
        let (norm, optimizer) = (&policy.normalization, &settings.optimizer);
        let (batch, size) = if optimizer.minibatch_steps > 0 {
            let steps = TrajectoryBatch::steps_of(&data, norm, &setup.device)?;
            (steps, optimizer.minibatch_steps)
        } else {
            let batch = TrajectoryBatch::padded(&data, set.steps, norm, &setup.device)?;
            (batch, optimizer.minibatch)
        };
        let fitted = fit_minibatches(setup, policy.net, norm, &batch, size, optimizer, seed, &pb);
        let (net, report) = fitted.with_context(|| format!("DAgger round {round}"))?;
        pb.finish_and_clear();
        policy.net = net;
        println!(
            "DAgger round {round}: the network walked {:.0}% of its {} trials before this refit; {} corrected steps in all; loss {:.3}",
            100.0 * walked,
            settings.trials * setup.train.len(),
            corrections.iter().map(|t| t.len()).sum::<usize>(),
            report.final_loss
        );
        last = Some(report);
    }
    if settings.keep_best {
        let (_, walked) = run(&policy, seed_of(settings.rounds + 1));
        let (rate, round, net) = best.expect("called with at least one round");
        if rate > walked {
            println!(
                "DAgger keeps the network fitted in round {round} (its trials walked {:.0}%, the last one's {:.0}%)",
                100.0 * rate,
                100.0 * walked
            );
            policy.net = net;
        } else {
            println!(
                "DAgger keeps the last network (its trials walked {:.0}%)",
                100.0 * walked
            );
        }
    }
    Ok((policy, last.expect("called with at least one round")))
}

/// The samples the supervised initialization imitates, and its normalization is fitted
/// to: the guiding samples, those that walked only if the config says so.
fn init_samples<'a>(setup: &Setup, set: &'a SampleSet) -> Vec<&'a Trajectory> {
    let all: Vec<&Trajectory> = set.terrains.iter().flat_map(|t| t.samples.iter()).collect();
    let walked: Vec<&Trajectory> = all.iter().copied().filter(|t| t.outcome.success).collect();
    if setup.config.gps.init_successful_only && !walked.is_empty() {
        walked
    } else {
        all
    }
}

/// Maximum likelihood of the guiding samples' actions.
fn supervised_init(
    setup: &Setup,
    mut policy: Policy,
    set: &SampleSet,
) -> Result<(Policy, OptimizeReport)> {
    let samples = init_samples(setup, set);
    let pb = bar(setup.config.init_optimizer.iterations as u64, "supervised");
    let norm = policy.normalization.clone();
    let config = &setup.config.init_optimizer;
    let seed = setup.config.seed;
    let (net, report) = if config.minibatch_steps > 0 {
        let steps = TrajectoryBatch::steps_of(&samples, &norm, &setup.device)?;
        let size = config.minibatch_steps;
        fit_minibatches(setup, policy.net, &norm, &steps, size, config, seed, &pb)
            .context("supervised initialization")?
    } else {
        let batch = TrajectoryBatch::new(&samples, set.steps, &norm, &setup.device)?;
        if config.minibatch > 0 {
            let size = config.minibatch;
            fit_minibatches(setup, policy.net, &norm, &batch, size, config, seed, &pb)
                .context("supervised initialization")?
        } else {
            let chunks = batch.split(rayon::current_num_threads());
            minimize_with(config, policy.net, |m| {
                pb.inc(1);
                loss_and_gradient_by_chunks(
                    m,
                    &chunks,
                    |m, c| log_prob(m, &norm, c),
                    supervised_loss,
                )
            })
            .context("supervised initialization")?
        }
    };
    pb.finish_and_clear();
    policy.net = net;
    Ok((policy, report))
}

/// The samples of each terrain in the working set S_k.
fn working_set(setup: &Setup, set: &SampleSet, iteration: usize) -> Vec<Vec<usize>> {
    let size = setup.config.gps.working_set;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(setup.policy_seed(iteration) ^ 0x5e7);
    set.terrains
        .iter()
        .map(|t| {
            let n = t.samples.len();
            if size == 0 || size >= n {
                (0..n).collect()
            } else {
                let mut chosen = rand::seq::index::sample(&mut rng, n, size).into_vec();
                chosen.sort_unstable();
                chosen
            }
        })
        .collect()
}

/// θ_k = argmax Φ from θ*, returning Φ(θ_k) too.
fn optimize_phi(
    setup: &Setup,
    start: &Policy,
    set: &SampleSet,
    selection: &[Vec<usize>],
    wr: f64,
) -> Result<(f64, Policy, OptimizeReport)> {
    let (batch, importance): (TrajectoryBatch, ImportanceBatch) =
        set.batch(selection, start, &setup.device)?;
    let norm = start.normalization.clone();
    // The policy's noise stays where the supervised fit put it: with a learned noise,
    // Φ is unbounded (log Z_t grows without limit as σ → 0 around any one sample the
    // network can match).
    let fixed_log_std: Vec<f64> = start
        .net
        .log_std
        .val()
        .into_data()
        .convert::<f64>()
        .try_to_vec::<f64>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    // Minimize −Φ per step and terrain, so that a gradient-descent step size means
    // the same at every scale (LBFGS does not care).
    let scale = (set.steps * importance.groups.len()) as f64;
    let pb = bar(setup.config.optimizer.iterations as u64, "optimize Φ");
    let chunks = batch.split(rayon::current_num_threads());
    let jacobian = norm.log_jacobian();
    let (net, report) = minimize_with(&setup.config.optimizer, start.net.clone(), |m| {
        pb.inc(1);
        loss_and_gradient_by_chunks(
            m,
            &chunks,
            |m, c| {
                m.log_prob_with(c.features.clone(), c.actions.clone(), Some(&fixed_log_std))
                    .add_scalar(jacobian)
            },
            |log_pi| {
                gps_objective(log_pi, &importance, wr)
                    .phi
                    .neg()
                    .div_scalar(scale)
            },
        )
    })
    .context("optimizing the GPS objective")?;
    pb.finish_and_clear();
    let candidate = Policy {
        net,
        ..start.clone()
    };
    Ok((-report.final_loss * scale, candidate, report))
}

/// A copy of the policy without autodiff, on the evaluation device.
fn snapshot(policy: &Policy, device: &Device) -> Policy {
    Policy {
        net: policy.net.valid().to_device(device),
        ..policy.clone()
    }
}

/// The estimated return per training terrain (Φ without regularizer, all samples).
fn estimate(policy: &Policy, set: &SampleSet, device: &Device) -> Result<f64> {
    let plain = snapshot(policy, device);
    let (batch, importance) = set.batch(&set.everything(), &plain, device)?;
    let value = gps_objective(
        log_prob(&plain.net, &plain.normalization, &batch),
        &importance,
        0.0,
    )
    .estimate
    .into_scalar::<f64>();
    ensure!(
        value.is_finite(),
        "the GPS objective is not finite ({value}); the run stops here, its checkpoints are intact"
    );
    Ok(value / set.terrains.len() as f64)
}

/// On-policy samples of iteration `k`, `on_policy_samples` per training terrain (a
/// sample whose simulation blows up is left out, with a warning).
fn draw_policy_samples(setup: &Setup, policy: &Policy, base: u64) -> Result<Vec<Vec<Trajectory>>> {
    let inference = InferencePolicy::new(&snapshot(policy, &setup.eval_device));
    let count = setup.config.gps.on_policy_samples;
    let pb = bar((setup.train.len() * count) as u64, "sampling");
    let out = setup
        .train
        .iter()
        .map(|terrain| {
            let runs: Vec<Result<Trajectory>> = (0..count)
                .into_par_iter()
                .map(|j| {
                    let seed = trial_seed(base, &terrain.name, j);
                    let mut controller =
                        PolicyController::new(&inference, true, seed ^ 0x5eed_5eed);
                    let r = run_trial(terrain, &setup.sim, &mut controller, &setup.rollout, seed);
                    pb.inc(1);
                    r
                })
                .collect();
            let mut kept = Vec::new();
            for r in runs {
                match r {
                    Ok(t) => kept.push(t),
                    Err(e) => {
                        pb.println(format!("warning: an on-policy sample was dropped: {e:#}"))
                    }
                }
            }
            kept
        })
        .collect();
    pb.finish_and_clear();
    Ok(out)
}

/// The checkpoint that holds the best policy of iteration `k` (0: the initialization).
fn checkpoint_name(k: usize) -> String {
    if k == 0 {
        "init".to_string()
    } else {
        format!("iter-{k:03}")
    }
}

/// Draws on-policy samples of `policy` (saved as `checkpoint`) on every training
/// terrain, adds it to the mixture and records it in the state; returns the samples'
/// outcomes.
fn add_samples(
    setup: &Setup,
    set: &mut SampleSet,
    state: &mut RunState,
    policy: &Policy,
    checkpoint: &str,
    seed: u64,
) -> Result<Vec<Trajectory>> {
    let fresh = draw_policy_samples(setup, policy, seed)?;
    let summary: Vec<Trajectory> = fresh
        .iter()
        .flatten()
        .map(|t| Trajectory {
            states: Vec::new(),
            features: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            foot_contacts: Vec::new(),
            ..t.clone()
        })
        .collect();
    set.add_policy(
        snapshot(policy, &setup.eval_device),
        fresh,
        &setup.eval_device,
    )?;
    state.sampled.push(SampledPolicy {
        checkpoint: checkpoint.to_string(),
        seed,
    });
    Ok(summary)
}

/// Rebuilds the sample set of an interrupted run from its checkpoints and seeds.
fn replay(setup: &Setup, set: &mut SampleSet, state: &RunState) -> Result<()> {
    let init = Policy::load(&setup.checkpoint("init"), &setup.device)?;
    for source in &state.sampled {
        let mut policy = init.clone();
        policy.net = Policy::load_weights(policy.net, &setup.checkpoint(&source.checkpoint))?;
        let fresh = draw_policy_samples(setup, &policy, source.seed)?;
        set.add_policy(
            snapshot(&policy, &setup.eval_device),
            fresh,
            &setup.eval_device,
        )?;
    }
    Ok(())
}

/// The paper's protocol on the training and the test terrains.
fn evaluate_both(setup: &Setup, policy: &Policy) -> Result<(Report, Report)> {
    let inference = InferencePolicy::new(&snapshot(policy, &setup.eval_device));
    let run = |terrains: &[Arc<Terrain>]| -> Result<Report> {
        Ok(evaluation::evaluate(
            terrains,
            |_| PolicyController::new(&inference, false, 0),
            setup.config.eval_trials,
            &setup.sim,
            &setup.rollout,
            EVAL_SEED,
        )?
        .0)
    };
    Ok((run(&setup.train)?, run(&setup.test)?))
}
