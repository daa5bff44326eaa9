//! The maximum-entropy result of DDP: the time-varying linear-Gaussian controller
//! `p(u_t | x_t) = N(û_t + K_t (x_t − x̂_t), Σ_t)`, `Σ_t = T · (−Q_uu)⁻¹` for a temperature T,
//! optionally on top of the demonstrator's own torques: `p(u_t | x_{1:t}) =
//! N(S(x_{1:t}) + û_t + K_t (x_t − x̂_t), Σ_t)` with S SIMBICON, its state machine switching
//! on the trajectory itself. Both are densities of a sample given its history, which is
//! all importance sampling needs.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, ensure};
use nalgebra::{DMatrix, DVector};
use rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::{Gains, Matrix, Rollout};
use crate::biped::{ACTION_DIM, Action};
use crate::rollout::{Controller, Observation, Trajectory};
use crate::simbicon::{Gait, Simbicon};
use crate::terrain::Terrain;

/// A linear-Gaussian trajectory distribution, stored row-major so it serializes plainly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinearGaussian {
    pub state_dim: usize,
    pub action_dim: usize,
    /// Nominal states x̂_t, one per step.
    pub states: Vec<Vec<f64>>,
    /// Nominal actions û_t.
    pub actions: Vec<Vec<f64>>,
    /// Feedback gains K_t, `action_dim × state_dim`, row-major.
    pub gains: Vec<Vec<f64>>,
    /// Lower Cholesky factors of Σ_t, `action_dim × action_dim`, row-major.
    pub cov_chol: Vec<Vec<f64>>,
    /// The demonstrator whose torques the law adds to, if any: then `actions` and the
    /// gains are offsets from SIMBICON's torques.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub demonstrator: Option<Gait>,
}

fn row_major(m: &Matrix) -> Vec<f64> {
    (0..m.nrows())
        .flat_map(|i| (0..m.ncols()).map(move |j| m[(i, j)]))
        .collect()
}

impl LinearGaussian {
    /// Builds the distribution around a DDP solution's nominal trajectory.
    pub fn from_solution<A>(rollout: &Rollout<A>, gains: &Gains, temperature: f64) -> Result<Self> {
        ensure!(
            temperature > 0.0 && temperature.is_finite(),
            "temperature must be positive"
        );
        let horizon = rollout.actions.len();
        let n = rollout.states[0].len();
        let m = rollout.actions[0].len();
        let mut cov_chol = Vec::with_capacity(horizon);
        for (t, quu) in gains.q_uu.iter().enumerate() {
            let chol = (-quu)
                .cholesky()
                .with_context(|| format!("Q_uu is not negative definite at step {t}"))?;
            let cov = chol.inverse() * temperature;
            let l = cov
                .cholesky()
                .with_context(|| format!("covariance is not positive definite at step {t}"))?
                .l();
            cov_chol.push(row_major(&l));
        }
        let dist = Self {
            state_dim: n,
            action_dim: m,
            states: rollout.states[..horizon]
                .iter()
                .map(|x| x.as_slice().to_vec())
                .collect(),
            actions: rollout
                .actions
                .iter()
                .map(|u| u.as_slice().to_vec())
                .collect(),
            gains: gains.gains.iter().map(row_major).collect(),
            cov_chol,
            demonstrator: None,
        };
        dist.validate()?;
        Ok(dist)
    }

    pub fn horizon(&self) -> usize {
        self.actions.len()
    }

    fn validate(&self) -> Result<()> {
        let (n, m, h) = (self.state_dim, self.action_dim, self.horizon());
        ensure!(
            self.states.len() == h && self.gains.len() == h && self.cov_chol.len() == h,
            "inconsistent horizon"
        );
        for t in 0..h {
            ensure!(
                self.states[t].len() == n
                    && self.actions[t].len() == m
                    && self.gains[t].len() == m * n
                    && self.cov_chol[t].len() == m * m,
                "inconsistent dimensions at step {t}"
            );
        }
        let all = self
            .states
            .iter()
            .chain(&self.actions)
            .chain(&self.gains)
            .chain(&self.cov_chol);
        ensure!(
            all.flatten().all(|v| v.is_finite()),
            "the distribution contains a non-finite number"
        );
        for (t, l) in self.cov_chol.iter().enumerate() {
            ensure!(
                (0..m).all(|i| l[i * m + i] > 0.0),
                "covariance factor at step {t} is singular"
            );
        }
        Ok(())
    }

