//! DDP against problems with known answers.

use anyhow::Result;

use super::*;

/// `x' = A x + B u + c`, reward `−½ xᵀQx + qᵀx − ½ uᵀRu`.
struct LinearQuadratic {
    a: Matrix,
    b: Matrix,
    c: Vector,
    q: Matrix,
    q_lin: Vector,
    r: Matrix,
    x0: Vector,
    horizon: usize,
}

impl LinearQuadratic {
    fn new() -> Self {
        Self {
            a: Matrix::from_row_slice(3, 3, &[1.0, 0.1, 0.0, -0.2, 0.95, 0.1, 0.05, 0.0, 1.02]),
            b: Matrix::from_row_slice(3, 2, &[0.0, 0.1, 0.2, 0.0, 0.05, 0.1]),
            c: Vector::from_vec(vec![0.01, -0.02, 0.03]),
            q: Matrix::from_row_slice(3, 3, &[2.0, 0.3, 0.0, 0.3, 1.0, 0.1, 0.0, 0.1, 0.5]),
            q_lin: Vector::from_vec(vec![0.2, -0.1, 0.3]),
            r: Matrix::from_row_slice(2, 2, &[0.5, 0.1, 0.1, 0.3]),
            x0: Vector::from_vec(vec![1.0, -0.5, 0.8]),
            horizon: 12,
        }
    }

    fn reward(&self, x: &Vector, u: &Vector) -> f64 {
        -0.5 * x.dot(&(&self.q * x)) + self.q_lin.dot(x) - 0.5 * u.dot(&(&self.r * u))
    }

    /// The whole-horizon problem from step `t0` with state `x` as one dense linear
    /// system: the optimal actions, and their derivative with respect to `x`.
    fn dense(&self, t0: usize, x: &Vector) -> (Vector, Matrix) {
        let (n, m, h) = (3, 2, self.horizon - t0);
        // Stacked states X = M u + W x + w for X = (x_0 … x_{h−1}).
        let mut big_m = Matrix::zeros(h * n, h * m);
        let mut big_w = Matrix::zeros(h * n, n);
        let mut w = Vector::zeros(h * n);
        let mut phi = Matrix::identity(n, n);
        let mut drift = Vector::zeros(n);
        for t in 0..h {
            big_w.view_mut((t * n, 0), (n, n)).copy_from(&phi);
            w.rows_mut(t * n, n).copy_from(&drift);
            for s in 0..t {
                // Effect of u_s on x_t: A^{t−1−s} B.
                let mut e = self.b.clone();
                for _ in 0..(t - 1 - s) {
                    e = &self.a * e;
                }
                big_m.view_mut((t * n, s * m), (n, m)).copy_from(&e);
            }
            phi = &self.a * phi;
            drift = &self.a * drift + &self.c;
        }
        let mut qbar = Matrix::zeros(h * n, h * n);
        let mut rbar = Matrix::zeros(h * m, h * m);
        let mut qlin = Vector::zeros(h * n);
        for t in 0..h {
            qbar.view_mut((t * n, t * n), (n, n)).copy_from(&self.q);
            rbar.view_mut((t * m, t * m), (m, m)).copy_from(&self.r);
            qlin.rows_mut(t * n, n).copy_from(&self.q_lin);
        }
        // ∇J = Mᵀ(q − Q (M u + W x + w)) − R u = 0.
        let hess = big_m.transpose() * &qbar * &big_m + rbar;
        let rhs = big_m.transpose() * (qlin - &qbar * (&big_w * x + w));
        let lu = hess.lu();
        let u = lu.solve(&rhs).unwrap();
        let du_dx = -lu.solve(&(big_m.transpose() * &qbar * big_w)).unwrap();
        (u, du_dx)
    }
}

impl Problem for LinearQuadratic {
    type Aux = ();

    fn horizon(&self) -> usize {
        self.horizon
    }

