//! Tunes the SIMBICON gait by a (1+λ) evolution strategy on generated terrains that
//! are neither the training nor the test terrains, and writes the best gait found.
//! The committed `experiments/simbicon.toml` came from this command.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Parser;
use gps_biped::evaluation::evaluate;
use gps_biped::rollout::RolloutConfig;
use gps_biped::simbicon::{Gait, Simbicon};
use gps_biped::simulator::SimConfig;
use gps_biped::terrain::{Terrain, TerrainSpec};
use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};
use rand_distr::StandardNormal;

#[derive(Parser, Debug)]
#[command(about = "Tune the SIMBICON gait on generated terrains")]
struct Args {
    #[command(flatten)]
    data: gps_biped::cli::DataDir,
    /// Starting gait.
    #[arg(long)]
    gait: Option<PathBuf>,
    /// Where to write the best gait.
    #[arg(long, default_value = "runs/simbicon-tuned.toml")]
    out: PathBuf,
    /// Generations of the evolution strategy.
    #[arg(long, default_value_t = 40)]
    generations: usize,
    /// Candidates per generation.
    #[arg(long, default_value_t = 8)]
    lambda: usize,
    /// Number of generated terrains (seeds 5000, 5001, …).
    #[arg(long, default_value_t = 12)]
    terrains: u64,
    /// Trials per terrain.
    #[arg(long, default_value_t = 2)]
    trials: usize,
    /// Relative step size.
    #[arg(long, default_value_t = 0.08)]
    sigma: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// The tuned numbers: a pointer into the gait, the scale of a unit step, and bounds.
/// The ankle gains are capped: the control step holds torques for 10 ms, and a stiffer
/// servo on a 1 kg foot that lifts off the ground chatters between its torque limits.
fn params(g: &mut Gait) -> Vec<(&mut f64, f64, f64, f64)> {
    let Gait {
        states: [s0, s1],
        gains,
        slope,
        speed,
        blend,
        touchdown_ahead,
        ..
    } = g;
    let free = f64::INFINITY;
    let state_triggered = s0.hip_ahead.is_some();
    let mut params = vec![
        match (&mut s0.duration, &mut s0.hip_ahead) {
            (Some(duration), _) => (duration, 0.03, 0.1, 0.5),
            (None, Some(ahead)) => (ahead, 0.03, -0.1, 0.5),
            (None, None) => unreachable!("a loaded gait has a way to end state 0"),
        },
        (&mut s0.cv, 0.05, -free, free),
        (&mut s0.cd, 0.1, -free, free),
        (&mut s1.cd, 0.2, -free, free),
        (&mut s1.cv, 0.05, -free, free),
        (&mut s0.torso, 0.02, -free, free),
        (&mut s1.torso, 0.02, -free, free),
        (&mut s0.swing_hip, 0.05, -free, free),
        (&mut s1.swing_hip, 0.05, -free, free),
        (&mut s0.swing_knee, 0.1, -free, free),
        (&mut s1.swing_knee, 0.05, -free, free),
        (&mut s0.swing_ankle, 0.05, -free, free),
        (&mut s1.swing_ankle, 0.05, -free, free),
        (&mut s0.stance_knee, 0.03, -free, free),
        (&mut s1.stance_knee, 0.03, -free, free),
        (&mut s0.stance_ankle, 0.05, -free, free),
        (&mut s1.stance_ankle, 0.05, -free, free),
        (&mut gains.torso.kp, 30.0, 0.0, free),
        (&mut gains.torso.kd, 3.0, 0.0, free),
        (&mut gains.swing_hip.kp, 30.0, 0.0, free),
        (&mut gains.swing_hip.kd, 3.0, 0.0, free),
        (&mut gains.knee.kp, 30.0, 0.0, free),
        (&mut gains.knee.kd, 3.0, 0.0, free),
        (&mut gains.stance_ankle.kp, 15.0, 0.0, 150.0),
        (&mut gains.stance_ankle.kd, 0.3, 0.0, 3.0),
        (&mut gains.swing_ankle.kp, 5.0, 0.0, 40.0),
        (&mut gains.swing_ankle.kd, 0.2, 0.0, 1.5),
        (&mut slope.look_ahead, 0.05, 0.0, 1.0),
        (&mut slope.torso, 0.1, -free, free),
        (&mut slope.swing_hip, 0.1, -free, free),
        (&mut slope.swing_knee, 0.2, -free, free),
        (&mut slope.stance_ankle, 0.1, -free, free),
        (&mut speed.torso, 0.05, -free, free),
    ];
    if state_triggered {
        // The state-triggered machine: how smooth the switch is, and when a touchdown
        // counts.
        params.push((blend, 0.02, 0.0, 0.3));
        if let Some(ahead) = touchdown_ahead.as_mut() {
            params.push((ahead, 0.02, -0.3, 0.5));
        }
    }
    params
}

fn score(gait: &Gait, terrains: &[Arc<Terrain>], trials: usize) -> Result<(f64, f64, f64)> {
    if gait.validate().is_err() {
        return Ok((f64::NEG_INFINITY, 0.0, 0.0));
    }
    let sim = SimConfig::default();
    let rollout = RolloutConfig {
        stop_at_failure: true,
        ..RolloutConfig::default()
    };
    let (report, trajs) = evaluate(
        terrains,
        |t| Simbicon::new(*gait, t.clone()),
        trials,
        &sim,
        &rollout,
        17,
    )?;
    let survived: f64 = trajs
        .iter()
        .map(|t| t.len() as f64 / rollout.steps as f64)
        .sum::<f64>()
        / trajs.len() as f64;
    let speed: f64 = trajs.iter().map(|t| t.outcome.mean_speed).sum::<f64>() / trajs.len() as f64;
    // Mostly survival and success; then the paper's speed; a little of the reward per
    // step, which prefers gaits that do not waste torque.
    let reward_per_step = trajs
        .iter()
        .map(|t| t.total_reward() / t.len().max(1) as f64)
        .sum::<f64>()
        / trajs.len() as f64;
    Ok((
        survived + report.success_rate - 2.0 * (speed - 1.2).abs() + 0.01 * reward_per_step,
        report.success_rate,
        speed,
    ))
}

fn run(args: Args) -> Result<()> {
    args.data.apply()?;
    let mut best = Gait::load(&match &args.gait {
        Some(path) => path.clone(),
        None => Gait::default_path()?,
    })?;
    let terrains: Vec<Arc<Terrain>> = (0..args.terrains)
        .map(|k| {
            Arc::new(Terrain::generate(
                format!("tune-{k}"),
                5000 + k,
                TerrainSpec::default(),
            ))
        })
        .collect();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(args.seed);
    let (mut best_score, sr, sp) = score(&best, &terrains, args.trials)?;
    eprintln!("start: score {best_score:.3} success {sr:.2} speed {sp:.3}");
    for generation in 0..args.generations {
        let mut improved = false;
        for _ in 0..args.lambda {
            let mut cand = best;
            for (p, scale, lo, hi) in params(&mut cand) {
                let z: f64 = rng.sample(StandardNormal);
                *p = (*p + args.sigma * scale * z / 0.08).clamp(lo, hi);
            }
            let (s, sr, sp) = score(&cand, &terrains, args.trials)?;
            if s > best_score {
                best_score = s;
                best = cand;
                improved = true;
                eprintln!("gen {generation}: score {s:.3} success {sr:.2} speed {sp:.3}");
            }
        }
        if improved {
            let text = toml::to_string_pretty(&best)?;
            gps_biped::io::write_atomic(&args.out, text.as_bytes())
                .with_context(|| format!("cannot write {}", args.out.display()))?;
        }
    }
    println!(
        "{}",
        serde_json::json!({"score": best_score, "out": args.out})
    );
    Ok(())
}

fn main() -> ExitCode {
    gps_biped::cli::exit_quietly_on_closed_pipe();
    gps_biped::cli::finish(run(Args::parse()))
}
