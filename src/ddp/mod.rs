//! Differential dynamic programming (iterative LQG), maximizing a sum of rewards over a
//! fixed horizon, and the linear-Gaussian trajectory distribution it yields.
//!
//! The solver is generic over a [`Problem`] (dynamics plus reward): it runs on toy
//! systems in the tests and on the biped in [`biped`]. Each iteration linearizes the
//! dynamics and expands the reward to second order around the nominal trajectory,
//! runs the backward pass (Q-function expansions, gains `k_t`, `K_t`) with a
//! Levenberg–Marquardt term keeping `Q_uu` negative definite, and a forward pass with a
//! backtracking line search on the step `α` of `u = û + α k + K (x − x̂)`.
//!
//! # From a demonstration to guiding samples
//!
//! ```sh
//! cargo run --release --bin ddp -- --terrain train-00 --samples 80 --render runs/ddp.png
//! ```
//!
//! starts from the noise-free SIMBICON demonstration on a terrain, runs DDP
//! ([`biped::optimize`], the biped as a [`Problem`]), builds the Gaussian
//! trajectory distribution ([`LinearGaussian`])
//!
//! ```text
//! p(u_t | x_{1:t}) = N(S(x_{1:t}) + û_t + K_t (x_t − x̂_t), Σ_t),   Σ_t = T·(−Q_uu)⁻¹
//! ```
//!
//! where S is SIMBICON's torque with its state machine switching on the trajectory itself
//! and T the temperature (`ddp.temperature`), draws guiding samples from it under motor
//! noise, and prints a JSON summary (`demo_return`, `ddp_return`, `iterations`,
//! `sample_success_rate`, `base`, …). Distributions are cached under `runs/cache/ddp/`
//! ([`cache`]), keyed by the terrain, the gait, the simulator, reward and DDP settings and
//! the algorithm's version; `--no-cache` recomputes. A training's guiding samples are
//! cached beside them ([`sample_cache`], `runs/cache/ddp/guiding-samples/`, about 25 MB a
//! terrain), keyed by the distribution and the seed, so the runs of a grid that share a
//! seed draw them once; and so is the supervised fit of θ⁰ on them
//! ([`crate::gps::init_cache`], `runs/cache/ddp/initializations/`, under 20 KB a fit), keyed
//! by the fit's inputs and the build.
//!
//! The solver is checked against a linear-quadratic problem solved as one dense linear
//! system (actions and gains within 1e-8 after one iteration) and a pendulum swing-up
//! (monotone return, finite-difference Jacobians equal to the analytic ones); `log p` is
//! checked against the Gaussian density written out by hand.

pub mod biped;
pub mod cache;
mod gaussian;
pub mod sample_cache;

use std::time::Instant;

use anyhow::{Result, bail, ensure};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

pub use gaussian::{LinearGaussian, LinearGaussianController};

pub type Vector = DVector<f64>;
pub type Matrix = DMatrix<f64>;

/// Linear dynamics around a nominal step: `x_{t+1} ≈ x̂_{t+1} + f_x δx + f_u δu`.
#[derive(Debug, Clone)]
pub struct Linearization {
    pub fx: Matrix,
    pub fu: Matrix,
}

/// Second-order expansion of one step's reward around `(x̂_t, û_t)`.
#[derive(Debug, Clone)]
pub struct QuadraticReward {
    pub rx: Vector,
    pub ru: Vector,
    pub rxx: Matrix,
    pub ruu: Matrix,
    pub rux: Matrix,
}

/// A trajectory of the deterministic dynamics: `states` has one more entry than
/// `actions` and `rewards`. `aux` is whatever the problem needs to linearize it
/// (the biped keeps simulator snapshots).
#[derive(Clone)]
pub struct Rollout<A> {
    pub states: Vec<Vector>,
    pub actions: Vec<Vector>,
    pub rewards: Vec<f64>,
    pub aux: A,
}

impl<A> Rollout<A> {
    pub fn total_reward(&self) -> f64 {
        self.rewards.iter().sum()
    }
}

