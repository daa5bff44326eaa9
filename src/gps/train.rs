//! Guided policy search end to end (Algorithm 1 of GPS 2013): DDP guiding
//! distributions and their samples on every training terrain, the supervised
//! initialization, then K iterations of optimizing Φ, on-policy sampling, and
//! accepting or rejecting the new policy by its estimated return; the returned θ* is
//! evaluated on the training, validation and test terrains.
//!
//! Every step ends in one commit of the run state ([`super::run_state`]), so a run
//! killed at any instant resumes to the same result; the logs follow the commits.
//!
//! # Algorithm 1, step by step
//!
//! 1. on each training terrain, DDP from the SIMBICON demonstration (from the cache in
//!    `runs/cache/ddp/` when present);
//! 2. 80 guiding samples per terrain from DDP's distributions ([`super::sampling`]);
//! 3. input and output statistics from those samples (fixed, saved with the model), and
//!    supervised initialization θ⁰: maximum likelihood of the sampled actions (of the
//!    samples that walked), then, if the config asks, DAgger rounds: the network drives
//!    20 trials per terrain, SIMBICON says what it would have done in every state the
//!    network reached, and the network is refitted to the samples plus every correction
//!    ([`super::init`]);
//! 4. 10 on-policy samples per terrain from θ⁰, then K iterations
//!    ([`super::iteration`]): optimize Φ over the working set from θ* (LBFGS for softplus nets,
//!    gradient descent with a backtracking line search for ReLU nets, as the config
//!    says), 10 on-policy samples per
//!    terrain from the new policy, which joins the sampling mixture (log q recomputed for
//!    every sample), then θ_k against θ* by Φ without the regularizer on every sample
//!    (with `gps.acceptance = "own-success"`, also by how often each one's own samples
//!    walk): accept and divide w_r by 10, or reject, multiply w_r by 10 and
//!    draw 10 samples per terrain from θ*;
//!    Optionally (`gps.adaptive_guiding = true`, GPS 2013's adaptive guiding samples),
//!    right after θ_k's samples: DDP again on every terrain from its latest distribution
//!    (`gps.adaptive_ddp_iterations`, default 3), its reward now `r + λ log π_θk`
//!    (`gps.adaptive_weight` λ, default 1; the policy's memory frozen per step as
//!    SIMBICON's machine is), the new distributions saved under
//!    `models/<name>/guiding-KKK/` before the state names them, and
//!    `gps.adaptive_samples` (10) samples per terrain from them, which join the mixture
//!    q as one more source ([`super::sampling`], [`crate::ddp::biped::adapt`]).
//!    `ddp --toward <policy.bpk> --weight λ` runs that step on one terrain;
//! 5. the best θ*, evaluated by the paper's protocol on the training, validation and
//!    test terrains (after every iteration too).
//!
//! # What `train` prints
//!
//! It prints one line per iteration and ends with, as its last line, JSON with `run`,
//! `architecture`, `train_terrains`, `iterations`, `train_success`, `val_success`, `test_success`,
//! `initial_estimate` and `final_estimate` (estimated returns per terrain of the
//! supervised initialization and of the result, on the final sample set), `seconds`,
//! `checkpoint` and `logdir`. Progress bars (DDP, sampling, each optimization) show when
//! standard output is a terminal.
//!
//! # Commands
//!
//! ```sh
//! cargo run --release --bin train -- --config deep50.toml                  # the paper's deep 50 net and recipe, 10 terrains
//! cargo run --release --bin train -- --config deep50-dagger.toml           # the same with DAgger rounds (SIMBICON as an interactive expert)
//! cargo run --release --bin train -- --config rnn20 --train-terrains 5     # overrides: --train-terrains --iterations --device --seed --out
//! cargo run --release --bin train -- --config deep50 --describe            # the network and its parameter counts, as JSON
//! cargo run --release --bin train -- --config deep50 --resume              # continue an interrupted run
//! cargo run --release --bin train -- --config deep50 --resume --iterations 15   # extend a finished one
//! tensorboard --logdir runs                                                # live curves
//! ```
//!
//! `--config` takes a path or the name of a file in `experiments/`. A run writes only
//! `runs/<name>/` and `models/<name>/` ([`super::run_state`]); the trained models that ship
//! with the repository live under `models/reference/`, where no config writes (a test
//! checks it).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use serde::Serialize;