    fn rollout(&self, policy: &Feedback) -> Result<Rollout<()>> {
        let mut x = self.x0.clone();
        let mut out = Rollout {
            states: vec![x.clone()],
            actions: vec![],
            rewards: vec![],
            aux: (),
        };
        for t in 0..self.horizon {
            let u = policy.action(t, &x);
            out.rewards.push(self.reward(&x, &u));
            x = &self.a * &x + &self.b * &u + &self.c;
            out.actions.push(u);
            out.states.push(x.clone());
        }
        Ok(out)
    }

    fn linearize(&self, r: &Rollout<()>) -> Result<Vec<Linearization>> {
        Ok((0..r.actions.len())
            .map(|_| Linearization {
                fx: self.a.clone(),
                fu: self.b.clone(),
            })
            .collect())
    }

    fn quadratize(&self, r: &Rollout<()>) -> Vec<QuadraticReward> {
        (0..r.actions.len())
            .map(|t| QuadraticReward {
                rx: -&self.q * &r.states[t] + &self.q_lin,
                ru: -&self.r * &r.actions[t],
                rxx: -self.q.clone(),
                ruu: -self.r.clone(),
                rux: Matrix::zeros(2, 3),
            })
            .collect()
    }
}

fn zero_rollout<P: Problem>(p: &P, n: usize, m: usize) -> Rollout<P::Aux> {
    let h = p.horizon();
    let zeros_x = vec![Vector::zeros(n); h];
    let zeros_u = vec![Vector::zeros(m); h];
    let zeros_k = vec![Matrix::zeros(m, n); h];
    p.rollout(&Feedback {
        states: &zeros_x,
        actions: &zeros_u,
        k: &zeros_u,
        gains: &zeros_k,
        alpha: 0.0,
    })
    .unwrap()
}

#[test]
fn one_iteration_solves_a_linear_quadratic_problem_exactly() {
    let p = LinearQuadratic::new();
    let config = DdpConfig {
        iterations: 1,
        mu_init: 0.0,
        ..DdpConfig::default()
    };
    let sol = solve(&p, zero_rollout(&p, 3, 2), &config, |_| {}).unwrap();
    assert_eq!(sol.history.len(), 1);
    assert_eq!(sol.history[0].alpha, 1.0);
    let (u_star, _) = p.dense(0, &p.x0);
    for t in 0..p.horizon {
        for i in 0..2 {
            let err = (sol.rollout.actions[t][i] - u_star[2 * t + i]).abs();
            assert!(err < 1e-8, "u[{t}][{i}] off by {err}");
        }
    }
    // The gains are the optimal feedback of every tail problem (for a linear-quadratic
    // problem they do not depend on the nominal).
    for t in 0..p.horizon {
        let (_, du_dx) = p.dense(t, &sol.rollout.states[t]);
        let err = (&sol.gains.gains[t] - du_dx.rows(0, 2)).amax();
        assert!(err < 1e-8, "K[{t}] off by {err}");
    }
    // Around the optimum the backward pass asks for no further step.
    let g = backward_pass(
        &p.linearize(&sol.rollout).unwrap(),
        &p.quadratize(&sol.rollout),
        0.0,
    )
    .unwrap();
    let largest = g.k.iter().map(|k| k.amax()).fold(0.0, f64::max);
    assert!(
        largest < 1e-8,
        "no further step at the optimum: {largest:e}"
    );
}

/// A damped pendulum, Euler-discretized, swung up from hanging (θ = 0) to upright (π).
struct Pendulum {
    horizon: usize,
}

const DT: f64 = 0.05;

impl Pendulum {
    fn step(x: &Vector, u: &Vector) -> Vector {
        let (th, w) = (x[0], x[1]);
        let acc = -9.81 * th.sin() - 0.1 * w + u[0];
        Vector::from_vec(vec![th + DT * w, w + DT * acc])
    }

    fn reward(x: &Vector, u: &Vector) -> f64 {
        -(x[0] - std::f64::consts::PI).powi(2) - 0.1 * x[1] * x[1] - 0.01 * u[0] * u[0]
    }

