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
    // The nominal's score, which each iteration computes once and its candidates must
    // beat: the demonstration's law, as DDP's first iteration scores it.
    let (m, n) = (demo.actions[0].len(), demo.states[0].len());
    let no_step = vec![crate::ddp::Vector::zeros(m); demo.actions.len()];
    let open_loop = vec![crate::ddp::Matrix::zeros(m, n); demo.actions.len()];
    let nominal = Feedback {
        states: &demo.states,
        actions: &demo.actions,
        k: &no_step,
        gains: &open_loop,
        alpha: 0.0,
    };
    let t = Instant::now();
    let to_beat = problem.score(&nominal, &demo, 0)?;
    let nominal_score = t.elapsed().as_secs_f64();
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
        // What the line search does with a candidate whose noiseless return rose: its
        // noisy trials against the nominal's score, stopping once it cannot keep the
        // nominal's successes.
        problem.score_if_better(&law, &candidate, 0, &to_beat)?;
        let t4 = Instant::now();
        phases.push([t1 - t0, t2 - t1, t3 - t2, t4 - t3].map(|d| d.as_secs_f64()));
    }
    phases.sort_by(|a, b| a.iter().sum::<f64>().total_cmp(&b.iter().sum::<f64>()));
    let [lin, back, fwd, score] = phases[phases.len() / 2];
    let total = lin + back + fwd + score;
    println!(
        "one DDP iteration ({} steps, {} threads): linearize {lin:.2} s, backward {back:.3} s, forward {fwd:.3} s, the candidate's noisy score {score:.2} s; {total:.2} s with one line-search step (and the nominal's own noisy score, once an iteration: {nominal_score:.2} s)",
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
            "nominal_score_seconds": nominal_score,
            "iteration_seconds": total,
        })
    );
    Ok(())
}