use super::config::TrainConfig;
use super::curriculum::CurriculumState;
use super::init::{Initialization, initialize};
use super::iteration::{estimate, gps_iteration};
use super::logger::Logger;
use super::logger::Metrics;
use super::run_state::{FORMAT, RunDir, RunState, checkpoint_name};
use super::samples::SampleSet;
use super::sampling::{add_policy_samples, guiding_set, replay, success_fraction};
pub use super::setup::{EVAL_SEED, TrainOptions};
use super::setup::{Evaluations, Setup};
use crate::evaluation::Report;
use crate::policy::{Policy, TrainedOn};
use crate::seeds::Purpose;

/// What `train` reports at the end (its last line, and `result.json` in the run's
/// directory).
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub run: String,
    pub architecture: String,
    /// The initialization's recipe: `paper` or `dagger`.
    pub recipe: String,
    /// The policy search after θ⁰: `importance` (the paper's) or `mdgps`.
    pub algorithm: String,
    pub train_terrains: usize,
    pub iterations: usize,
    pub train_success: f64,
    pub val_success: f64,
    pub test_success: f64,
    /// The estimated returns per training terrain of the supervised initialization and
    /// of the returned policy, both on the final sample set.
    pub initial_estimate: f64,
    pub final_estimate: f64,
    pub best_iteration: usize,
    /// θ⁰'s success, as evaluated at step 0 (GPS's own step is the difference).
    pub initial_success: Option<crate::evaluation::Success>,
    /// On-policy samples drawn in all (trajectories; the budget a curriculum must match).
    pub on_policy_samples: usize,
    /// Wall-clock and CPU seconds over all the run's sittings (no CPU time for a run
    /// begun before it was recorded).
    pub seconds: f64,
    pub cpu_seconds: Option<f64>,
    pub checkpoint: PathBuf,
    pub logdir: PathBuf,
    #[serde(skip)]
    pub reports: Evaluations,
}

impl Summary {
    /// The one-line JSON summary (without the per-terrain reports).
    pub fn json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("a summary serializes")
    }

    /// `result.json`: the summary and, under `evaluations`, the three reports in full
    /// (per terrain and per failed trial), in the form `eval` prints them, so that `eval`
    /// on the checkpoint can be checked against the run's own numbers.
    pub fn record(&self) -> serde_json::Value {
        let mut value = self.json();
        value["evaluations"] =
            serde_json::to_value(&self.reports).expect("the evaluations serialize");
        value
    }
}

/// Runs GPS as `config` says (or resumes the interrupted run in its directory) and
/// evaluates the result.
pub fn train(config: TrainConfig, options: &TrainOptions) -> Result<Summary> {
    // 1–3. DDP, the guiding samples and θ⁰, or the interrupted run's state and θ*.
    let mut run = start(config, options)?;

    // 4. θ*'s own samples, then the GPS iterations.
    let gps = &run.setup.config.gps;
    if gps.sample_initial && run.state.sampled.is_empty() && run.state.completed < gps.iterations {
        let stream = run.setup.stream(Purpose::OnPolicySamples, 0);
        add_policy_samples(
            &run.setup,
            &mut run.set,
            &mut run.state,
            &run.best,
            "init",
            stream,
        )?;
        run.clock.stamp(&mut run.state);
        run.dir.commit(&run.state)?;
    }
    let mut last_evaluation = LastEvaluation::default();
    for k in run.state.completed + 1..=gps.iterations {
        let best = run.best.clone();
        let (new_best, mut log) =
            gps_iteration(&run.setup, &run.dir, &mut run.set, &mut run.state, best, k)?;
        run.best = new_best;
        let t0 = Instant::now();
        let eval = last_evaluation.of(&run.setup, &log.best_checkpoint, &run.best)?;
        log.eval_seconds = t0.elapsed().as_secs_f64();
        log.train_success = eval.train.success_rate;
        log.val_success = eval.val.success_rate;
        log.test_success = eval.test.success_rate;
        next_stage(
            &run.setup,
            &mut run.set,
            &mut run.state,
            k,
            log.on_policy_success,
        )?;
        crate::say!(
            "iteration {k:>3}: θ* from iteration {} walks train {:.2} val {:.2} test {:.2}",
            run.state.best_iteration,
            log.train_success,
            log.val_success,
            log.test_success
        );
        let record = iteration_metrics(&log, run.state.supervised_loss);
        run.state.history.push(log);
        run.commit_step(k, record)?;
    }

    // 5. θ*, evaluated as the paper does.
    run.conclude(last_evaluation)
}