    fn jacobians(x: &Vector) -> (Matrix, Matrix) {
        let fx = Matrix::from_row_slice(2, 2, &[1.0, DT, -DT * 9.81 * x[0].cos(), 1.0 - 0.1 * DT]);
        let fu = Matrix::from_row_slice(2, 1, &[0.0, DT]);
        (fx, fu)
    }
}

impl Problem for Pendulum {
    type Aux = ();

    fn horizon(&self) -> usize {
        self.horizon
    }

    fn rollout(&self, policy: &Feedback) -> Result<Rollout<()>> {
        let mut x = Vector::zeros(2);
        let mut out = Rollout {
            states: vec![x.clone()],
            actions: vec![],
            rewards: vec![],
            aux: (),
        };
        for t in 0..self.horizon {
            let u = policy.action(t, &x);
            out.rewards.push(Self::reward(&x, &u));
            x = Self::step(&x, &u);
            out.actions.push(u);
            out.states.push(x.clone());
        }
        Ok(out)
    }

    fn linearize(&self, r: &Rollout<()>) -> Result<Vec<Linearization>> {
        (0..r.actions.len())
            .map(|t| {
                let (x, u) = (&r.states[t], &r.actions[t]);
                Ok(Linearization {
                    fx: central_differences(|x| Ok(Self::step(x, u)), x, 1e-6)?,
                    fu: central_differences(|u| Ok(Self::step(x, u)), u, 1e-6)?,
                })
            })
            .collect()
    }

    fn quadratize(&self, r: &Rollout<()>) -> Vec<QuadraticReward> {
        (0..r.actions.len())
            .map(|t| {
                let (x, u) = (&r.states[t], &r.actions[t]);
                QuadraticReward {
                    rx: Vector::from_vec(vec![-2.0 * (x[0] - std::f64::consts::PI), -0.2 * x[1]]),
                    ru: Vector::from_vec(vec![-0.02 * u[0]]),
                    rxx: Matrix::from_diagonal(&Vector::from_vec(vec![-2.0, -0.2])),
                    ruu: Matrix::from_element(1, 1, -0.02),
                    rux: Matrix::zeros(1, 2),
                }
            })
            .collect()
    }
}

#[test]
fn finite_difference_jacobians_match_the_analytic_ones() {
    let x = Vector::from_vec(vec![0.7, -1.3]);
    let u = Vector::from_vec(vec![2.0]);
    let (fx, fu) = Pendulum::jacobians(&x);
    let fx_fd = central_differences(|x| Ok(Pendulum::step(x, &u)), &x, 1e-6).unwrap();
    let fu_fd = central_differences(|u| Ok(Pendulum::step(&x, u)), &u, 1e-6).unwrap();
    assert!((fx - fx_fd).amax() < 1e-9);
    assert!((fu - fu_fd).amax() < 1e-9);
}

#[test]
fn forward_differences_are_exact_on_a_linear_map_and_first_order_on_a_quadratic() {
    // f(x) = A x + b: exact at any step; g(x) = (x₀², x₀ x₁): error ε/2 · ∂²g per column.
    let a = Matrix::from_row_slice(2, 2, &[1.5, -2.0, 0.25, 3.0]);
    let b = Vector::from_vec(vec![0.3, -0.7]);
    let x = Vector::from_vec(vec![0.7, -1.3]);
    let f = |x: &Vector| Ok(&a * x + &b);
    let d = forward_differences(f, &x, &f(&x).unwrap(), 0.1).unwrap();
    assert!((d - &a).amax() < 1e-12);
    let g = |x: &Vector| Ok(Vector::from_vec(vec![x[0] * x[0], x[0] * x[1]]));
    let eps = 1e-3;
    let d = forward_differences(g, &x, &g(&x).unwrap(), eps).unwrap();
    let exact = Matrix::from_row_slice(2, 2, &[2.0 * x[0], 0.0, x[1], x[0]]);
    // ∂²(x₀²)/∂x₀² = 2, ∂²(x₀x₁)/∂x₀² = 0, and nothing along x₁ is curved.
    let bias = Matrix::from_row_slice(2, 2, &[eps, 0.0, 0.0, 0.0]);
    assert!((d - exact - bias).amax() < 1e-12);
}

