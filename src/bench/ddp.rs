//! `bench ddp`: one DDP iteration on the biped, phase by phase.

use std::time::Instant;

use anyhow::Result;

use super::demonstration;
use crate::rollout::RolloutConfig;

pub fn ddp(terrain: &str, repeats: usize, forward_differences: bool) -> Result<()> {
    use crate::ddp::biped::DynamicsModel;
    use crate::ddp::{Feedback, Problem, backward_pass};
    anyhow::ensure!(repeats > 0, "--repeats must be at least 1");
    let (mut problem, demo) = demonstration(terrain)?;
    if forward_differences {
        problem.dynamics = DynamicsModel::ForwardDifferences;
    }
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
            "dynamics": problem.dynamics,
            "linearize_seconds": lin,
            "backward_seconds": back,
            "forward_seconds": fwd,
            "score_seconds": score,
            "iteration_seconds": total,
        })
    );
    Ok(())
}