/// A run brought to its last committed step: its directory held, the guiding samples
/// drawn, and θ⁰ made and committed or an interrupted run's state and θ* read back
/// (Algorithm 1's steps 1–3, which every policy search after them shares).
pub struct Run {
    pub setup: Setup,
    pub dir: RunDir,
    pub set: SampleSet,
    pub state: RunState,
    /// θ*: the policy the search returns if it stops now.
    pub best: Policy,
    pub logger: Logger,
    pub clock: RunClock,
    _flushed: Option<crate::backend::FlushedDenormals>,
}

/// Steps 1–3: opens the run `config` describes (or resumes it), draws the DDP
/// distributions' guiding samples, and makes and commits θ⁰ or reads the committed state.
pub fn start(config: TrainConfig, options: &TrainOptions) -> Result<Run> {
    let mut clock = RunClock::start();
    let setup = Setup::prepare(config, options)?;
    // FTZ/DAZ for this run only: the caller's threads get their own setting back.
    let flushed = setup
        .config
        .flush_denormals
        .then(crate::backend::FlushedDenormals::start);
    probe_outputs(&setup)?;
    let (dir, committed) = RunDir::open(
        &setup.model_dir,
        &setup.log_dir,
        &setup.config,
        options.resume,
    )?;
    crate::io::probe_writable(dir.dir(), "run directory")?;

    // 1–2. DDP distributions and guiding samples.
    let t0 = Instant::now();
    let mut set = guiding_set(&setup)?;
    let ddp_seconds = t0.elapsed().as_secs_f64();
    let guiding_success = success_fraction(set.terrains.iter().flat_map(|t| &t.samples));
    crate::say!(
        "{} guiding samples on {} terrains ({:.0}% walk) in {:.1} s",
        set.len(),
        set.terrains.len(),
        100.0 * guiding_success,
        ddp_seconds
    );

    // 3. The supervised initialization θ⁰, or the interrupted run's state and θ*.
    let (mut state, best) = match committed {
        Some(state) => resume(&setup, &dir, &mut set, state)?,
        None => {
            let (init, curriculum) = initialize_for_curriculum(&setup, &mut set)?;
            let timings = [
                ("time/ddp_seconds", ddp_seconds),
                ("eval/guiding_success", guiding_success),
            ];
            commit_initialization(&setup, &dir, &set, init, &timings, &clock, curriculum)?
        }
    };
    state.config.gps.iterations = setup.config.gps.iterations;
    let mut logger = Logger::open(&setup.log_dir, &state.metrics)?;
    // The walker's pictures of every committed step (a resume draws them again).
    for step in 0..=state.completed {
        log_pictures(
            &setup,
            &mut logger,
            &dir.load_policy(&state.policy_after(step), &setup.eval_device)?,
            step,
        )?;
    }
    clock.continue_from(&state);
    Ok(Run {
        setup,
        dir,
        set,
        state,
        best,
        logger,
        clock,
        _flushed: flushed,
    })
}

impl Run {
    /// Commits iteration `k` (its numbers in `record`, its history already in the
    /// state), then logs them and θ*'s pictures.
    pub fn commit_step(&mut self, k: usize, record: Metrics) -> Result<()> {
        self.state.metrics.push(record.clone());
        self.state.completed = k;
        self.clock.stamp(&mut self.state);
        self.dir.commit(&self.state)?;
        self.logger.append(&record)?;
        log_pictures(&self.setup, &mut self.logger, &self.best, k)
    }