#[test]
fn the_pendulum_swings_up_with_a_monotonically_rising_return() {
    let p = Pendulum { horizon: 80 };
    let initial = zero_rollout(&p, 2, 1);
    let start = initial.total_reward();
    let config = DdpConfig {
        iterations: 50,
        ..DdpConfig::default()
    };
    let mut returns = vec![start];
    let sol = solve(&p, initial, &config, |it| returns.push(it.expected_return)).unwrap();
    assert!(returns.windows(2).all(|w| w[1] >= w[0]), "{returns:?}");
    let last = sol.rollout.states.last().unwrap();
    assert!(
        (last[0] - std::f64::consts::PI).abs() < 0.1,
        "ends upright: {last}"
    );
    assert!(
        sol.rollout.total_reward() > 0.3 * start,
        "{} vs {start}",
        sol.rollout.total_reward()
    );
}

#[test]
fn a_positive_definite_q_uu_raises_the_regularization_or_fails_cleanly() {
    // A reward that rewards large actions has no maximum: Q_uu is positive.
    let lin = vec![Linearization {
        fx: Matrix::identity(1, 1),
        fu: Matrix::identity(1, 1),
    }];
    let quad = vec![QuadraticReward {
        rx: Vector::zeros(1),
        ru: Vector::from_element(1, 1.0),
        rxx: Matrix::zeros(1, 1),
        ruu: Matrix::from_element(1, 1, 2.0),
        rux: Matrix::zeros(1, 1),
    }];
    assert!(backward_pass(&lin, &quad, 0.0).is_err());
    let g = backward_pass(&lin, &quad, 3.0).unwrap();
    assert!(g.q_uu[0][(0, 0)] < 0.0 && g.k[0][0].is_finite());
    let quad_nan = vec![QuadraticReward {
        ru: Vector::from_element(1, f64::NAN),
        ..quad[0].clone()
    }];
    assert!(backward_pass(&lin, &quad_nan, 3.0).is_err());
}

/// The linear-quadratic problem with its reward's gradient reversed, so that every
/// step DDP proposes lowers the true return; it counts the laws it scores and the
/// trajectories it linearizes.
struct Misled {
    inner: LinearQuadratic,
    reversed: bool,
    scored: std::sync::atomic::AtomicUsize,
    linearized: std::sync::atomic::AtomicUsize,
}

impl Misled {
    fn new(reversed: bool) -> Self {
        Self {
            inner: LinearQuadratic::new(),
            reversed,
            scored: Default::default(),
            linearized: Default::default(),
        }
    }
}

impl Problem for Misled {
    type Aux = ();

    fn horizon(&self) -> usize {
        self.inner.horizon()
    }

    fn rollout(&self, policy: &Feedback) -> Result<Rollout<()>> {
        self.inner.rollout(policy)
    }

    fn linearize(&self, r: &Rollout<()>) -> Result<Vec<Linearization>> {
        self.linearized
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.inner.linearize(r)
    }

    fn quadratize(&self, r: &Rollout<()>) -> Vec<QuadraticReward> {
        let mut quad = self.inner.quadratize(r);
        if self.reversed {
            for q in &mut quad {
                q.rx = -&q.rx;
                q.ru = -&q.ru;
            }
        }
        quad
    }

    fn score(&self, _policy: &Feedback, rollout: &Rollout<()>, _round: usize) -> Result<Score> {
        self.scored
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Ok(Score {
            value: rollout.total_reward(),
            successes: 0,
        })
    }
}