/// A feedback law for forward passes: `u_t = û_t + α k_t + K_t (x − x̂_t)`.
pub struct Feedback<'a> {
    pub states: &'a [Vector],
    pub actions: &'a [Vector],
    pub k: &'a [Vector],
    pub gains: &'a [Matrix],
    pub alpha: f64,
}

impl Feedback<'_> {
    pub fn action(&self, t: usize, x: &Vector) -> Vector {
        &self.actions[t] + self.alpha * &self.k[t] + &self.gains[t] * (x - &self.states[t])
    }
}

/// What DDP optimizes: dynamics and a per-step reward over a fixed horizon from a
/// fixed start.
pub trait Problem: Sync {
    type Aux: Send + Sync;
    fn horizon(&self) -> usize;
    /// Runs the dynamics under a feedback law. An error (a blow-up) makes the
    /// solver back off.
    fn rollout(&self, policy: &Feedback) -> Result<Rollout<Self::Aux>>;
    /// The dynamics' Jacobians at every step of a rollout.
    fn linearize(&self, rollout: &Rollout<Self::Aux>) -> Result<Vec<Linearization>>;
    /// The reward's expansion at every step of a rollout.
    fn quadratize(&self, rollout: &Rollout<Self::Aux>) -> Vec<QuadraticReward>;
    /// What the line search must improve for a feedback law and its rollout: by
    /// default the rollout's return. A noisy problem may score the law's average
    /// return under noise instead, and count the noisy trials that succeed, so that
    /// no step makes it fragile.
    /// `round` is the iteration: a noisy score draws fresh noise every round (the
    /// current law is rescored with it too), so steps cannot overfit one noise draw.
    fn score(
        &self,
        _policy: &Feedback,
        rollout: &Rollout<Self::Aux>,
        _round: usize,
    ) -> Result<Score> {
        Ok(Score {
            value: rollout.total_reward(),
            successes: 0,
        })
    }

    /// Whether the candidate's [`score`](Problem::score) improves on `to_beat`. A noisy
    /// problem may stop its trials once the candidate can no longer keep `to_beat`'s
    /// successes: the decision is the full score's, and a rejected candidate's partial
    /// score only reports.
    fn score_if_better(
        &self,
        policy: &Feedback,
        rollout: &Rollout<Self::Aux>,
        round: usize,
        to_beat: &Score,
    ) -> Result<Verdict> {
        let score = self.score(policy, rollout, round)?;
        Ok(Verdict {
            better: score.improves_on(to_beat),
            score,
            complete: true,
        })
    }
}

/// A candidate's score against the incumbent's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    pub better: bool,
    /// The score over the trials that ran.
    pub score: Score,
    /// Whether all of them ran (else they stopped once too many failed).
    pub complete: bool,
}

/// A line-search score: a candidate is better if it keeps at least as many
/// successes and has a higher value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Score {
    pub value: f64,
    pub successes: usize,
}

impl Score {
    /// The mean return and the count of successes of noisy trials, in their order.
    pub fn of_trials(trials: &[(f64, bool)]) -> Score {
        Score {
            value: trials.iter().map(|t| t.0).sum::<f64>() / trials.len() as f64,
            successes: trials.iter().filter(|t| t.1).count(),
        }
    }

    pub fn improves_on(&self, other: &Score) -> bool {
        self.successes >= other.successes && self.value.is_finite() && self.value > other.value
    }
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DdpConfig {
    pub iterations: usize,
    /// Initial Levenberg–Marquardt regularization of `Q_uu`.
    pub mu_init: f64,
    /// Below this the regularization is switched off (set to 0).
    pub mu_min: f64,
    /// Above this the solver gives up improving and stops.
    pub mu_max: f64,
    /// Factor by which the regularization rises after a failure and falls after a success.
    pub mu_factor: f64,
    /// Smallest line-search step tried before raising the regularization.
    pub min_alpha: f64,
    /// Stop when an accepted step improves the return by less than this fraction.
    pub tolerance: f64,
    /// Least regularization of the final backward pass, whose gains and `Q_uu` make
    /// the distribution: larger values give gentler feedback and a narrower covariance.
    pub distribution_mu: f64,
    /// What a line-search step α moves ([`LineSearch`]).
    #[serde(skip_serializing_if = "LineSearch::is_full_feedback")]
    pub line_search: LineSearch,
}

/// How the line search's candidate law depends on its step α.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LineSearch {
    /// `u = û + α k + K_new (x − x̂)`: the new feedback at full strength whatever α is,
    /// so that under noise no α returns to the incumbent law (the solver as first built).
    #[default]
    FullFeedback,
    /// `u = û + α k + (K_cur + α (K_new − K_cur)) (x − x̂)`: the whole law moves with α,
    /// and α → 0 is the incumbent law exactly.
    Interpolated,
}

