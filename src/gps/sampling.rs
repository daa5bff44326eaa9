//! Where GPS's samples come from: steps 1–2 of Algorithm 1 (DDP's distributions and the
//! guiding samples drawn from them) and the on-policy samples of each policy that joins
//! the mixture, and the adaptive guiding samples DDP draws against a policy; a resume
//! draws them all again from the checkpoints, saved distributions and seeds.

use std::sync::Arc;

use anyhow::{Context, Result};
use rayon::prelude::*;

use super::run_state::{RunDir, RunState, SampledPolicy};
use super::samples::{Guiding, SampleSet};
use super::setup::{Progress, Setup, snapshot};
use crate::ddp::biped::{
    DdpSettings, PolicyPrior, adapt, cached_distribution_unless_busy, cached_guiding_samples,
    guiding_samples,
};
use crate::ddp::{DdpConfig, LinearGaussian};
use crate::policy::{InferencePolicy, Policy, PolicyController};
use crate::rollout::{Trajectory, run_trial};
use crate::seeds::{self, Purpose};
use crate::terrain::Terrain;

/// DDP (from the cache when present) and its guiding samples on every training terrain.
/// A terrain another run is computing DDP on right now is left for last, so that runs
/// started together share the work.
pub fn guiding_set(setup: &Setup) -> Result<SampleSet> {
    let progress = Progress::new(setup.train.len() as u64, "DDP");
    let mut out: Vec<Option<Guiding>> = setup.train.iter().map(|_| None).collect();
    for wait in [false, true] {
        for (g, terrain) in setup.train.iter().enumerate() {
            if out[g].is_none() {
                out[g] = guiding_on(setup, terrain, wait, &progress)?;
            }
        }
    }
    progress.finish();
    let out = out.into_iter().map(|g| g.expect("every terrain")).collect();
    Ok(SampleSet::new(out, setup.config.steps)
        .with_absorbing_failures(setup.rollout.reward.failure_aware))
}

/// DDP's distribution on `terrain` (cached, or computed here, or, with `wait`, waited
/// for while another run computes it; without, none then) and its guiding samples.
fn guiding_on(
    setup: &Setup,
    terrain: &Arc<Terrain>,
    wait: bool,
    progress: &Progress,
) -> Result<Option<Guiding>> {
    progress.set_message(format!("DDP {}", terrain.name));
    let config = &setup.config;
    let poll = || {
        cached_distribution_unless_busy(
            terrain,
            setup.gait,
            setup.sim,
            &setup.rollout,
            &config.ddp,
            &setup.cache_dir,
            |_| crate::io::kill_point("DDP iteration"),
        )
    };
    // While another run computes this terrain: wait for it, or go on to the next.
    let found = if wait {
        Some(crate::io::wait_for(poll)?)
    } else {
        poll()?
    };
    let Some((dist, _, cached)) = found else {
        return Ok(None);
    };
    if !cached {
        progress.println(format!("DDP on {} computed and cached", terrain.name));
    }
    let (samples, _) = cached_guiding_samples(
        &dist,
        terrain,
        &setup.sim,
        &setup.rollout,
        config.gps.guiding_samples,
        setup.stream(Purpose::GuidingSamples, 0),
        &setup.cache_dir,
    )
    .with_context(|| format!("guiding samples on {}", terrain.name))?;
    progress.inc();
    Ok(Some((terrain.clone(), dist, samples)))
}

/// How many on-policy samples a draw takes on each training terrain: `on_policy_samples`
/// on every one, or, while a curriculum leaves some inactive, the same total spread
/// over the active ones.
fn sample_counts(setup: &Setup, active: &[bool]) -> Vec<usize> {
    let per_terrain = setup.config.gps.on_policy_samples;
    super::curriculum::spread(per_terrain * active.len(), active)
}