    pub(crate) fn gain(&self, t: usize) -> DMatrix<f64> {
        DMatrix::from_row_slice(self.action_dim, self.state_dim, &self.gains[t])
    }

    fn chol(&self, t: usize) -> DMatrix<f64> {
        DMatrix::from_row_slice(self.action_dim, self.action_dim, &self.cov_chol[t])
    }

    /// Σ_t, the action covariance at step t.
    pub fn cov(&self, t: usize) -> DMatrix<f64> {
        let l = self.chol(t);
        &l * l.transpose()
    }

    /// The same distribution with its mean at step t moved by `G_t x + g_t`
    /// (`change[t] = (G_t, g_t)`), its nominal states and covariances kept: the C-step's
    /// change of a law, applied to it.
    pub fn with_mean_change(&self, change: &[(DMatrix<f64>, DVector<f64>)]) -> Result<Self> {
        ensure!(
            change.len() == self.horizon(),
            "a change of {} steps for a law of {}",
            change.len(),
            self.horizon()
        );
        let mut moved = self.clone();
        for (t, (g, offset)) in change.iter().enumerate() {
            ensure!(
                g.shape() == (self.action_dim, self.state_dim) && offset.len() == self.action_dim,
                "the change at step {t} has the wrong shape"
            );
            let x_hat = DVector::from_column_slice(&self.states[t]);
            moved.gains[t] = row_major(&(self.gain(t) + g));
            moved.actions[t] = (DVector::from_column_slice(&self.actions[t]) + g * x_hat + offset)
                .as_slice()
                .to_vec();
        }
        moved.validate()?;
        Ok(moved)
    }

    /// The mean action at step t for state x (the offset from the demonstrator's
    /// torques, if the law has one).
    pub fn mean(&self, t: usize, x: &[f64]) -> DVector<f64> {
        let dx = DVector::from_column_slice(x) - DVector::from_column_slice(&self.states[t]);
        DVector::from_column_slice(&self.actions[t]) + self.gain(t) * dx
    }

    /// `log p(u | x)` at step t (u an offset, if the law has a demonstrator).
    pub fn log_prob(&self, t: usize, x: &[f64], u: &[f64]) -> f64 {
        let l = self.chol(t);
        let diff = DVector::from_column_slice(u) - self.mean(t, x);
        let z = l
            .solve_lower_triangular(&diff)
            .expect("validated factors have a positive diagonal");
        let log_det: f64 = (0..self.action_dim).map(|i| l[(i, i)].ln()).sum();
        -0.5 * z.norm_squared()
            - log_det
            - 0.5 * self.action_dim as f64 * (2.0 * std::f64::consts::PI).ln()
    }

    /// A draw of the action at step t for state x.
    pub fn sample(&self, t: usize, x: &[f64], rng: &mut impl rand::Rng) -> DVector<f64> {
        let z = DVector::from_fn(self.action_dim, |_, _| StandardNormal.sample(rng));
        self.mean(t, x) + self.chol(t) * z
    }

    /// `log p(u_t | x_{1:t})` of every one of the first `steps` steps of a trajectory on
    /// `terrain`, the demonstrator (if any) replayed along it.
    pub fn log_density(
        &self,
        trajectory: &Trajectory,
        terrain: &Arc<Terrain>,
        steps: usize,
    ) -> Vec<f64> {
        let base = self
            .demonstrator
            .map(|gait| Simbicon::replay(gait, terrain.clone(), trajectory, steps));
        (0..steps)
            .map(|t| {
                let u = &trajectory.actions[t];
                let t_law = t.min(self.horizon() - 1);
                match &base {
                    Some(b) => {
                        let offset: Vec<f64> =
                            (0..self.action_dim).map(|i| u[i] - b[t][i]).collect();
                        self.log_prob(t_law, &trajectory.states[t], &offset)
                    }
                    None => self.log_prob(t_law, &trajectory.states[t], &u[..self.action_dim]),
                }
            })
            .collect()
    }

    /// Reads a saved distribution, checking it.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let dist: Self = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a trajectory distribution", path.display()))?;
        dist.validate()
            .with_context(|| format!("{} is corrupt", path.display()))?;
        Ok(dist)
    }

    /// Saves the distribution (atomically).
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::io::write_atomic(path, serde_json::to_string(self)?.as_bytes())
    }
}

