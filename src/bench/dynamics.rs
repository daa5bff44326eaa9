//! `bench dynamics`: how well each linear model of the dynamics predicts one step of a
//! noisy rollout's deviation from the nominal, on held-out rollouts.

use anyhow::Result;

use super::demonstration;
use crate::seeds;

pub fn dynamics(terrain: &str, train: usize, test: usize, window: usize) -> Result<()> {
    use crate::ddp::biped::DdpSettings;
    use crate::ddp::{Feedback, Linearization, Matrix, Problem, Vector};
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
    let deviations = |trajs: &[crate::rollout::Trajectory]| -> Vec<Vec<(Vector, Vector, Vector)>> {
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