    /// Step 5: θ* evaluated as the paper does, `result.json` and the curves' picture.
    pub fn conclude(self, last_evaluation: LastEvaluation) -> Result<Summary> {
        let summary = finish(
            &self.setup,
            &self.dir,
            &self.set,
            &self.state,
            &self.best,
            &self.clock,
            last_evaluation,
        )?;
        crate::io::write_atomic(
            &self.dir.result_path(),
            serde_json::to_string_pretty(&summary.record())?.as_bytes(),
        )?;
        let curves = self.setup.log_dir.join("curves.png");
        crate::plot::plot(
            &curves,
            &[crate::plot::RunMetrics::load(&self.setup.log_dir)?],
        )?;
        Ok(summary)
    }
}

/// θ*'s evaluations while θ* stays the same checkpoint: after a rejected iteration θ*
/// is the last one, and the protocol's fixed seeds would give the same numbers again
/// (the evaluation is deterministic: `eval` reproduces a run's own to the bit).
#[derive(Default)]
pub struct LastEvaluation(Option<(String, Evaluations)>);

impl LastEvaluation {
    pub fn of(&mut self, setup: &Setup, checkpoint: &str, policy: &Policy) -> Result<Evaluations> {
        match &self.0 {
            Some((name, eval)) if name == checkpoint => Ok(eval.clone()),
            _ => {
                let eval = setup.evaluate(policy)?;
                self.0 = Some((checkpoint.to_string(), eval.clone()));
                Ok(eval)
            }
        }
    }
}

/// The run's time over all its sittings: wall clock and this process's CPU time, each
/// this sitting's added to what the committed state recorded before it.
pub struct RunClock {
    start: Instant,
    cpu_start: f64,
    wall_before: f64,
    cpu_before: Option<f64>,
}

impl RunClock {
    fn start() -> Self {
        Self {
            start: Instant::now(),
            cpu_start: crate::usage::cpu_seconds(),
            wall_before: 0.0,
            cpu_before: Some(0.0),
        }
    }

    fn this_sitting(&self) -> (f64, f64) {
        (
            self.start.elapsed().as_secs_f64(),
            crate::usage::cpu_seconds() - self.cpu_start,
        )
    }

    /// Counts on from the totals `state` holds (a resumed run's, or θ⁰'s just committed).
    fn continue_from(&mut self, state: &RunState) {
        let (wall, cpu) = self.this_sitting();
        self.wall_before = state.seconds - wall;
        self.cpu_before = state.cpu_seconds.map(|c| c - cpu);
    }

    fn wall_seconds(&self) -> f64 {
        self.wall_before + self.this_sitting().0
    }

    fn cpu_seconds(&self) -> Option<f64> {
        self.cpu_before.map(|c| c + self.this_sitting().1)
    }

    /// Writes the totals so far into `state`, to be committed with it.
    pub fn stamp(&self, state: &mut RunState) {
        state.seconds = self.wall_seconds();
        state.cpu_seconds = self.cpu_seconds();
    }
}

/// Saves θ⁰ (its checkpoint, then the first state that names it) and returns both.
fn commit_initialization(
    setup: &Setup,
    run: &RunDir,
    set: &SampleSet,
    init: Initialization,
    timings: &[(&str, f64)],
    clock: &RunClock,
    curriculum: Option<CurriculumState>,
) -> Result<(RunState, Policy)> {
    let policy = init.policy;
    let trained = TrainedOn {
        run: setup.config.name.clone(),
        train_terrains: setup.train.iter().map(|t| t.name.clone()).collect(),
        seed: setup.config.seed,
    };
    policy.save_trained(&run.checkpoint("init"), Some(trained))?;
    let initial_estimate = estimate(&policy, set, setup)?;
    let eval = setup.evaluate(&policy)?;
    let fit = match init.cached_fit_seconds {
        None => format!("{} evaluations, {:.1} s", init.evaluations, init.seconds),
        Some(fitted) => format!(
            "{} evaluations, fitted in {fitted:.1} s by an earlier run, read from the cache in {:.1} s",
            init.evaluations, init.seconds
        ),
    };
    crate::say!(
        "supervised initialization: loss {:.3} → {:.3} ({fit}); estimated return {:.1}; success train {:.2} val {:.2} test {:.2}",
        init.initial_loss,
        init.final_loss,
        initial_estimate,
        eval.train.success_rate,
        eval.val.success_rate,
        eval.test.success_rate
    );
    let mut values = vec![
        ("init/supervised_loss", init.final_loss),
        ("gps/estimated_return", initial_estimate),
        ("gps/samples", set.len() as f64),
        ("gps/wr", setup.config.gps.wr_initial),
        ("eval/train_success", eval.train.success_rate),
        ("eval/val_success", eval.val.success_rate),
        ("eval/test_success", eval.test.success_rate),
        ("time/init_seconds", init.seconds),
    ];
    values.extend_from_slice(timings);
    let mut state = RunState {
        format: FORMAT,
        config: setup.config.clone(),
        completed: 0,
        wr: setup.config.gps.wr_initial,
        best_iteration: 0,
        best_checkpoint: checkpoint_name(0),
        supervised_loss: init.final_loss,
        initial_estimate,
        history: Vec::new(),
        sampled: Vec::new(),
        metrics: vec![Metrics::new(0, &values)],
        seconds: 0.0,
        cpu_seconds: None,
        curriculum,
        mdgps: None,
    };
    clock.stamp(&mut state);
    run.commit(&state)?;
    Ok((state, policy))
}