/// The distribution as a biped controller on a terrain: samples `u_t ~ p(u_t | x_{1:t})`
/// (or plays the mean with `stochastic = false`), with its own seeded generator.
pub struct LinearGaussianController<'a> {
    pub dist: &'a LinearGaussian,
    pub stochastic: bool,
    demonstrator: Option<Simbicon>,
    rng: Xoshiro256PlusPlus,
    seed: u64,
}

impl<'a> LinearGaussianController<'a> {
    pub fn new(
        dist: &'a LinearGaussian,
        terrain: &Arc<Terrain>,
        stochastic: bool,
        seed: u64,
    ) -> Self {
        Self {
            dist,
            stochastic,
            demonstrator: dist
                .demonstrator
                .map(|gait| Simbicon::new(gait, terrain.clone())),
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            seed,
        }
    }
}

impl Controller for LinearGaussianController<'_> {
    fn reset(&mut self) {
        self.rng = Xoshiro256PlusPlus::seed_from_u64(self.seed);
        if let Some(d) = &mut self.demonstrator {
            d.reset();
        }
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let base = match &mut self.demonstrator {
            Some(d) => d.act(obs),
            None => [0.0; ACTION_DIM],
        };
        let t = obs.step.min(self.dist.horizon() - 1);
        let u = if self.stochastic {
            self.dist.sample(t, obs.state, &mut self.rng)
        } else {
            self.dist.mean(t, obs.state)
        };
        std::array::from_fn(|i| base[i] + if i < u.len() { u[i] } else { 0.0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dist() -> LinearGaussian {
        LinearGaussian {
            state_dim: 2,
            action_dim: 2,
            states: vec![vec![1.0, -1.0]],
            actions: vec![vec![0.5, 2.0]],
            gains: vec![vec![0.3, -0.2, 0.1, 0.4]],
            cov_chol: vec![vec![2.0, 0.0, 0.6, 0.5]],
            demonstrator: None,
        }
    }

    #[test]
    fn log_prob_matches_a_direct_gaussian_density() {
        let d = dist();
        let (x, u) = ([1.5, 0.0], [0.2, 3.0]);
        // By hand: mean = û + K (x − x̂), Σ = L Lᵀ, density of a 2-d Gaussian.
        let dx = [0.5, 1.0];
        let mean = [
            0.5 + 0.3 * dx[0] - 0.2 * dx[1],
            2.0 + 0.1 * dx[0] + 0.4 * dx[1],
        ];
        let (l11, l21, l22) = (2.0, 0.6, 0.5);
        let (s11, s12, s22) = (l11 * l11, l11 * l21, l21 * l21 + l22 * l22);
        let det = s11 * s22 - s12 * s12;
        let (e1, e2) = (u[0] - mean[0], u[1] - mean[1]);
        let quad = (s22 * e1 * e1 - 2.0 * s12 * e1 * e2 + s11 * e2 * e2) / det;
        let expected = -0.5 * quad - 0.5 * (det * (2.0 * std::f64::consts::PI).powi(2)).ln();
        assert!((d.log_prob(0, &x, &u) - expected).abs() < 1e-12);
    }

    #[test]
    fn a_mean_change_moves_the_mean_by_it_and_keeps_the_covariance() {
        let d = dist();
        let g = DMatrix::from_row_slice(2, 2, &[0.7, -0.1, 0.0, 2.0]);
        let offset = DVector::from_vec(vec![-1.5, 0.25]);
        let moved = d.with_mean_change(&[(g.clone(), offset.clone())]).unwrap();
        for x in [[1.5, 0.0], [-3.0, 4.0], [0.0, 0.0]] {
            let xv = DVector::from_column_slice(&x);
            let expected = d.mean(0, &x) + &g * &xv + &offset;
            assert!((moved.mean(0, &x) - expected).amax() < 1e-12, "at {x:?}");
        }
        assert_eq!(moved.cov(0), d.cov(0));
        assert_eq!(moved.states, d.states);
        // Σ = L Lᵀ by hand.
        let c = d.cov(0);
        assert!((c[(0, 0)] - 4.0).abs() < 1e-12 && (c[(0, 1)] - 1.2).abs() < 1e-12);
        assert!(d.with_mean_change(&[]).is_err());
        assert!(
            d.with_mean_change(&[(DMatrix::zeros(1, 2), DVector::zeros(2))])
                .is_err()
        );
        let bad = DVector::from_vec(vec![f64::NAN, 0.0]);
        assert!(d.with_mean_change(&[(DMatrix::zeros(2, 2), bad)]).is_err());
    }

    #[test]
    fn samples_have_the_distributions_mean_and_covariance() {
        let d = dist();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let n = 200_000;
        let x = [1.0, -1.0];
        let draws: Vec<DVector<f64>> = (0..n).map(|_| d.sample(0, &x, &mut rng)).collect();
        let mean = draws.iter().fold(DVector::zeros(2), |a, b| a + b) / n as f64;
        assert!((mean[0] - 0.5).abs() < 0.02 && (mean[1] - 2.0).abs() < 0.01);
        let c12 = draws
            .iter()
            .map(|u| (u[0] - 0.5) * (u[1] - 2.0))
            .sum::<f64>()
            / n as f64;
        assert!((c12 - 1.2).abs() < 0.03, "covariance {c12}");
    }

    #[test]
    fn a_samples_density_on_top_of_simbicon_is_the_density_of_the_draws_that_made_it() {
        // The controller draws u = S(x_{1:t}) + û_t + K_t (x − x̂_t) + L_t z; the density
        // of its trajectory must be that of the standard-normal draws z, recomputed from
        // the same seed: a misaligned replay of SIMBICON's machine would shift u − S.
        use crate::rollout::{RolloutConfig, run_trial};
        use crate::simulator::SimConfig;
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let (n, m, h) = (crate::biped::STATE_DIM, ACTION_DIM, 80);
        let dist = LinearGaussian {
            state_dim: n,
            action_dim: m,
            states: vec![vec![0.0; n]; h],
            actions: (0..h)
                .map(|t| (0..m).map(|i| ((t + 3 * i) % 7) as f64 - 3.0).collect())
                .collect(),
            gains: (0..h)
                .map(|t| (0..m * n).map(|k| ((k + t) % 5) as f64 * 0.01).collect())
                .collect(),
            cov_chol: (0..h)
                .map(|t| {
                    let mut l = vec![0.0; m * m];
                    for i in 0..m {
                        l[i * m + i] = 1.0 + 0.1 * ((t + i) % 3) as f64;
                        if i > 0 {
                            l[i * m + i - 1] = 0.3;
                        }
                    }
                    l
                })
                .collect(),
            demonstrator: Some(Gait::committed().unwrap()),
        };
        let rollout = RolloutConfig {
            steps: h,
            ..RolloutConfig::default()
        };
        let seed = 42;
        let mut controller = LinearGaussianController::new(&dist, &terrain, true, seed);
        let traj = run_trial(
            &terrain,
            &SimConfig::default(),
            &mut controller,
            &rollout,
            7,
        )
        .unwrap();
        assert_eq!(traj.len(), h, "the sample ran its steps");
        let mut switches = 0;
        let mut machine = Simbicon::new(dist.demonstrator.unwrap(), terrain.clone());
        for t in 0..h {
            let before = machine.fsm_state();
            machine.act(&traj.observation(t));
            switches += usize::from(machine.fsm_state() != before);
        }
        assert!(
            switches >= 2,
            "the machine switched {switches} times: the test needs switches"
        );

        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let density = dist.log_density(&traj, &terrain, h);
        for (t, logp) in density.iter().enumerate() {
            let z: Vec<f64> = (0..m).map(|_| StandardNormal.sample(&mut rng)).collect();
            let log_det: f64 = (0..m).map(|i| dist.cov_chol[t][i * m + i].ln()).sum();
            let expected = -0.5 * z.iter().map(|v| v * v).sum::<f64>()
                - log_det
                - 0.5 * m as f64 * (2.0 * std::f64::consts::PI).ln();
            assert!(
                (logp - expected).abs() < 1e-8,
                "step {t}: {logp} vs {expected}"
            );
        }
    }

    #[test]
    fn corrupt_files_are_rejected() {
        let mut d = dist();
        d.cov_chol[0][0] = f64::NAN;
        assert!(d.validate().is_err());
        let dir = std::env::temp_dir().join(format!("lg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("d.json");
        dist().save(&p).unwrap();
        assert_eq!(LinearGaussian::load(&p).unwrap(), dist());
        std::fs::write(&p, "{}").unwrap();
        assert!(LinearGaussian::load(&p).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