/// `counts[g]` trials of `policy` on training terrain `g`, trial `j` of `stream` (a
/// sample whose simulation blows up is left out, with a warning).
fn draw_policy_samples(
    setup: &Setup,
    policy: &Policy,
    stream: u64,
    counts: &[usize],
) -> Result<Vec<Vec<Trajectory>>> {
    let inference = InferencePolicy::new(&snapshot(policy, &setup.eval_device));
    let progress = Progress::new(counts.iter().sum::<usize>() as u64, "sampling");
    let trials = |(terrain, &count): (&Arc<Terrain>, &usize)| -> Vec<Trajectory> {
        let runs: Vec<Result<Trajectory>> = (0..count)
            .into_par_iter()
            .map(|j| {
                let seed = seeds::trial(stream, &terrain.name, j);
                let mut controller =
                    PolicyController::new(&inference, true, seeds::controller(seed));
                let r = run_trial(terrain, &setup.sim, &mut controller, &setup.rollout, seed);
                progress.inc();
                r
            })
            .collect();
        let mut kept = Vec::new();
        for r in runs {
            match r {
                Ok(t) => kept.push(t),
                Err(e) => {
                    progress.println(format!("warning: an on-policy sample was dropped: {e:#}"))
                }
            }
        }
        kept
    };
    let out = setup.train.iter().zip(counts).map(trials).collect();
    progress.finish();
    Ok(out)
}

/// Draws on-policy samples of `policy` (saved as `checkpoint`) on every training
/// terrain, adds it to the mixture and records it in the state; returns the samples'
/// outcomes (trajectories without their steps).
pub fn add_policy_samples(
    setup: &Setup,
    set: &mut SampleSet,
    state: &mut RunState,
    policy: &Policy,
    checkpoint: &str,
    stream: u64,
) -> Result<Vec<Trajectory>> {
    let fresh = draw_policy_samples(setup, policy, stream, &sample_counts(setup, &set.active))?;
    let outcomes: Vec<Trajectory> = fresh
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
    let active = set.active_count();
    state.sampled.push(SampledPolicy {
        checkpoint: checkpoint.to_string(),
        seed: stream,
        guiding: None,
        terrains: (active < set.terrains.len()).then_some(active),
    });
    Ok(outcomes)
}

/// `count` guiding samples of each terrain's distribution (`dists[g]` on terrain `g`).
fn draw_guiding_samples(
    setup: &Setup,
    dists: &[LinearGaussian],
    count: usize,
    stream: u64,
) -> Result<Vec<Vec<Trajectory>>> {
    setup
        .train
        .iter()
        .zip(dists)
        .map(|(terrain, dist)| {
            guiding_samples(dist, terrain, &setup.sim, &setup.rollout, count, stream)
                .with_context(|| format!("guiding samples on {}", terrain.name))
        })
        .collect()
}

/// Adaptive guiding samples (GPS 2013) for GPS iteration `k`: DDP again on every
/// training terrain from its latest distribution, rewarded also by `λ log π` of
/// `policy` (saved as `checkpoint`); the new distributions are written to the run's
/// directory before the state names them, and their samples join the set as one new
/// source. Returns the new samples' success fraction.
pub fn add_adaptive_guiding(
    setup: &Setup,
    run: &RunDir,
    set: &mut SampleSet,
    state: &mut RunState,
    policy: &Policy,
    checkpoint: &str,
    k: usize,
) -> Result<f64> {
    let gps = &setup.config.gps;
    let prior = PolicyPrior {
        policy: Arc::new(InferencePolicy::new(&snapshot(policy, &setup.eval_device))),
        weight: gps.adaptive_weight,
    };
    let settings = DdpSettings {
        solver: DdpConfig {
            iterations: gps.adaptive_ddp_iterations,
            ..setup.config.ddp.solver
        },
        robust_trials: gps.adaptive_robust_trials,
        ..setup.config.ddp
    };
    let name = format!("guiding-{k:03}");
    let dir = run.guiding_dir(&name);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let progress = Progress::new(setup.train.len() as u64, "adaptive DDP");
    let mut dists = Vec::with_capacity(setup.train.len());
    for (terrain, ts) in setup.train.iter().zip(&set.terrains) {
        progress.set_message(format!("adaptive DDP {}", terrain.name));
        let latest = ts
            .guiding
            .last()
            .expect("every terrain has a DDP distribution");
        let adapted = adapt(
            latest,
            terrain,
            setup.gait,
            setup.sim,
            setup.rollout.reward,
            &settings,
            Some(prior.clone()),
            |_| crate::io::kill_point("adaptive DDP iteration"),
        )
        .with_context(|| format!("adaptive DDP on {}", terrain.name))?;
        adapted
            .dist
            .save(&dir.join(format!("{}.json", terrain.name)))?;
        dists.push(adapted.dist);
        progress.inc();
    }
    progress.finish();
    let stream = setup.stream(Purpose::GuidingSamples, k);
    let fresh = draw_guiding_samples(setup, &dists, gps.adaptive_samples, stream)?;
    let success = success_fraction(fresh.iter().flatten());
    set.add_guiding(dists, fresh, &setup.eval_device)?;
    state.sampled.push(SampledPolicy {
        checkpoint: checkpoint.to_string(),
        seed: stream,
        guiding: Some(name),
        terrains: None,
    });
    Ok(success)
}

