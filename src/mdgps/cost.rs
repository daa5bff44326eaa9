//! The C-step's cost: the return's quadratic expansion at every sample's `(x_t, u_t)`,
//! negated (a cost), moved to absolute coordinates and averaged over the samples at
//! each step (Berkeley GPS's `_eval_cost`). Steps from a sample's first failure on are
//! left out: the expansion of a fallen body says nothing about walking, and the
//! failure-aware return replaces them with a constant anyway.

use anyhow::{Result, ensure};
use nalgebra::{DMatrix, DVector};

use super::lqg::QuadraticCost;
use crate::biped::{ACTION_DIM, STATE_DIM};
use crate::rollout::Trajectory;
use crate::task::{self, RewardConfig, RewardExpansion};
use crate::terrain::Terrain;

/// The steps of `trajectory` before its first failure.
pub fn live_steps(trajectory: &Trajectory) -> usize {
    trajectory
        .outcome
        .failure
        .map_or(trajectory.len(), |(_, step)| step.min(trajectory.len()))
}

/// `ℓ(z) = ½ zᵀ C z + zᵀ c` for `z = [x; u]` with `−r ≈ ℓ + const` to second order
/// about `z̄`: `C = −H`, `c = −g + H z̄` for the reward's gradient `g` and Hessian `H`.
fn absolute(e: &RewardExpansion, x: &[f64], u: &[f64]) -> (DMatrix<f64>, DVector<f64>) {
    let (n, m) = (STATE_DIM, ACTION_DIM);
    let mut h = DMatrix::zeros(n + m, n + m);
    h.view_mut((0, 0), (n, n)).copy_from(&e.rxx);
    h.view_mut((n, n), (m, m)).copy_from(&e.ruu);
    let mut g = DVector::zeros(n + m);
    g.rows_mut(0, n).copy_from(&e.rx);
    g.rows_mut(n, m).copy_from(&e.ru);
    let z = DVector::from_iterator(n + m, x.iter().chain(u).copied());
    let c = -g + &h * z;
    (-h, c)
}

/// The averaged cost over `steps` steps of `samples` on `terrain`. A step where no
/// sample is alive takes the mean of the steps that have one (a zero cost would let the
/// C-step do anything there).
pub fn cost(
    samples: &[&Trajectory],
    steps: usize,
    reward: &RewardConfig,
    terrain: &Terrain,
) -> Result<QuadraticCost> {
    ensure!(!samples.is_empty(), "the cost needs at least one sample");
    let d = STATE_DIM + ACTION_DIM;
    let mut out = QuadraticCost {
        cm: Vec::with_capacity(steps),
        cv: Vec::with_capacity(steps),
    };
    let mut empty = Vec::new();
    for t in 0..steps {
        let alive: Vec<&&Trajectory> = samples
            .iter()
            .filter(|s| t < live_steps(s) && t < s.len())
            .collect();
        let (mut cm, mut cv) = (DMatrix::zeros(d, d), DVector::zeros(d));
        for s in &alive {
            let e = task::reward_expansion(reward, &s.states[t], &s.actions[t], terrain);
            let (c, v) = absolute(&e, &s.states[t], &s.actions[t]);
            cm += c;
            cv += v;
        }
        if alive.is_empty() {
            empty.push(t);
        } else {
            cm /= alive.len() as f64;
            cv /= alive.len() as f64;
        }
        out.cm.push(cm);
        out.cv.push(cv);
    }
    let live = steps - empty.len();
    ensure!(live > 0, "no sample is alive at any step");
    if !empty.is_empty() {
        let mean_cm = out.cm.iter().sum::<DMatrix<f64>>() / live as f64;
        let mean_cv = out.cv.iter().sum::<DVector<f64>>() / live as f64;
        for t in empty {
            out.cm[t] = mean_cm.clone();
            out.cv[t] = mean_cv.clone();
        }
    }
    Ok(out)
}