impl LineSearch {
    fn is_full_feedback(&self) -> bool {
        *self == LineSearch::FullFeedback
    }

    /// The candidate's feedback gains at step `alpha` from `current` toward `new`.
    pub fn gains(self, current: &[Matrix], new: &[Matrix], alpha: f64) -> Vec<Matrix> {
        match self {
            LineSearch::FullFeedback => new.to_vec(),
            LineSearch::Interpolated => current
                .iter()
                .zip(new)
                .map(|(c, n)| c + alpha * (n - c))
                .collect(),
        }
    }
}

impl Default for DdpConfig {
    fn default() -> Self {
        Self {
            iterations: 20,
            mu_init: 1e-4,
            mu_min: 1e-6,
            mu_max: 1e3,
            mu_factor: 4.0,
            min_alpha: 1.0 / 64.0,
            tolerance: 1e-4,
            distribution_mu: 0.0,
            line_search: LineSearch::FullFeedback,
        }
    }
}

impl DdpConfig {
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.mu_init >= 0.0 && self.mu_init.is_finite(),
            "ddp.mu_init must be ≥ 0"
        );
        ensure!(
            self.mu_min > 0.0 && self.mu_max > self.mu_min && self.mu_max.is_finite(),
            "ddp.mu_min must be > 0 and below mu_max, and mu_max finite (it ends the search for a step), got mu_min = {} and mu_max = {}",
            self.mu_min,
            self.mu_max
        );
        ensure!(self.mu_factor > 1.0, "ddp.mu_factor must be > 1");
        ensure!(
            self.min_alpha > 0.0 && self.min_alpha <= 1.0,
            "ddp.min_alpha must be in (0, 1]"
        );
        ensure!(self.tolerance >= 0.0, "ddp.tolerance must be ≥ 0");
        ensure!(
            self.distribution_mu >= 0.0 && self.distribution_mu.is_finite(),
            "ddp.distribution_mu must be ≥ 0"
        );
        Ok(())
    }
}

/// One iteration's report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Iteration {
    pub iteration: usize,
    /// Return of the nominal trajectory after this iteration.
    pub expected_return: f64,
    /// The line search's score after this iteration ([`Problem::score`]).
    pub score: f64,
    /// Successful noisy trials behind that score.
    pub successes: usize,
    /// Gain in score this iteration.
    pub improvement: f64,
    /// Accepted line-search step, 0 if none was accepted.
    pub alpha: f64,
    pub mu: f64,
    pub seconds: f64,
}

/// One line-search candidate, accepted or not: what the model predicted and what the
/// rollouts gave.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Candidate {
    pub iteration: usize,
    pub mu: f64,
    pub alpha: f64,
    /// The backward pass's predicted change of the return, `α d1 + α² d2`.
    pub predicted: f64,
    /// The noise-free rollout's change of the return (`None`: it blew up).
    pub actual: Option<f64>,
    /// The noisy score's change against the incumbent's (`None`: not scored, or its
    /// trials stopped once it had lost too many successes).
    pub noisy_change: Option<f64>,
    /// Successes lost against the incumbent's noisy trials, as far as they ran (`None`:
    /// not scored).
    pub successes_lost: Option<i64>,
    pub accepted: bool,
}

