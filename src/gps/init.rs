//! Step 3 of Algorithm 1: the supervised initialization θ⁰ (GPS's first θ*) — maximum likelihood of the
//! guiding samples' actions (the paper's) — optionally followed by DAgger rounds with
//! SIMBICON as the expert (`[dagger]`, beyond the paper). The fit is cached
//! ([`super::init_cache`]): runs that share its inputs, and the build, share θ⁰.

use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::tensor::Tensor;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{Rng, SeedableRng};

use super::TrainConfig;
use super::objective::{loss_and_gradient_by_chunks, masked_supervised_loss, supervised_loss};
use super::optimizer::{OptimizeReport, OptimizerConfig, minimize_stochastic, minimize_with};
use super::samples::SampleSet;
use super::setup::{Progress, Setup, snapshot};
use crate::policy::{Dropout, InferencePolicy, Normalization, Policy, PolicyNet, TrajectoryBatch};
use crate::rollout::{RolloutConfig, Trajectory};
use crate::seeds::{self, Purpose};

/// The initialization and how its fit went.
pub struct Initialization {
    pub policy: Policy,
    /// The supervised loss before the first fit and after the last.
    pub initial_loss: f64,
    pub final_loss: f64,
    pub evaluations: usize,
    /// This run's seconds (a cached fit's are only its reading).
    pub seconds: f64,
    /// Where the supervised fit came from the cache: the seconds it took when made.
    pub cached_fit_seconds: Option<f64>,
}

/// θ⁰, the θ* before the first GPS iteration: normalization fitted to the imitated samples,
/// maximum likelihood (or the same fit from the cache), DAgger rounds if configured,
/// then the GPS noise if fixed.
pub fn initialize(setup: &Setup, set: &SampleSet) -> Result<Initialization> {
    let t0 = Instant::now();
    let normalization = Normalization::fit(&imitated_samples(&setup.config, set))?
        .ignoring(&setup.config.ignored_features);
    let mut policy = Policy::new(setup.config.policy, normalization, &setup.device);
    let key = FitInputs::of(&setup.config, &policy, set);
    let fit = super::init_cache::get_or_fit(
        &super::init_cache::dir(&setup.cache_dir),
        &key,
        policy.net.clone(),
        |net| {
            let t0 = Instant::now();
            let (policy, report) = supervised_fit(
                setup,
                Policy {
                    net,
                    ..policy.clone()
                },
                set,
            )?;
            Ok((policy.net, report, t0.elapsed().as_secs_f64()))
        },
    )?;
    policy.net = fit.net;
    let mut report = fit.report;
    let initial_loss = report.initial_loss;
    if setup.config.recipe() == super::config::Recipe::Dagger {
        (policy, report) = dagger(setup, policy, set)?;
    }
    if let Some(std) = setup.config.gps.policy_std {
        policy.set_torque_std(std, &setup.device);
    }
    Ok(Initialization {
        policy,
        initial_loss,
        final_loss: report.final_loss,
        evaluations: report.evaluations,
        seconds: t0.elapsed().as_secs_f64(),
        cached_fit_seconds: fit.cached,
    })
}

/// Everything the supervised fit reads, by value: what its cache is keyed by (with the
/// build, which [`super::init_cache`] adds). The network's architecture and the fit's
/// dropout, not the policy's whole config: dropout in Φ alone leaves the fit as it is.
#[derive(serde::Serialize)]
pub(super) struct FitInputs<'a> {
    backend: crate::backend::Backend,
    architecture: crate::policy::Architecture,
    hidden: usize,
    activation: crate::policy::Activation,
    dropout: Dropout,
    /// The initial weights' bits (the seed's draw).
    initial_weights: u64,
    normalization: &'a Normalization,
    optimizer: &'a OptimizerConfig,
    minibatch_stream: u64,
    dropout_stream: u64,
    /// The imitated samples' features and actions, bit for bit, and the steps they are
    /// padded to.
    samples: u64,
    steps: usize,
}