#[test]
fn the_line_search_scores_only_steps_that_raise_the_noiseless_return() {
    // The noisy score costs 32 rollouts on the biped; a candidate whose own return
    // falls is rejected whatever it says, so it must not be asked.
    let solve_counting = |reversed| {
        let p = Misled::new(reversed);
        let config = DdpConfig {
            iterations: 1,
            ..DdpConfig::default()
        };
        let start = zero_rollout(&p, 3, 2);
        let start_return = start.total_reward();
        let sol = solve(&p, start, &config, |_| {}).unwrap();
        (sol, start_return, p.scored.into_inner())
    };
    // Every step misled: each regularization and step size is rolled out and rejected
    // on its noiseless return, and only the nominal is scored.
    let (sol, start_return, scored) = solve_counting(true);
    assert_eq!(sol.history[0].alpha, 0.0, "no step accepted");
    assert_eq!(sol.rollout.total_reward(), start_return);
    assert_eq!(scored, 1);
    // The true gradient: the first step raises the return and is scored and accepted.
    let (sol, start_return, scored) = solve_counting(false);
    assert_eq!(sol.history[0].alpha, 1.0);
    assert!(sol.rollout.total_reward() > start_return);
    assert_eq!(scored, 2);
}

#[test]
fn without_an_accepted_step_the_distribution_reuses_the_last_linearization() {
    // When no step moves the nominal, the final backward pass (the distribution's
    // covariance) is around the trajectory the last iteration linearized; on the biped
    // linearizing it again costs 48 simulator steps per time step for the same numbers.
    let p = Misled::new(true);
    let config = DdpConfig {
        iterations: 3,
        ..DdpConfig::default()
    };
    let start = zero_rollout(&p, 3, 2);
    let sol = solve(&p, start.clone(), &config, |_| {}).unwrap();
    assert_eq!(
        sol.history.len(),
        1,
        "stops at the first rejected iteration"
    );
    assert_eq!(p.linearized.load(std::sync::atomic::Ordering::Relaxed), 1);
    // The covariance is the backward pass around the start, computed here afresh.
    let mut mu = config.mu_init;
    let fresh = regularized_backward_pass(
        &p.inner.linearize(&start).unwrap(),
        &p.quadratize(&start),
        &mut mu,
        &config,
    )
    .unwrap();
    assert_eq!(sol.gains.q_uu, fresh.q_uu);
    // The law kept is the start's (open loop here), with no feedforward step.
    assert!(sol.gains.gains.iter().all(|g| g.iter().all(|&v| v == 0.0)));
    assert!(sol.gains.k.iter().all(|k| k.iter().all(|&v| v == 0.0)));
}

/// The linear-quadratic problem with a non-finite linearization: every backward pass
/// fails, whatever μ.
struct Unlinearizable(LinearQuadratic);

impl Problem for Unlinearizable {
    type Aux = ();

    fn horizon(&self) -> usize {
        self.0.horizon
    }

    fn rollout(&self, policy: &Feedback) -> Result<Rollout<()>> {
        self.0.rollout(policy)
    }

    fn linearize(&self, r: &Rollout<()>) -> Result<Vec<Linearization>> {
        let mut lin = self.0.linearize(r)?;
        lin[3].fu[(0, 0)] = f64::NAN;
        Ok(lin)
    }

    fn quadratize(&self, r: &Rollout<()>) -> Vec<QuadraticReward> {
        self.0.quadratize(r)
    }
}