/// The backward pass's output around one nominal trajectory.
#[derive(Debug, Clone)]
pub struct Gains {
    pub k: Vec<Vector>,
    pub gains: Vec<Matrix>,
    /// The (regularized) `Q_uu` of every step, negative definite.
    pub q_uu: Vec<Matrix>,
    /// Predicted improvement for a step α: `α d1 + α² d2`.
    pub d1: f64,
    pub d2: f64,
}

/// What [`solve`] returns: the final nominal trajectory and the gains of the feedback
/// law that produced it (so the distribution is the very law the line search
/// accepted: `u = û + K (x − x̂)` with `û`, `x̂` the final nominal).
pub struct Solution<A> {
    pub rollout: Rollout<A>,
    pub gains: Gains,
    pub history: Vec<Iteration>,
    /// Every line-search candidate, in order.
    pub candidates: Vec<Candidate>,
}

/// Central finite differences of `f` at `x`: column j is `(f(x + ε e_j) − f(x − ε e_j)) / 2ε`.
pub fn central_differences(
    mut f: impl FnMut(&Vector) -> Result<Vector>,
    x: &Vector,
    eps: f64,
) -> Result<Matrix> {
    by_columns(x, eps, |xp, xm| Ok((f(xp)? - f(xm)?) / (2.0 * eps)))
}

/// One-sided finite differences of `f` at `x`, given `f(x)`: column j is
/// `(f(x + ε e_j) − f(x)) / ε`.
pub fn forward_differences(
    mut f: impl FnMut(&Vector) -> Result<Vector>,
    x: &Vector,
    fx: &Vector,
    eps: f64,
) -> Result<Matrix> {
    by_columns(x, eps, |xp, _| Ok((f(xp)? - fx) / eps))
}

/// The matrix whose column j is `column(x + ε e_j, x − ε e_j)`.
fn by_columns(
    x: &Vector,
    eps: f64,
    mut column: impl FnMut(&Vector, &Vector) -> Result<Vector>,
) -> Result<Matrix> {
    let mut columns = Vec::with_capacity(x.len());
    for j in 0..x.len() {
        let (mut xp, mut xm) = (x.clone(), x.clone());
        xp[j] += eps;
        xm[j] -= eps;
        columns.push(column(&xp, &xm)?);
    }
    Ok(Matrix::from_columns(&columns))
}

/// The backward pass. Fails if some `Q_uu − μI` is not negative definite or a
/// number is not finite.
pub fn backward_pass(lin: &[Linearization], quad: &[QuadraticReward], mu: f64) -> Result<Gains> {
    let horizon = lin.len();
    ensure!(quad.len() == horizon, "one reward expansion per step");
    let n = lin.first().map_or(0, |l| l.fx.nrows());
    let m = lin.first().map_or(0, |l| l.fu.ncols());
    let mut vx = Vector::zeros(n);
    let mut vxx = Matrix::zeros(n, n);
    let mut k = vec![Vector::zeros(m); horizon];
    let mut gains = vec![Matrix::zeros(m, n); horizon];
    let mut q_uu_all = vec![Matrix::zeros(m, m); horizon];
    let (mut d1, mut d2) = (0.0, 0.0);
    for t in (0..horizon).rev() {
        let (l, q) = (&lin[t], &quad[t]);
        let fxt_vxx = l.fx.transpose() * &vxx;
        let fut_vxx = l.fu.transpose() * &vxx;
        let qx = &q.rx + l.fx.transpose() * &vx;
        let qu = &q.ru + l.fu.transpose() * &vx;
        let qxx = &q.rxx + &fxt_vxx * &l.fx;
        let quu = &q.ruu + &fut_vxx * &l.fu;
        let qux = &q.rux + &fut_vxx * &l.fx;
        let mut quu_reg = quu.clone();
        for i in 0..m {
            quu_reg[(i, i)] -= mu;
        }
        let quu_reg = 0.5 * (&quu_reg + quu_reg.transpose());
        let Some(chol) = (-&quu_reg).cholesky() else {
            bail!("Q_uu is not negative definite at step {t} (μ = {mu:.3e})");
        };
        // k = −Q_uu⁻¹ Q_u = (−Q_uu)⁻¹ Q_u, and likewise K.
        let kt = chol.solve(&qu);
        let big_k = chol.solve(&qux);
        ensure!(
            kt.iter().chain(big_k.iter()).all(|v| v.is_finite()),
            "non-finite gains at step {t}"
        );
        let kt_quu = big_k.transpose() * &quu;
        vx = &qx + &kt_quu * &kt + big_k.transpose() * &qu + qux.transpose() * &kt;
        vxx = &qxx + &kt_quu * &big_k + big_k.transpose() * &qux + qux.transpose() * &big_k;
        vxx = 0.5 * (&vxx + vxx.transpose());
        d1 += kt.dot(&qu);
        d2 += 0.5 * kt.dot(&(&quu * &kt));
        k[t] = kt;
        gains[t] = big_k;
        q_uu_all[t] = quu_reg;
    }
    ensure!(
        vx.iter().chain(vxx.iter()).all(|v| v.is_finite()),
        "non-finite value function"
    );
    Ok(Gains {
        k,
        gains,
        q_uu: q_uu_all,
        d1,
        d2,
    })
}