/// A curriculum's first stage (none without one): its easy-first order from the guiding
/// samples, and its terrains made the active ones.
fn start_curriculum(setup: &Setup, set: &mut SampleSet) -> Result<Option<CurriculumState>> {
    let Some(curriculum) = &setup.config.gps.curriculum else {
        return Ok(None);
    };
    let stage = curriculum.start(set);
    set.activate(stage.active(curriculum))?;
    crate::say!(
        "curriculum: terrains easiest first {}; stage 1 of {} trains on {}",
        stage.order.join(" "),
        curriculum.stages.len(),
        stage.active(curriculum).join(" ")
    );
    Ok(Some(stage))
}

/// Step 3's supervised initialization with a curriculum's first stage: θ⁰ imitates the
/// first stage's terrains, or all of them with `fit_all_terrains`, and GPS starts on the
/// first stage's.
fn initialize_for_curriculum(
    setup: &Setup,
    set: &mut SampleSet,
) -> Result<(super::init::Initialization, Option<CurriculumState>)> {
    let fit_all = setup
        .config
        .gps
        .curriculum
        .as_ref()
        .is_some_and(|c| c.fit_all_terrains);
    if fit_all {
        let init = initialize(setup, set)?;
        Ok((init, start_curriculum(setup, set)?))
    } else {
        let stage = start_curriculum(setup, set)?;
        Ok((initialize(setup, set)?, stage))
    }
}

/// After GPS iteration `k`, the curriculum's next stage if this one ends: more terrains
/// active from the next iteration on (committed with this iteration's state).
fn next_stage(
    setup: &Setup,
    set: &mut SampleSet,
    state: &mut RunState,
    k: usize,
    on_policy_success: f64,
) -> Result<()> {
    let (Some(curriculum), Some(stage)) = (&setup.config.gps.curriculum, &mut state.curriculum)
    else {
        return Ok(());
    };
    if k < setup.config.gps.iterations && curriculum.stage_ends(stage, k, on_policy_success) {
        stage.advance(k);
        set.activate(stage.active(curriculum))?;
        crate::say!(
            "curriculum: stage {} of {} from iteration {}, on {} terrains",
            stage.stage + 1,
            curriculum.stages.len(),
            k + 1,
            curriculum.stages[stage.stage]
        );
    }
    Ok(())
}

/// The committed state of an interrupted run, its sample set rebuilt and θ* loaded from
/// the checkpoint the state names.
fn resume(
    setup: &Setup,
    run: &RunDir,
    set: &mut SampleSet,
    state: RunState,
) -> Result<(RunState, Policy)> {
    replay(setup, run, set, &state)?;
    let best = run.load_policy(&state.best_checkpoint, &setup.device)?;
    crate::say!(
        "resumed {} after iteration {} (w_r {:.3e}, θ* from iteration {})",
        setup.config.name,
        state.completed,
        state.wr,
        state.best_iteration
    );
    Ok((state, best))
}

