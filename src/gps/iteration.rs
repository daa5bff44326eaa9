//! Step 4 of Algorithm 1, one GPS iteration: choose the working set S_k, optimize Φ
//! from θ*, draw the new policy's samples, and accept it as θ* if its estimated return
//! beats θ*'s on every sample (w_r falls), else keep θ* (w_r rises) and, optionally,
//! resample θ*. With `gps.acceptance = "own-success"`, θ_k's own samples must also
//! walk at least as often as θ*'s own samples.

use std::time::Instant;

use anyhow::{Context, Result, ensure};
use burn::tensor::Tensor;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

use super::config::Acceptance;
use super::init::log_prob;
use super::objective::{CHUNKS, ImportanceBatch, gps_objective, loss_and_gradient_by_parts};
use super::optimizer::{OptimizeReport, minimize_with};
use super::run_state::{IterationLog, RunDir, RunState, checkpoint_name};
use super::samples::SampleSet;
use super::sampling::{add_adaptive_guiding, add_policy_samples, success_fraction};
use super::setup::{Progress, Setup, snapshot};
use super::weight_shares::WeightShares;
use crate::policy::{Policy, TrajectoryBatch};
use crate::seeds::{self, Purpose};

/// Runs GPS iteration `k` from θ* = `best`: updates the sample set and the run state
/// (w_r, θ*, the sampled policies) and returns θ* after it, with the iteration's
/// numbers (the evaluation's success rates are filled in by the caller).
pub fn gps_iteration(
    setup: &Setup,
    run: &RunDir,
    set: &mut SampleSet,
    state: &mut RunState,
    best: Policy,
    k: usize,
) -> Result<(Policy, IterationLog)> {
    let gps = &setup.config.gps;
    let curriculum_terrains = gps.curriculum.is_some().then(|| set.active_count());
    let t0 = Instant::now();
    let selection = working_set(setup, set, k);
    let (phi, candidate, report) = optimize_phi(setup, &best, set, &selection, state.wr, k)?;
    let optimize_seconds = t0.elapsed().as_secs_f64();

    // The candidate's checkpoint is written before anything names it.
    let t0 = Instant::now();
    let name = checkpoint_name(k);
    candidate.save_weights(&run.checkpoint(&name))?;
    let stream = setup.stream(Purpose::OnPolicySamples, k);
    let fresh = add_policy_samples(setup, set, state, &candidate, &name, stream)?;
    let on_policy_success = success_fraction(fresh.iter());
    let mut sample_seconds = t0.elapsed().as_secs_f64();
    // Optionally, guiding samples from DDP pulled toward θ_k (GPS 2013).
    let t0 = Instant::now();
    let adaptive_guiding_success = if gps.adaptive_guiding {
        Some(add_adaptive_guiding(
            setup, run, set, state, &candidate, &name, k,
        )?)
    } else {
        None
    };
    let adaptive_seconds = t0.elapsed().as_secs_f64();

    // Compare by the estimate without the regularizer, on every sample.
    let (new_estimate, shares) = estimate_and_spread(&candidate, set, setup)?;
    let best_estimate = estimate(&best, set, setup)?;
    let own = OwnSamples::of(set, state);
    let accepted = accepts(gps.acceptance, new_estimate, best_estimate, own.success);
    let (best, resample_seconds) =
        keep_the_better(setup, set, state, best, candidate, name, accepted, k)?;
    sample_seconds += resample_seconds;
    let log = IterationLog {
        iteration: k,
        best_checkpoint: state.best_checkpoint.clone(),
        phi,
        estimated_return: new_estimate,
        best_estimated_return: best_estimate,
        own_return: own.returns.map(|o| o.0),
        best_own_return: own.returns.map(|o| o.1),
        own_success: own.success.map(|o| o.0),
        best_own_success: own.success.map(|o| o.1),
        wr: state.wr,
        accepted,
        samples: set.len(),
        on_policy_success,
        effective_samples: shares.effective_samples,
        guiding_weight: shares.guiding,
        weight_shares: Some(shares),
        curriculum_terrains,
        train_success: f64::NAN,
        val_success: f64::NAN,
        test_success: f64::NAN,
        optimizer_evaluations: report.evaluations,
        optimize_seconds,
        sample_seconds,
        eval_seconds: 0.0,
        adaptive_guiding_success,
        adaptive_seconds,
    };
    let initial_phi = -report.initial_loss * (set.steps * set.active_count()) as f64;
    announce(&log, initial_phi);
    Ok((best, log))
}