/// A feedback law the solver may return to: its nominal, its gains around that
/// nominal, and the backward pass that produced them.
struct PreviousLaw<A> {
    nominal: Rollout<A>,
    gains: Vec<Matrix>,
    last: Option<Gains>,
}

/// Raises μ until the backward pass succeeds, or fails past `mu_max`.
fn regularized_backward_pass(
    lin: &[Linearization],
    quad: &[QuadraticReward],
    mu: &mut f64,
    config: &DdpConfig,
) -> Result<Gains> {
    loop {
        match backward_pass(lin, quad, *mu) {
            Ok(g) => return Ok(g),
            Err(e) => {
                *mu = (*mu * config.mu_factor).max(config.mu_min);
                if *mu > config.mu_max {
                    return Err(e.context("regularization exceeded mu_max"));
                }
            }
        }
    }
}

/// One iteration's line search around `nominal`: for each regularization μ from the
/// current one up (until `mu_max`), the steps α = 1, ½, … down to `min_alpha`, each
/// candidate logged in `candidates`. A candidate is taken when its noise-free return
/// beats the nominal's and then its noisy score beats the incumbent's `score` (the
/// trials run only for the first). Returns the first taken: its rollout, α, score and
/// gains (with the line search's feedback), or none.
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn line_search<P: Problem>(
    problem: &P,
    config: &DdpConfig,
    nominal: &Rollout<P::Aux>,
    current_gains: &[Matrix],
    expansions: (&[Linearization], &[QuadraticReward]),
    mu: &mut f64,
    incumbent: (usize, &Score),
    candidates: &mut Vec<Candidate>,
) -> Result<Option<(Rollout<P::Aux>, f64, Score, Gains)>> {
    let (lin, quad) = expansions;
    let (iteration, score) = incumbent;
    let mut accepted = None;
    while accepted.is_none() && *mu <= config.mu_max {
        let Ok(gains) = regularized_backward_pass(lin, quad, mu, config) else {
            break;
        };
        let mut alpha = 1.0;
        while alpha >= config.min_alpha {
            let step_gains = config.line_search.gains(current_gains, &gains.gains, alpha);
            let feedback = Feedback {
                states: &nominal.states,
                actions: &nominal.actions,
                k: &gains.k,
                gains: &step_gains,
                alpha,
            };
            let mut record = Candidate {
                iteration,
                mu: *mu,
                alpha,
                predicted: alpha * gains.d1 + alpha * alpha * gains.d2,
                actual: None,
                noisy_change: None,
                successes_lost: None,
                accepted: false,
            };
            // The noiseless return decides first: a step that lowers it is
            // rejected whatever its noisy trials would say, so they are not run.
            if let Ok(candidate) = problem.rollout(&feedback) {
                record.actual = Some(candidate.total_reward() - nominal.total_reward());
                if candidate.total_reward() > nominal.total_reward() {
                    let verdict =
                        problem.score_if_better(&feedback, &candidate, iteration, score)?;
                    record.noisy_change = verdict
                        .complete
                        .then_some(verdict.score.value - score.value);
                    record.successes_lost =
                        Some(score.successes as i64 - verdict.score.successes as i64);
                    if verdict.better {
                        record.accepted = true;
                        candidates.push(record);
                        let mut gains = gains.clone();
                        gains.gains = step_gains;
                        accepted = Some((candidate, alpha, verdict.score, gains));
                        break;
                    }
                }
            }
            candidates.push(record);
            alpha *= 0.5;
        }
        if accepted.is_none() {
            // No step helped: trust the model less.
            *mu = (*mu * config.mu_factor).max(config.mu_min);
        }
    }
    Ok(accepted)
}

