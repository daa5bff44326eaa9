//! Where GPS's samples come from: steps 1–2 of Algorithm 1 (DDP's distributions and the
//! guiding samples drawn from them) and the on-policy samples of each policy that joins
//! the mixture, which a resume draws again from the checkpoints and seeds.

use std::sync::Arc;

use anyhow::{Context, Result};
use rayon::prelude::*;

use super::run_state::{RunDir, RunState, SampledPolicy};
use super::samples::{Guiding, SampleSet};
use super::setup::{Progress, Setup, snapshot};
use crate::ddp::biped::{cached_distribution, guiding_samples};
use crate::policy::{InferencePolicy, Policy, PolicyController};
use crate::rollout::{Trajectory, run_trial};
use crate::seeds::{self, Purpose};
use crate::terrain::Terrain;

/// DDP (from the cache when present) and its guiding samples on every training terrain.
pub fn guiding_set(setup: &Setup) -> Result<SampleSet> {
    let progress = Progress::new(setup.train.len() as u64, "DDP");
    let mut out: Vec<Guiding> = Vec::new();
    for terrain in &setup.train {
        progress.set_message(format!("DDP {}", terrain.name));
        let (dist, _, cached) = cached_distribution(
            terrain,
            setup.gait,
            setup.sim,
            &setup.rollout,
            &setup.config.ddp,
            &setup.cache_dir,
            |_| crate::io::kill_point("DDP iteration"),
        )?;
        if !cached {
            progress.println(format!("DDP on {} computed and cached", terrain.name));
        }
        let samples = guiding_samples(
            &dist,
            terrain,
            &setup.sim,
            &setup.rollout,
            setup.config.gps.guiding_samples,
            setup.stream(Purpose::GuidingSamples, 0),
        )
        .with_context(|| format!("guiding samples on {}", terrain.name))?;
        out.push((terrain.clone(), dist, samples));
        progress.inc();
    }
    progress.finish();
    Ok(SampleSet::new(out, setup.config.steps))
}

/// `on_policy_samples` trials of `policy` per training terrain, trial `j` of `stream`
/// (a sample whose simulation blows up is left out, with a warning).
fn draw_policy_samples(
    setup: &Setup,
    policy: &Policy,
    stream: u64,
) -> Result<Vec<Vec<Trajectory>>> {
    let inference = InferencePolicy::new(&snapshot(policy, &setup.eval_device));
    let count = setup.config.gps.on_policy_samples;
    let progress = Progress::new((setup.train.len() * count) as u64, "sampling");
    let trials = |terrain: &Arc<Terrain>| -> Vec<Trajectory> {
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
    let out = setup.train.iter().map(trials).collect();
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
    let fresh = draw_policy_samples(setup, policy, stream)?;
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
    state.sampled.push(SampledPolicy {
        checkpoint: checkpoint.to_string(),
        seed: stream,
    });
    Ok(outcomes)
}

/// Rebuilds the sample set of an interrupted run from its checkpoints and seeds.
pub fn replay(setup: &Setup, run: &RunDir, set: &mut SampleSet, state: &RunState) -> Result<()> {
    for source in &state.sampled {
        let policy = run.load_policy(&source.checkpoint, &setup.device)?;
        let fresh = draw_policy_samples(setup, &policy, source.seed)?;
        set.add_policy(
            snapshot(&policy, &setup.eval_device),
            fresh,
            &setup.eval_device,
        )?;
    }
    Ok(())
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