/// Step 4 of Algorithm 1: θ* becomes the candidate if it was accepted (and the
/// regularizer's weight falls), else stays (the weight rises, and with
/// `gps.resample_best` θ* draws fresh samples of its own). Returns θ* and the seconds
/// that resampling took.
#[allow(clippy::too_many_arguments)]
fn keep_the_better(
    setup: &Setup,
    set: &mut SampleSet,
    state: &mut RunState,
    best: Policy,
    candidate: Policy,
    name: String,
    accepted: bool,
    k: usize,
) -> Result<(Policy, f64)> {
    let gps = &setup.config.gps;
    if accepted {
        state.best_iteration = k;
        state.best_checkpoint = name;
        state.wr = (state.wr * gps.wr_decrease).max(gps.wr_min);
        return Ok((candidate, 0.0));
    }
    state.wr = (state.wr * gps.wr_increase).min(gps.wr_max);
    let t0 = Instant::now();
    if gps.resample_best {
        // θ* is judged by its own samples too, not only by off-policy ones.
        let name = state.best_checkpoint.clone();
        let stream = setup.stream(Purpose::ResampleBest, k);
        add_policy_samples(setup, set, state, &best, &name, stream)?;
    }
    Ok((best, t0.elapsed().as_secs_f64()))
}

/// The iteration's line in the log.
fn announce(log: &IterationLog, initial_phi: f64) {
    let k = log.iteration;
    if let Some(success) = log.adaptive_guiding_success {
        crate::say!(
            "iteration {k:>3}: adaptive guiding samples walk {success:.2} ({:.0} s DDP and sampling)",
            log.adaptive_seconds
        );
    }
    let own_text = match (
        log.own_return.zip(log.best_own_return),
        log.own_success.zip(log.best_own_success),
    ) {
        (Some((r, br)), Some((w, bw))) => {
            format!("  own samples' return {r:.1} vs θ*'s {br:.1}, walk {w:.2} vs {bw:.2}")
        }
        _ => String::new(),
    };
    let shares = log
        .weight_shares
        .as_ref()
        .expect("an iteration's log has its shares");
    crate::say!(
        "iteration {k:>3}: Φ {:>12.1} → {:>12.1} ({} evaluations)  estimate {:>9.1} vs best {:>9.1}{own_text} → {}  w_r {:.2e}  samples {}  on-policy walk {:.2}  effective samples {:.1}, weight on guiding / earlier / own samples {:.4} / {:.2} / {:.2}  ({:.0} s optimize, {:.0} s sample)",
        initial_phi,
        log.phi,
        log.optimizer_evaluations,
        log.estimated_return,
        log.best_estimated_return,
        if log.accepted { "accepted" } else { "rejected" },
        log.wr,
        log.samples,
        log.on_policy_success,
        shares.effective_samples,
        shares.guiding,
        shares.earlier,
        shares.newest,
        log.optimize_seconds,
        log.sample_seconds
    );
}

/// The newest policy's own samples against θ*'s (every batch θ*'s checkpoint drew), on
/// the terrains where both drew ([`SampleSet::own_means`]): (newest, θ*) pairs.
struct OwnSamples {
    /// Mean total rewards.
    returns: Option<(f64, f64)>,
    /// Fractions that succeeded.
    success: Option<(f64, f64)>,
}

impl OwnSamples {
    fn of(set: &SampleSet, state: &RunState) -> Self {
        let Some(newest) = set.policies.len().checked_sub(1) else {
            return Self {
                returns: None,
                success: None,
            };
        };
        // `state.sampled`'s on-policy entries are the set's policies, in order.
        let best: Vec<usize> = state
            .sampled
            .iter()
            .filter(|s| s.guiding.is_none())
            .enumerate()
            .filter(|(p, s)| *p != newest && s.checkpoint == state.best_checkpoint)
            .map(|(p, _)| p)
            .collect();
        Self {
            returns: set.own_means(&[newest], &best, |t| t.total_reward()),
            success: set.own_means(&[newest], &best, |t| f64::from(u8::from(t.outcome.success))),
        }
    }
}

/// Whether θ_k replaces θ*: its estimate must beat θ*'s, and under the own-success rule
/// its own fresh samples (`own_success`: θ_k's walking fraction, then θ*'s own) must
/// walk no less often than θ*'s. Without θ*'s own samples to compare (θ⁰ before it is
/// sampled) the estimate decides alone.
fn accepts(
    acceptance: Acceptance,
    new_estimate: f64,
    best_estimate: f64,
    own_success: Option<(f64, f64)>,
) -> bool {
    new_estimate > best_estimate
        && match acceptance {
            Acceptance::Estimate => true,
            Acceptance::OwnSuccess => own_success.is_none_or(|(new, best)| new >= best),
        }
}