#[test]
fn a_backward_pass_that_always_fails_ends_at_mu_max_and_an_infinite_mu_max_is_refused() {
    let p = Unlinearizable(LinearQuadratic::new());
    let initial = zero_rollout(&p, 3, 2);
    let start = initial.total_reward();
    let config = DdpConfig::default();
    let mut seen = Vec::new();
    // Without the exit this loops for ever: μ grows ×4 to past mu_max, and the search ends.
    let Err(err) = solve(&p, initial, &config, |it| seen.push(*it)) else {
        panic!("a backward pass that always fails cannot give a solution");
    };
    assert!(format!("{err:#}").contains("mu_max"), "{err:#}");
    // The one iteration reported took no step, its μ past mu_max.
    assert_eq!(seen.len(), 1);
    assert_eq!((seen[0].alpha, seen[0].expected_return), (0.0, start));
    assert!(seen[0].mu > config.mu_max, "{}", seen[0].mu);
    for bad in [f64::INFINITY, f64::NAN] {
        let c = DdpConfig {
            mu_max: bad,
            ..DdpConfig::default()
        };
        let e = format!("{:#}", c.validate().unwrap_err());
        assert!(e.contains("mu_max"), "{e}");
        let p = Unlinearizable(LinearQuadratic::new());
        assert!(solve(&p, zero_rollout(&p, 3, 2), &c, |_| {}).is_err());
    }
}

/// The pendulum, scored as if fresh noise from round `from` on made every law whose
/// return is above `threshold` fail its noisy trials (and the others succeed).
struct Fragile {
    pendulum: Pendulum,
    from: usize,
    threshold: f64,
}

impl Problem for Fragile {
    type Aux = ();

    fn horizon(&self) -> usize {
        self.pendulum.horizon()
    }

    fn rollout(&self, policy: &Feedback) -> Result<Rollout<()>> {
        self.pendulum.rollout(policy)
    }

    fn linearize(&self, r: &Rollout<()>) -> Result<Vec<Linearization>> {
        self.pendulum.linearize(r)
    }

    fn quadratize(&self, r: &Rollout<()>) -> Vec<QuadraticReward> {
        self.pendulum.quadratize(r)
    }

    fn score(&self, _: &Feedback, rollout: &Rollout<()>, round: usize) -> Result<Score> {
        let value = rollout.total_reward();
        let fails = round >= self.from && value > self.threshold;
        Ok(Score {
            value,
            successes: usize::from(!fails),
        })
    }
}

#[test]
fn a_step_that_fresh_noise_shows_fragile_is_taken_back() {
    // Unscored, DDP's first two steps reach returns r1 < r2. Then, from round 2, every
    // law above (r1 + r2) / 2 fails its noisy trials: the law after the second step loses
    // a success the one before it keeps, so DDP returns to r1's law and stops.
    let config = DdpConfig {
        iterations: 50,
        ..DdpConfig::default()
    };
    let run = |from, threshold| {
        let p = Fragile {
            pendulum: Pendulum { horizon: 80 },
            from,
            threshold,
        };
        solve(&p, zero_rollout(&p, 2, 1), &config, |_| {}).unwrap()
    };
    let free = run(usize::MAX, f64::INFINITY);
    assert!(free.history.len() > 3 && free.history[..2].iter().all(|it| it.alpha > 0.0));
    let (r1, r2) = (
        free.history[0].expected_return,
        free.history[1].expected_return,
    );
    assert!(r2 > r1, "{r1} {r2}");
    let taken_back = run(2, 0.5 * (r1 + r2));
    assert_eq!(taken_back.history.len(), 3, "{:?}", taken_back.history);
    let last = &taken_back.history[2];
    assert_eq!(last.alpha, 0.0);
    assert_eq!(last.successes, 1);
    assert_eq!(last.expected_return, r1);
    assert_eq!(last.improvement, r1 - r2);
    assert_eq!(taken_back.rollout.total_reward(), r1);
    assert_eq!(taken_back.rollout.actions, free_first_step_actions(&config));
}

/// The actions of the law after DDP's first step on the unscored pendulum.
fn free_first_step_actions(config: &DdpConfig) -> Vec<Vector> {
    let p = Pendulum { horizon: 80 };
    let one = DdpConfig {
        iterations: 1,
        ..*config
    };
    solve(&p, zero_rollout(&p, 2, 1), &one, |_| {})
        .unwrap()
        .rollout
        .actions
}