/// `cost` on `[x; h; u]` for `x` of `n` entries and `h` of `free` more that the return
/// does not read (the network's memory in the planned state): their rows and columns
/// are zero, so the cost of `[x; h; u]` is that of `[x; u]` whatever `h`.
pub fn with_free_states(cost: &QuadraticCost, n: usize, free: usize) -> QuadraticCost {
    if free == 0 {
        return cost.clone();
    }
    let d = cost.cv.first().map_or(n, |c| c.len());
    // Entry i of [x; u] is entry at(i) of [x; h; u].
    let at = |i: usize| if i < n { i } else { i + free };
    QuadraticCost {
        cm: cost
            .cm
            .iter()
            .map(|c| {
                let mut out = DMatrix::zeros(d + free, d + free);
                for (i, j) in (0..d).flat_map(|i| (0..d).map(move |j| (i, j))) {
                    out[(at(i), at(j))] = c[(i, j)];
                }
                out
            })
            .collect(),
        cv: cost
            .cv
            .iter()
            .map(|c| {
                let mut out = DVector::zeros(d + free);
                for i in 0..d {
                    out[at(i)] = c[i];
                }
                out
            })
            .collect(),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::rollout::Outcome;
    use crate::task::Failure;
    use crate::terrain::TerrainSpec;

    fn terrain() -> Terrain {
        Terrain::generate("cost-test", 3, TerrainSpec::default())
    }

    /// A trial of `len` steps from the initial pose, with velocities and torques that
    /// vary by step, failing at `failure`.
    fn trial(terrain: &Terrain, len: usize, failure: Option<usize>) -> Trajectory {
        let start = task::initial_state(terrain);
        let states: Vec<_> = (0..=len)
            .map(|t| {
                let mut s = start;
                for (k, v) in s.iter_mut().enumerate() {
                    *v += 0.01 * ((t * 31 + k * 7) as f64).sin();
                }
                s
            })
            .collect();
        let actions = (0..len)
            .map(|t| std::array::from_fn(|k| 80.0 * ((t * 13 + k * 5) as f64).cos()))
            .collect();
        trial_along(&terrain.name, states, actions, failure)
    }

    /// A trial on `terrain` along `states` and `actions`, failing at step `failure`: what
    /// the C-step's fits read, the rest empty.
    pub(crate) fn trial_along(
        terrain: &str,
        states: Vec<[f64; STATE_DIM]>,
        actions: Vec<[f64; ACTION_DIM]>,
        failure: Option<usize>,
    ) -> Trajectory {
        let len = actions.len();
        Trajectory {
            terrain: terrain.into(),
            noise_seed: 0,
            control_dt: 0.01,
            features: vec![[0.0; crate::task::FEATURE_DIM]; len],
            actions,
            rewards: vec![0.0; len],
            foot_contacts: vec![[true, true]; len],
            outcome: Outcome {
                success: failure.is_none(),
                failure: failure.map(|s| (Failure::TrunkTilt, s)),
                distance: 0.0,
                mean_speed: 0.0,
            },
            states,
        }
    }

    fn model(cost: &QuadraticCost, t: usize, z: &DVector<f64>) -> f64 {
        0.5 * (z.transpose() * &cost.cm[t] * z)[(0, 0)] + z.dot(&cost.cv[t])
    }

    fn z_of(x: &[f64], u: &[f64]) -> DVector<f64> {
        DVector::from_iterator(STATE_DIM + ACTION_DIM, x.iter().chain(u).copied())
    }

    #[test]
    fn the_cost_model_changes_as_the_negated_reward_does() {
        // One sample: the model's differences are the reward's, exactly in the torques
        // and velocities (their terms are quadratic), to first order in the positions.
        let terrain = terrain();
        let s = trial(&terrain, 4, None);
        let reward = RewardConfig::default();
        let cost = cost(&[&s], 4, &reward, &terrain).unwrap();
        for t in 0..4 {
            let (x, u) = (s.states[t], s.actions[t]);
            let r =
                |x: &[f64; STATE_DIM], u: &[f64; ACTION_DIM]| task::reward(&reward, x, u, &terrain);
            let base = model(&cost, t, &z_of(&x, &u));
            // Torques and velocities: large moves, exact.
            let (mut x2, mut u2) = (x, u);
            u2[0] += 50.0;
            u2[4] -= 30.0;
            x2[crate::biped::NQ] += 0.4;
            x2[crate::biped::NQ + 3] -= 1.0;
            let want = -(r(&x2, &u2) - r(&x, &u));
            let got = model(&cost, t, &z_of(&x2, &u2)) - base;
            assert!(
                (got - want).abs() < 1e-9 * want.abs().max(1.0),
                "step {t}: {got} vs {want}"
            );
            // Positions: a small move, to first order.
            for j in [1, 2, 5] {
                let mut x3 = x;
                x3[j] += 1e-6;
                let want = -(r(&x3, &u) - r(&x, &u));
                let got = model(&cost, t, &z_of(&x3, &u)) - base;
                assert!(
                    (got - want).abs() < 1e-3 * want.abs().max(1e-6),
                    "step {t}, q{j}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn steps_after_a_failure_leave_the_average_and_a_step_with_none_alive_takes_the_mean() {
        let terrain = terrain();
        let reward = RewardConfig::default();
        let (whole, fell) = (trial(&terrain, 6, None), trial(&terrain, 6, Some(3)));
        let alone = cost(&[&whole], 6, &reward, &terrain).unwrap();
        let both = cost(&[&whole, &fell], 6, &reward, &terrain).unwrap();
        for t in 3..6 {
            assert_eq!(both.cm[t], alone.cm[t], "step {t}");
            assert_eq!(both.cv[t], alone.cv[t], "step {t}");
        }
        // Before the fall, both count: here the two samples are the same trial.
        assert!((&both.cv[1] - &alone.cv[1]).amax() < 1e-12);
        let only_fallen = cost(&[&fell], 6, &reward, &terrain).unwrap();
        let mean = (0..3)
            .map(|t| only_fallen.cv[t].clone())
            .sum::<DVector<f64>>()
            / 3.0;
        assert!((&only_fallen.cv[5] - mean).amax() < 1e-9);
        let at_once = trial(&terrain, 6, Some(0));
        assert!(cost(&[&at_once], 6, &reward, &terrain).is_err());
    }

    #[test]
    fn free_states_cost_nothing_and_leave_the_cost_of_the_rest() {
        let terrain = terrain();
        let s = trial(&terrain, 3, None);
        let biped = cost(&[&s], 3, &RewardConfig::default(), &terrain).unwrap();
        let free = 4;
        let padded = with_free_states(&biped, STATE_DIM, free);
        for t in 0..3 {
            let (x, u) = (s.states[t], s.actions[t]);
            let with = |h: f64| {
                DVector::from_iterator(
                    STATE_DIM + free + ACTION_DIM,
                    x.iter()
                        .copied()
                        .chain(std::iter::repeat_n(h, free))
                        .chain(u.iter().copied()),
                )
            };
            let want = model(&biped, t, &z_of(&x, &u));
            for h in [0.0, 3.0, -40.0] {
                let got = model(&padded, t, &with(h));
                assert!(
                    (got - want).abs() < 1e-9 * want.abs().max(1.0),
                    "{got} vs {want}"
                );
            }
        }
    }
}