/// The samples of each terrain in the working set S_k.
fn working_set(setup: &Setup, set: &SampleSet, iteration: usize) -> Vec<Vec<usize>> {
    let terrains: Vec<(usize, bool)> = set
        .terrains
        .iter()
        .zip(&set.active)
        .map(|(t, &active)| (t.samples.len(), active))
        .collect();
    let seed = setup.stream(Purpose::WorkingSet, iteration);
    choose_working_set(&terrains, setup.config.gps.working_set, seed)
}

/// For each terrain (its sample count, whether it is active): `size` of its samples
/// drawn without replacement by the stream `seed`, in order; all of them when `size` is
/// 0 or not below the count; none on an inactive terrain.
fn choose_working_set(terrains: &[(usize, bool)], size: usize, seed: u64) -> Vec<Vec<usize>> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    terrains
        .iter()
        .map(|&(n, active)| {
            if !active {
                Vec::new()
            } else if size == 0 || size >= n {
                (0..n).collect()
            } else {
                let mut chosen = rand::seq::index::sample(&mut rng, n, size).into_vec();
                chosen.sort_unstable();
                chosen
            }
        })
        .collect()
}

/// θ_k = argmax Φ from θ*, returning Φ(θ_k) too (of the net with iteration `k`'s
/// dropout masks, when dropout is on).
fn optimize_phi(
    setup: &Setup,
    start: &Policy,
    set: &SampleSet,
    selection: &[Vec<usize>],
    wr: f64,
    k: usize,
) -> Result<(f64, Policy, OptimizeReport)> {
    // Φ is a sum over terrains: one terrain's graphs at a time, on both cores.
    let (parts, importance) = set.terrain_batches(selection, start, CHUNKS, &setup.device)?;
    // Dropout's masks, fixed for this whole optimization (LBFGS needs one function).
    let dropout = start.config.dropout;
    let stream = setup.stream(Purpose::Dropout, k);
    let parts: Vec<Vec<TrajectoryBatch>> = parts
        .into_iter()
        .enumerate()
        .map(|(g, chunks)| {
            chunks
                .into_iter()
                .enumerate()
                .map(|(c, chunk)| {
                    let seed = seeds::indexed(stream, (g * CHUNKS + c) as u64);
                    chunk.with_dropout(&dropout, start.config.hidden, seed)
                })
                .collect()
        })
        .collect();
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
    let progress = Progress::new(setup.config.optimizer.iterations as u64, "optimize Φ");
    let terrains: Vec<ImportanceBatch> = (0..importance.groups.len())
        .map(|g| importance.terrain(g))
        .collect();
    let jacobian = norm.log_jacobian();
    let (net, report) = minimize_with(&setup.config.optimizer, start.net.clone(), |m| {
        progress.inc();
        loss_and_gradient_by_parts(
            m,
            &parts,
            |m, c| {
                m.log_prob_masked(
                    c.features.clone(),
                    c.actions.clone(),
                    Some(&fixed_log_std),
                    c.dropout.as_deref(),
                )
                .add_scalar(jacobian)
            },
            |g, log_pi| {
                gps_objective(log_pi, &terrains[g], wr)
                    .phi
                    .neg()
                    .div_scalar(scale)
            },
        )
    })
    .context("optimizing the GPS objective")?;
    progress.finish();
    let candidate = Policy {
        net,
        ..start.clone()
    };
    Ok((-report.final_loss * scale, candidate, report))
}

/// Samples per network pass when `log π` is evaluated without a graph.
const LOG_PI_CHUNK: usize = 256;