impl<'a> FitInputs<'a> {
    pub(super) fn of(config: &'a TrainConfig, policy: &'a Policy, set: &SampleSet) -> Self {
        let weights: Vec<u8> = policy
            .net
            .flat_parameters()
            .iter()
            .flat_map(|v| v.to_bits().to_le_bytes())
            .collect();
        let samples: Vec<u8> = imitated_samples(config, set)
            .iter()
            .flat_map(|t| {
                let features = bytemuck::cast_slice::<_, u8>(&t.features);
                let actions = bytemuck::cast_slice::<_, u8>(&t.actions);
                [
                    (t.len() as u64).to_le_bytes(),
                    crate::io::checksum(features).to_le_bytes(),
                    crate::io::checksum(actions).to_le_bytes(),
                ]
            })
            .flatten()
            .collect();
        Self {
            backend: config.device,
            architecture: policy.config.architecture,
            hidden: policy.config.hidden,
            activation: policy.config.activation,
            dropout: policy.config.fit_dropout(),
            initial_weights: crate::io::checksum(&weights),
            normalization: &policy.normalization,
            optimizer: &config.init_optimizer,
            minibatch_stream: seeds::stream(config.seed, Purpose::Minibatches, 0),
            dropout_stream: seeds::stream(config.seed, Purpose::Dropout, 0),
            samples: crate::io::checksum(&samples),
            steps: set.steps,
        }
    }
}

/// `log π(u | x)` in torque units for a batch, through any network (the closure form
/// the optimizers need).
pub fn log_prob(net: &PolicyNet, norm: &Normalization, batch: &TrajectoryBatch) -> Tensor<2> {
    net.log_prob_masked(
        batch.features.clone(),
        batch.actions.clone(),
        None,
        batch.dropout.as_deref(),
    )
    .add_scalar(norm.log_jacobian())
}

/// The samples the supervised initialization imitates, and its normalization is fitted
/// to: the guiding samples of the active terrains (a curriculum's first stage, or all),
/// those that walked only if the config says so.
fn imitated_samples<'a>(config: &TrainConfig, set: &'a SampleSet) -> Vec<&'a Trajectory> {
    let all: Vec<&Trajectory> = set
        .active_terrains()
        .flat_map(|t| t.samples.iter())
        .collect();
    let walked: Vec<&Trajectory> = all.iter().copied().filter(|t| t.outcome.success).collect();
    if config.gps.init_successful_only && !walked.is_empty() {
        walked
    } else {
        all
    }
}