/// Rebuilds the sample set of an interrupted run from its checkpoints and seeds, each
/// policy's samples drawn on the terrains that were active when it drew them; then
/// activates the terrains of the state's curriculum stage.
pub fn replay(setup: &Setup, run: &RunDir, set: &mut SampleSet, state: &RunState) -> Result<()> {
    let order = state.curriculum.as_ref().map(|c| c.order.as_slice());
    let all: Vec<String> = set
        .terrains
        .iter()
        .map(|t| t.terrain.name.clone())
        .collect();
    let first = |n: Option<usize>| -> Result<Vec<String>> {
        Ok(match (n, order) {
            (None, _) => all.clone(),
            (Some(n), Some(order)) if n <= order.len() => order[..n].to_vec(),
            (Some(n), _) => anyhow::bail!(
                "state.json: a sampled policy drew on {n} curriculum terrains, but the state has no curriculum order that long"
            ),
        })
    };
    for source in &state.sampled {
        set.activate(&first(source.terrains)?)?;
        if let Some(name) = &source.guiding {
            let dir = run.guiding_dir(name);
            let dists = setup
                .train
                .iter()
                .map(|t| LinearGaussian::load(&dir.join(format!("{}.json", t.name))))
                .collect::<Result<Vec<_>>>()?;
            let count = setup.config.gps.adaptive_samples;
            let fresh = draw_guiding_samples(setup, &dists, count, source.seed)?;
            set.add_guiding(dists, fresh, &setup.eval_device)?;
            continue;
        }
        let policy = run.load_policy(&source.checkpoint, &setup.device)?;
        let counts = sample_counts(setup, &set.active);
        let fresh = draw_policy_samples(setup, &policy, source.seed, &counts)?;
        set.add_policy(
            snapshot(&policy, &setup.eval_device),
            fresh,
            &setup.eval_device,
        )?;
    }
    match (&state.curriculum, &setup.config.gps.curriculum) {
        (Some(now), Some(curriculum)) => set.activate(now.active(curriculum)),
        _ => set.activate(&all),
    }
}

/// The fraction of samples that succeeded (0 for none).
pub fn success_fraction<'a>(samples: impl Iterator<Item = &'a Trajectory>) -> f64 {
    let (mut ok, mut n) = (0usize, 0usize);
    for s in samples {
        n += 1;
        ok += usize::from(s.outcome.success);
    }
    if n == 0 { 0.0 } else { ok as f64 / n as f64 }
}

/// What adaptive guiding pulls DDP toward: the policy's Gaussian (here, where GPS
/// pairs the two, so that the policies need not know DDP).
impl crate::ddp::biped::ActionPrior for InferencePolicy {
    fn initial_memory(&self) -> nalgebra::DVector<f64> {
        self.initial_state()
    }

    fn mean(
        &self,
        features: &crate::task::Features,
        memory: &mut nalgebra::DVector<f64>,
    ) -> crate::biped::Action {
        InferencePolicy::mean(self, features, memory)
    }

    fn torque_std(&self) -> crate::biped::Action {
        InferencePolicy::torque_std(self)
    }
}