/// The gains the solution's distribution uses: the last accepted step's, unless gentler
/// feedback (`distribution_mu`) was asked for or no step was taken; then a backward pass
/// around the final trajectory (reusing its expansions when no step moved it). Without a
/// step, the law the line search last scored is the initial one: its covariance is the
/// new pass's, its gains and offsets the initial law's.
fn final_gains<P: Problem>(
    problem: &P,
    config: &DdpConfig,
    nominal: &Rollout<P::Aux>,
    last_gains: Option<Gains>,
    around_nominal: Option<(Vec<Linearization>, Vec<QuadraticReward>)>,
    current_gains: &[Matrix],
) -> Result<Gains> {
    Ok(match last_gains {
        Some(g) if config.distribution_mu == 0.0 => g,
        last => {
            // Gentler feedback was asked for, or no step was taken: a backward pass
            // around the final trajectory. Without a step, the law the line search
            // last scored is the initial one: keep its covariance, not its gains.
            let (lin, quad) = match around_nominal {
                Some(expansions) => expansions,
                None => (problem.linearize(nominal)?, problem.quadratize(nominal)),
            };
            let mut mu_final = config.mu_init.max(config.distribution_mu);
            let mut g = regularized_backward_pass(&lin, &quad, &mut mu_final, config)?;
            if last.is_none() && config.distribution_mu == 0.0 {
                g.gains = current_gains.to_vec();
                g.k.iter_mut().for_each(|k| k.fill(0.0));
            }
            g
        }
    })
}

/// The noisy score of the law before the last accepted step, on this iteration's noise
/// (none before DDP has taken two steps).
fn rescore<P: Problem>(
    problem: &P,
    previous: Option<&PreviousLaw<P::Aux>>,
    zeros_k: &[Vector],
    iteration: usize,
) -> Result<Option<Score>> {
    let Some(prev) = previous else {
        return Ok(None);
    };
    let law = Feedback {
        states: &prev.nominal.states,
        actions: &prev.nominal.actions,
        k: zeros_k,
        gains: &prev.gains,
        alpha: 0.0,
    };
    problem.score(&law, &prev.nominal, iteration).map(Some)
}

/// Runs DDP from `initial` (a rollout of the problem's dynamics, e.g. the
/// demonstration) and returns the improved trajectory with the gains around it.
/// `report` sees every iteration.
pub fn solve<P: Problem>(
    problem: &P,
    initial: Rollout<P::Aux>,
    config: &DdpConfig,
    report: impl FnMut(&Iteration),
) -> Result<Solution<P::Aux>> {
    let (m, n) = (initial.actions[0].len(), initial.states[0].len());
    let open_loop = vec![Matrix::zeros(m, n); initial.actions.len()];
    solve_from(problem, initial, open_loop, config, report)
}