/// Maximum likelihood of the guiding samples' actions.
fn supervised_fit(
    setup: &Setup,
    mut policy: Policy,
    set: &SampleSet,
) -> Result<(Policy, OptimizeReport)> {
    let samples = imitated_samples(&setup.config, set);
    let config = &setup.config.init_optimizer;
    let progress = Progress::new(config.iterations as u64, "supervised");
    let norm = policy.normalization.clone();
    let draw = |size| Minibatches {
        size,
        seed: setup.stream(Purpose::Minibatches, 0),
        dropout: policy.config.fit_dropout(),
        hidden: policy.config.hidden,
    };
    let (net, report) = if config.minibatch_steps > 0 {
        let steps = TrajectoryBatch::steps_of(&samples, &norm, &setup.device)?;
        let draw = draw(config.minibatch_steps);
        fit_minibatches(policy.net, &norm, &steps, draw, config, &progress)
            .context("supervised initialization")?
    } else {
        let batch = TrajectoryBatch::new(&samples, set.steps, &norm, &setup.device)?;
        if config.minibatch > 0 {
            let draw = draw(config.minibatch);
            fit_minibatches(policy.net, &norm, &batch, draw, config, &progress)
                .context("supervised initialization")?
        } else {
            // One function for LBFGS: dropout's masks fixed for the whole fit.
            let seed = setup.stream(Purpose::Dropout, 0);
            let batch =
                batch.with_dropout(&policy.config.fit_dropout(), policy.config.hidden, seed);
            let chunks = batch.split(super::objective::CHUNKS);
            minimize_with(config, policy.net, |m| {
                progress.inc();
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
    progress.finish();
    policy.net = net;
    Ok((policy, report))
}

/// How a supervised fit draws its minibatches.
struct Minibatches {
    /// Columns per minibatch.
    size: usize,
    /// The stream of the columns and of dropout's masks.
    seed: u64,
    /// Fresh masks for every minibatch, when on.
    dropout: Dropout,
    hidden: usize,
}

/// Adam or SGD on `size` random columns of `batch` per step: time steps of a
/// [`TrajectoryBatch::steps_of`] batch (feed-forward nets) or whole trajectories
/// (recurrent nets need them); padded steps (the batch's mask) count for nothing. The
/// report's final loss is on every real step, of the deterministic net.
fn fit_minibatches(
    net: PolicyNet,
    norm: &Normalization,
    batch: &TrajectoryBatch,
    draw: Minibatches,
    config: &OptimizerConfig,
    progress: &Progress,
) -> Result<(PolicyNet, OptimizeReport)> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(draw.seed);
    let (net, mut report) = minimize_stochastic(config, net, |m, _| {
        progress.inc();
        let mut mini = batch.random_columns(&mut rng, draw.size);
        if !draw.dropout.is_off() {
            // Drawn only with dropout on, so that the columns' stream is otherwise the same.
            mini = mini.with_dropout(&draw.dropout, draw.hidden, rng.next_u64());
        }
        let mask = mini.mask.clone();
        // Both cores on every step: the minibatch's columns in parallel chunks.
        loss_and_gradient_by_chunks(
            m,
            &mini.split(super::objective::CHUNKS),
            |m, c| log_prob(m, norm, c),
            |log_pi| masked_supervised_loss(log_pi, mask.as_ref()),
        )
    })?;
    // Outside autodiff: a graph that is never backpropagated keeps every activation of
    // the whole batch alive for the rest of the run (heaptrack: 0.67 GB on deep 50).
    let plain = batch.without_autodiff();
    report.final_loss =
        masked_supervised_loss(log_prob(&net.valid(), norm, &plain), plain.mask.as_ref())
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
    let run = |policy: &Policy, round: usize| {
        crate::io::kill_point("dagger trials");
        let inference = InferencePolicy::new(&snapshot(policy, &setup.eval_device));
        super::dagger::corrections(
            &inference,
            &setup.train,
            setup.gait,
            &setup.sim,
            &rollout,
            settings.trials,
            setup.stream(Purpose::DaggerTrials, round),
        )
    };
    // (how often the network's trials walked, the round that fitted it, the network)
    let mut best: Option<(f64, usize, PolicyNet)> = None;
    for round in 1..=settings.rounds {
        let (new, walked) = run(&policy, round);
        if settings.keep_best && best.as_ref().is_none_or(|b| walked > b.0) {
            best = Some((walked, round - 1, policy.net.clone()));
        }
        corrections.extend(new);
        let mut data = imitated_samples(&setup.config, set);
        data.extend(corrections.iter());
        let progress = Progress::new(settings.optimizer.iterations as u64, "dagger");
        let (norm, optimizer) = (&policy.normalization, &settings.optimizer);
        let (batch, size) = if optimizer.minibatch_steps > 0 {
            let steps = TrajectoryBatch::steps_of(&data, norm, &setup.device)?;
            (steps, optimizer.minibatch_steps)
        } else {
            let batch = TrajectoryBatch::padded(&data, set.steps, norm, &setup.device)?;
            (batch, optimizer.minibatch)
        };
        let draw = Minibatches {
            size,
            seed: seeds::stream(setup.config.seed, Purpose::Minibatches, round as u64),
            dropout: policy.config.fit_dropout(),
            hidden: policy.config.hidden,
        };
        let fitted = fit_minibatches(policy.net, norm, &batch, draw, optimizer, &progress);
        let (net, report) = fitted.with_context(|| format!("DAgger round {round}"))?;
        progress.finish();
        policy.net = net;
        crate::say!(
            "DAgger round {round}: the network walked {:.0}% of its {} trials before this refit; {} corrected steps in all; loss {:.3}",
            100.0 * walked,
            settings.trials * setup.train.len(),
            corrections.iter().map(|t| t.len()).sum::<usize>(),
            report.final_loss
        );
        last = Some(report);
    }
    if settings.keep_best {
        let (_, walked) = run(&policy, settings.rounds + 1);
        let (rate, round, net) = best.expect("called with at least one round");
        if rate > walked {
            crate::say!(
                "DAgger keeps the network fitted in round {round} (its trials walked {:.0}%, the last one's {:.0}%)",
                100.0 * rate,
                100.0 * walked
            );
            policy.net = net;
        } else {
            crate::say!(
                "DAgger keeps the last network (its trials walked {:.0}%)",
                100.0 * walked
            );
        }
    }
    Ok((policy, last.expect("called with at least one round")))
}
