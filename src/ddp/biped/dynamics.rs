//! The dynamics' linearization around a nominal trajectory: central finite differences
//! through restored snapshots (the default) or one-sided ones, or least squares on
//! noisy rollouts.

use anyhow::{Context, Result};
use rayon::prelude::*;

use crate::biped::{ACTION_DIM, STATE_DIM};
use crate::ddp::{
    Feedback, Linearization, Matrix, Rollout, Vector, central_differences, forward_differences,
};
use crate::seeds::{self, Purpose};

use super::problem::BipedProblem;
use super::steps::{Steps, action_of, state_of};

impl BipedProblem {
    /// `forward`: one-sided differences from the nominal step, else central ones.
    pub(super) fn finite_differences(
        &self,
        rollout: &Rollout<Steps>,
        forward: bool,
    ) -> Result<Vec<Linearization>> {
        (0..rollout.actions.len())
            .into_par_iter()
            .map_init(
                || self.simulator(),
                |sim, t| {
                    let sim = sim.as_mut().map_err(|e| anyhow::anyhow!("{e:#}"))?;
                    let snapshot = &rollout.aux.snapshots[t];
                    let (x, u) = (&rollout.states[t], &rollout.actions[t]);
                    let mut step = |x: &Vector, v: &Vector| -> Result<Vector> {
                        let u = self.torque(rollout, t, x, v);
                        sim.restore(snapshot);
                        sim.set_state(&state_of(x));
                        sim.step(&action_of(&u))?;
                        Ok(Vector::from_column_slice(&sim.state()))
                    };
                    if forward {
                        let nominal = step(x, u)?;
                        let fx = forward_differences(|x| step(x, u), x, &nominal, self.eps_state)?;
                        let fu = forward_differences(|u| step(x, u), u, &nominal, self.eps_action)?;
                        return Ok(Linearization { fx, fu });
                    }
                    let fx = central_differences(|x| step(x, u), x, self.eps_state)?;
                    let fu = central_differences(|u| step(x, u), u, self.eps_action)?;
                    Ok(Linearization { fx, fu })
                },
            )
            .collect::<Result<Vec<_>>>()
            .context("finite differences through the simulator")
    }

    pub(super) fn least_squares(
        &self,
        rollout: &Rollout<Steps>,
        count: usize,
        window: usize,
    ) -> Result<Vec<Linearization>> {
        let (n, m, h) = (STATE_DIM, ACTION_DIM, rollout.actions.len());
        let zeros_k = vec![Vector::zeros(m); h];
        let zeros_gain = vec![Matrix::zeros(m, n); h];
        // The nominal's offsets on top of the base feedback replay it exactly without
        // noise; with noise they explore around it.
        let law = Feedback {
            states: &rollout.states,
            actions: &rollout.actions,
            k: &zeros_k,
            gains: &zeros_gain,
            alpha: 0.0,
        };
        let stream = seeds::stream(seeds::DDP_SEED, Purpose::DdpDynamicsFit, 0);
        let trajs = self.noisy_rollouts(&law, count, stream)?;
        let dim = n + m + 1;
        let mut gram = vec![Matrix::zeros(dim, dim); h];
        let mut cross = vec![Matrix::zeros(dim, n); h];
        for tr in &trajs {
            let end = tr
                .outcome
                .failure
                .map_or(h, |f| f.1.min(h))
                .saturating_sub(1);
            for (s, v) in self.offsets(tr).iter().enumerate().take(end) {
                let x = Vector::from_column_slice(&tr.states[s]);
                let dx1 = Vector::from_column_slice(&tr.states[s + 1]) - &rollout.states[s + 1];
                let z = Vector::from_iterator(
                    dim,
                    (&x - &rollout.states[s])
                        .iter()
                        .chain((v - &rollout.actions[s]).iter())
                        .copied()
                        .chain([1.0]),
                );
                let zz = &z * z.transpose();
                let zy = &z * dx1.transpose();
                for t in s.saturating_sub(window)..=(s + window).min(h - 1) {
                    gram[t] += &zz;
                    cross[t] += &zy;
                }
            }
        }
        (0..h)
            .map(|t| {
                // A light ridge keeps directions the data never excited at zero.
                let scale = gram[t].diagonal().amax().max(1e-12);
                let regularized = &gram[t] + Matrix::identity(dim, dim) * (1e-6 * scale);
                let w = regularized
                    .cholesky()
                    .with_context(|| format!("least-squares fit at step {t} is singular"))?
                    .solve(&cross[t]);
                let wt = w.transpose();
                Ok(Linearization {
                    fx: wt.columns(0, n).into_owned(),
                    fu: wt.columns(n, m).into_owned(),
                })
            })
            .collect()
    }
}