/// [`solve`] from a nominal that a feedback law with `gains` produced (an earlier
/// solution's): the line search scores that law, and without an accepted step the
/// solution keeps it.
pub fn solve_from<P: Problem>(
    problem: &P,
    initial: Rollout<P::Aux>,
    initial_gains: Vec<Matrix>,
    config: &DdpConfig,
    mut report: impl FnMut(&Iteration),
) -> Result<Solution<P::Aux>> {
    config.validate()?;
    ensure!(
        initial_gains.len() == initial.actions.len(),
        "{} initial gains for {} steps",
        initial_gains.len(),
        initial.actions.len()
    );
    let mut nominal = initial;
    ensure!(
        nominal.rewards.iter().all(|r| r.is_finite()),
        "the initial trajectory's rewards are not finite"
    );
    let mut mu = config.mu_init;
    let mut history = Vec::new();
    let mut candidates = Vec::new();
    let mut last_gains: Option<Gains> = None;
    // The law before the last accepted step, kept so the step can be taken back.
    let mut previous: Option<PreviousLaw<P::Aux>> = None;
    let m = nominal.actions[0].len();
    let zeros_k = vec![Vector::zeros(m); nominal.actions.len()];
    // The feedback of the law that produced the nominal.
    let mut current_gains = initial_gains;
    // The expansions around the nominal when no step has moved it since: the final
    // backward pass reuses them, as linearizing the same trajectory again gives the
    // same numbers (on the biped, 48 simulator steps per time step).
    let mut around_nominal: Option<(Vec<Linearization>, Vec<QuadraticReward>)> = None;
    for iteration in 0..config.iterations {
        let start = Instant::now();
        let mut score = problem.score(
            &Feedback {
                states: &nominal.states,
                actions: &nominal.actions,
                k: &zeros_k,
                gains: &current_gains,
                alpha: 0.0,
            },
            &nominal,
            iteration,
        )?;
        // Fresh noise may show that the last step made the law more fragile than the
        // one DDP had before it: then take the step back and stop.
        if let Some(prev_score) = rescore(problem, previous.as_ref(), &zeros_k, iteration)?
            && prev_score.successes > score.successes
        {
            let prev = previous.take().expect("rescored");
            nominal = prev.nominal;
            last_gains = prev.last;
            history.push(Iteration {
                iteration,
                expected_return: nominal.total_reward(),
                score: prev_score.value,
                successes: prev_score.successes,
                improvement: prev_score.value - score.value,
                alpha: 0.0,
                mu,
                seconds: start.elapsed().as_secs_f64(),
            });
            report(history.last().expect("just pushed"));
            break;
        }
        let lin = problem.linearize(&nominal)?;
        let quad = problem.quadratize(&nominal);
        let accepted = line_search(
            problem,
            config,
            &nominal,
            &current_gains,
            (&lin, &quad),
            &mut mu,
            (iteration, &score),
            &mut candidates,
        )?;
        let Some((candidate, alpha, candidate_score, gains)) = accepted else {
            around_nominal = Some((lin, quad));
            history.push(Iteration {
                iteration,
                expected_return: nominal.total_reward(),
                score: score.value,
                successes: score.successes,
                improvement: 0.0,
                alpha: 0.0,
                mu,
                seconds: start.elapsed().as_secs_f64(),
            });
            report(history.last().expect("just pushed"));
            break;
        };
        // Only laws DDP produced are returned to: the first step already beat the
        // initial law on the line search's check, and DDP must improve on it.
        let replaced = PreviousLaw {
            nominal: std::mem::replace(&mut nominal, candidate),
            gains: std::mem::replace(&mut current_gains, gains.gains.clone()),
            last: last_gains.replace(gains),
        };
        if replaced.last.is_some() {
            previous = Some(replaced);
        }
        let improvement = candidate_score.value - score.value;
        score = candidate_score;
        mu /= config.mu_factor;
        if mu < config.mu_min {
            mu = 0.0;
        }
        history.push(Iteration {
            iteration,
            expected_return: nominal.total_reward(),
            score: score.value,
            successes: score.successes,
            improvement,
            alpha,
            mu,
            seconds: start.elapsed().as_secs_f64(),
        });
        report(history.last().expect("just pushed"));
        if improvement < config.tolerance * score.value.abs() {
            break;
        }
    }
    let gains = final_gains(
        problem,
        config,
        &nominal,
        last_gains,
        around_nominal,
        &current_gains,
    )?;
    Ok(Solution {
        rollout: nominal,
        gains,
        history,
        candidates,
    })
}

#[cfg(test)]
mod tests;