/// The places a run writes besides its own directory, tried before any work: its log
/// directory and the DDP cache.
fn probe_outputs(setup: &Setup) -> Result<()> {
    crate::io::probe_writable(&setup.log_dir, "log directory")?;
    crate::io::probe_writable(&setup.cache_dir, "DDP cache")
}

/// θ*'s rollouts on a training and a test terrain, into TensorBoard's images at `step`.
fn log_pictures(setup: &Setup, logger: &mut Logger, theta: &Policy, step: usize) -> Result<()> {
    for (tag, picture) in setup.rollout_pictures(theta)? {
        logger.image(&tag, step, &picture)?;
    }
    Ok(())
}

/// The numbers logged after GPS iteration `log.iteration`.
fn iteration_metrics(log: &super::run_state::IterationLog, supervised_loss: f64) -> Metrics {
    let mut metrics = Metrics::new(
        log.iteration,
        &[
            ("gps/phi", log.phi),
            ("gps/estimated_return", log.estimated_return),
            ("gps/best_estimated_return", log.best_estimated_return),
            ("gps/wr", log.wr),
            ("gps/accepted", f64::from(u8::from(log.accepted))),
            ("gps/samples", log.samples as f64),
            ("gps/on_policy_success", log.on_policy_success),
            ("gps/effective_samples", log.effective_samples),
            ("gps/guiding_weight", log.guiding_weight),
            ("eval/train_success", log.train_success),
            ("eval/val_success", log.val_success),
            ("eval/test_success", log.test_success),
            ("init/supervised_loss", supervised_loss),
            ("time/optimize_seconds", log.optimize_seconds),
            ("time/sample_seconds", log.sample_seconds),
            ("time/eval_seconds", log.eval_seconds),
            ("time/adaptive_seconds", log.adaptive_seconds),
        ]
        .into_iter()
        .chain(
            log.adaptive_guiding_success
                .map(|s| ("gps/adaptive_guiding_success", s)),
        )
        .chain(
            log.curriculum_terrains
                .map(|n| ("curriculum/terrains", n as f64)),
        )
        .chain(log.own_return.map(|v| ("gps/own_return", v)))
        .chain(log.best_own_return.map(|v| ("gps/best_own_return", v)))
        .chain(log.own_success.map(|v| ("gps/own_success", v)))
        .chain(log.best_own_success.map(|v| ("gps/best_own_success", v)))
        .collect::<Vec<_>>(),
    );
    if let Some(shares) = &log.weight_shares {
        metrics.values.extend(shares.metrics());
    }
    metrics
}

/// θ* evaluated on the three terrain sets, and the estimates of θ⁰ and θ* on the final
/// sample set (so the two are comparable).
fn finish(
    setup: &Setup,
    run: &RunDir,
    set: &SampleSet,
    state: &RunState,
    best: &Policy,
    clock: &RunClock,
    mut last_evaluation: LastEvaluation,
) -> Result<Summary> {
    let reports = last_evaluation.of(setup, &state.best_checkpoint, best)?;
    let final_estimate = estimate(best, set, setup)?;
    let init = run.load_policy("init", &setup.eval_device)?;
    let initial_estimate = estimate(&init, set, setup)?;
    let rate = |r: &Report| r.success_rate;
    Ok(Summary {
        run: setup.config.name.clone(),
        architecture: architecture_name(&setup.config),
        recipe: setup.config.recipe().name().to_string(),
        algorithm: setup.config.gps.algorithm.name().to_string(),
        train_terrains: setup.train.len(),
        iterations: state.completed,
        train_success: rate(&reports.train),
        val_success: rate(&reports.val),
        test_success: rate(&reports.test),
        initial_estimate,
        final_estimate,
        best_iteration: state.best_iteration,
        initial_success: state.initial_success(),
        on_policy_samples: state
            .mdgps
            .as_ref()
            .map_or_else(|| set.on_policy_count(), |m| m.on_policy_samples),
        seconds: clock.wall_seconds(),
        cpu_seconds: clock.cpu_seconds(),
        checkpoint: run.best_export(),
        logdir: setup.log_dir.clone(),
        reports,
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