/// `log π` of every sample under `policy` (evaluated without a graph) and the
/// importance-sampling inputs they go with.
fn log_pi_of_everything(
    policy: &Policy,
    set: &SampleSet,
    setup: &Setup,
) -> Result<(Tensor<2>, ImportanceBatch)> {
    let plain = snapshot(policy, &setup.eval_device);
    let (trajectories, importance) = set.importance(&set.everything(), &setup.eval_device)?;
    // A few hundred samples at a time: the activations of all of them at once were the
    // largest allocation of a run.
    let log_pi = trajectories
        .chunks(LOG_PI_CHUNK)
        .map(|chunk| {
            let batch =
                TrajectoryBatch::new(chunk, set.steps, &plain.normalization, &setup.eval_device)?;
            Ok(log_prob(&plain.net, &plain.normalization, &batch))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((Tensor::cat(log_pi, 1), importance))
}

/// Φ without the regularizer per training terrain, from `log π`.
fn estimate_from(log_pi: Tensor<2>, importance: &ImportanceBatch, terrains: usize) -> Result<f64> {
    let value = gps_objective(log_pi, importance, 0.0)
        .estimate
        .into_scalar::<f64>();
    ensure!(
        value.is_finite(),
        "the GPS objective is not finite ({value}); the run stops here, its checkpoints are intact"
    );
    Ok(value / terrains as f64)
}

/// The estimated return per training terrain (Φ without regularizer, all samples).
pub fn estimate(policy: &Policy, set: &SampleSet, setup: &Setup) -> Result<f64> {
    let (log_pi, importance) = log_pi_of_everything(policy, set, setup)?;
    estimate_from(log_pi, &importance, set.active_count())
}

/// [`estimate`], and how `policy`'s importance weights spread over all samples
/// ([`WeightShares`]). One pass of the network serves both.
pub fn estimate_and_spread(
    policy: &Policy,
    set: &SampleSet,
    setup: &Setup,
) -> Result<(f64, WeightShares)> {
    let (log_pi, importance) = log_pi_of_everything(policy, set, setup)?;
    let value = estimate_from(log_pi.clone(), &importance, set.active_count())?;
    let w = super::objective::normalized_weights(log_pi, &importance);
    let [steps, n] = w.dims();
    let w: Vec<f64> = w
        .into_data()
        .convert::<f64>()
        .try_to_vec::<f64>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok((
        value,
        WeightShares::of(&w, steps, n, &importance.groups, set),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_own_success_rule_rejects_a_better_estimate_that_walks_less() {
        use Acceptance::*;
        // The estimate rises while the candidate's own samples walk 0.4 against θ*'s 0.6:
        // the paper's rule takes it, the own-success rule does not.
        assert!(accepts(Estimate, -10.0, -20.0, Some((0.4, 0.6))));
        assert!(!accepts(OwnSuccess, -10.0, -20.0, Some((0.4, 0.6))));
        // Walking as often (or more) it is taken by both; a worse estimate by neither.
        assert!(accepts(OwnSuccess, -10.0, -20.0, Some((0.6, 0.6))));
        assert!(accepts(OwnSuccess, -10.0, -20.0, Some((0.8, 0.6))));
        assert!(!accepts(OwnSuccess, -30.0, -20.0, Some((0.8, 0.6))));
        assert!(!accepts(Estimate, -20.0, -20.0, None));
        // With nothing of θ*'s own to compare, the estimate decides.
        assert!(accepts(OwnSuccess, -10.0, -20.0, None));
    }

    #[test]
    fn a_working_set_draws_its_size_of_distinct_samples_per_active_terrain() {
        let terrains = [(30, true), (5, true), (40, false), (12, true)];
        let chosen = choose_working_set(&terrains, 8, 7);
        assert_eq!(
            chosen[1],
            (0..5).collect::<Vec<_>>(),
            "fewer samples than the size"
        );
        assert!(chosen[2].is_empty(), "an inactive terrain");
        for (picked, &(n, _)) in [(&chosen[0], &terrains[0]), (&chosen[3], &terrains[3])] {
            assert_eq!(picked.len(), 8);
            assert!(picked.windows(2).all(|w| w[0] < w[1]), "distinct, in order");
            assert!(picked.iter().all(|&i| i < n));
        }
        // The same stream draws the same set; another stream another (with 30 choose 8
        // sets, equal only by a 10⁻⁷ chance).
        assert_eq!(choose_working_set(&terrains, 8, 7), chosen);
        assert_ne!(choose_working_set(&terrains, 8, 8)[0], chosen[0]);
        // Size 0 is every sample.
        assert_eq!(
            choose_working_set(&terrains, 0, 7)[0],
            (0..30).collect::<Vec<_>>()
        );
        // Over many streams every sample of the first terrain is drawn (no index is
        // left out by the draw), each about 8/30 of the time.
        let mut counts = [0usize; 30];
        for seed in 0..3000 {
            for &i in &choose_working_set(&terrains, 8, seed)[0] {
                counts[i] += 1;
            }
        }
        assert!(
            counts.iter().all(|&c| (650..950).contains(&c)),
            "{counts:?}"
        );
    }
}
