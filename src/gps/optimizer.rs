//! The optimizers behind one interface: minimize a scalar loss of a [`PolicyNet`].
//! LBFGS (Burn's, with a strong-Wolfe line search) for softplus nets, gradient descent
//! with a backtracking line search for ReLU nets (the paper's choice), and fixed-step
//! stochastic gradient descent (with optional momentum) and Adam.

use anyhow::{Result, bail, ensure};
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{
    AdamConfig, GradientsParams, LBFGSConfig, LineSearchFn, SgdConfig, momentum::MomentumConfig,
};
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::policy::PolicyNet;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Lbfgs,
    /// Steepest descent with a backtracking (Armijo) line search: monotone, and its
    /// step follows the objective's scale (GPS's Φ ranges over 10⁴–10⁶), as minFunc's
    /// `sd` does.
    #[serde(rename = "gradient_descent")]
    GradientDescent,
    /// Fixed-step (stochastic) gradient descent, with optional momentum.
    Sgd,
    Adam,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    pub method: Method,
    /// LBFGS and gradient descent: most iterations (each a line search, evaluations
    /// capped at 5/4 of them + 5). SGD/Adam: gradient steps.
    pub iterations: usize,
    /// SGD/Adam step size (LBFGS starts its line search at 1, gradient descent at
    /// min(1, 1/‖g‖₁) and then at the step a quadratic model of the last decrease gives).
    pub learning_rate: f64,
    /// SGD momentum (0 = plain gradient descent).
    pub momentum: f64,
    /// LBFGS memory.
    pub history: usize,
    /// SGD/Adam: trajectories per step, drawn at random (0 = every sample every step).
    /// Used by the supervised initialization.
    pub minibatch: usize,
    /// SGD/Adam, feed-forward nets: time steps per step, drawn at random from every
    /// sample (decorrelated, unlike whole trajectories); 0 = use `minibatch`. Used by
    /// the supervised initialization.
    pub minibatch_steps: usize,
    /// SGD/Adam: the step size decays from `learning_rate` to this along a half cosine
    /// (absent: constant).
    pub final_learning_rate: Option<f64>,
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        Self {
            method: Method::Lbfgs,
            iterations: 50,
            learning_rate: 1e-3,
            momentum: 0.0,
            history: 20,
            minibatch: 0,
            minibatch_steps: 0,
            final_learning_rate: None,
        }
    }
}

impl OptimizerConfig {
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.iterations >= 1,
            "optimizer.iterations must be at least 1"
        );
        ensure!(
            self.learning_rate.is_finite() && self.learning_rate > 0.0,
            "optimizer.learning_rate must be positive"
        );
        ensure!(
            (0.0..1.0).contains(&self.momentum),
            "optimizer.momentum must be in [0, 1)"
        );
        ensure!(self.history >= 1, "optimizer.history must be at least 1");
        let line_search = matches!(self.method, Method::Lbfgs | Method::GradientDescent);
        ensure!(
            self.minibatch == 0 || !line_search,
            "optimizer.minibatch needs method = \"sgd\" or \"adam\" (a line search wants the whole batch)"
        );
        ensure!(
            self.minibatch_steps == 0 || !line_search,
            "optimizer.minibatch_steps needs method = \"sgd\" or \"adam\" (a line search wants the whole batch)"
        );
        ensure!(
            self.momentum == 0.0 || self.method == Method::Sgd,
            "optimizer.momentum needs method = \"sgd\""
        );
        ensure!(
            self.final_learning_rate
                .is_none_or(|lr| lr.is_finite() && lr > 0.0),
            "optimizer.final_learning_rate must be positive"
        );
        Ok(())
    }

    /// The step size of step `step` (of `iterations`).
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        match self.final_learning_rate {
            None => self.learning_rate,
            Some(last) => {
                let progress = step as f64 / (self.iterations.max(2) - 1) as f64;
                let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos());
                last + (self.learning_rate - last) * cosine
            }
        }
    }
}

/// Burn's SGD (with momentum when asked) or Adam.
fn first_order(config: &OptimizerConfig) -> Result<burn::optim::ModuleOptimizer> {
    Ok(match config.method {
        Method::Sgd => SgdConfig::new()
            .with_momentum((config.momentum > 0.0).then(|| {
                MomentumConfig::new()
                    .with_momentum(config.momentum)
                    .with_dampening(0.0)
            }))
            .init(),
        Method::Adam => AdamConfig::new().init(),
        Method::Lbfgs | Method::GradientDescent => {
            bail!("{:?} runs its own line search", config.method)
        }
    })
}

/// What an optimization did.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct OptimizeReport {
    pub initial_loss: f64,
    pub final_loss: f64,
    pub evaluations: usize,
}

/// Minimizes `loss` from `net`. The loss must be a scalar on an autodiff device. A
/// non-finite loss at the start or the end is an error; the best finite point seen is
/// what gradient descent and Adam return.
pub fn minimize(
    config: &OptimizerConfig,
    net: PolicyNet,
    mut loss: impl FnMut(&PolicyNet) -> Tensor<1>,
) -> Result<(PolicyNet, OptimizeReport)> {
    minimize_with(config, net, |m| {
        let l = loss(m);
        let value = l.clone().into_scalar::<f64>();
        (value, GradientsParams::from_grads(l.backward(), m))
    })
}

/// [`minimize`] for a loss that computes its own value and gradient (as
/// [`super::objective::loss_and_gradient_by_chunks`] does).
pub fn minimize_with(
    config: &OptimizerConfig,
    net: PolicyNet,
    mut loss_and_gradient: impl FnMut(&PolicyNet) -> (f64, GradientsParams),
) -> Result<(PolicyNet, OptimizeReport)> {
    config.validate()?;
    let mut evaluations = 0usize;
    let mut evaluate = |m: &PolicyNet| -> (f64, GradientsParams) {
        evaluations += 1;
        loss_and_gradient(m)
    };
    let (initial_loss, first_grads) = evaluate(&net);
    if !initial_loss.is_finite() {
        bail!("the objective is not finite at the start of optimization ({initial_loss})");
    }
    let (net, final_loss) = match config.method {
        Method::Lbfgs => {
            drop(first_grads);
            let mut lbfgs = LBFGSConfig::new()
                .with_max_iter(config.iterations)
                .with_history_size(config.history)
                .with_max_eval(Some(config.iterations * 5 / 4 + 5))
                .with_line_search_fn(LineSearchFn::StrongWolfe)
                .init();
            let mut saw_nan = false;
            let (net, value) = lbfgs.step(1.0, net, |m: PolicyNet| {
                let (v, g) = evaluate(&m);
                if v.is_finite() {
                    (v, g)
                } else {
                    saw_nan = true;
                    (f64::MAX, g)
                }
            });
            if saw_nan {
                eprintln!("warning: LBFGS met a non-finite objective during its line search");
            }
            (net, value)
        }
        Method::GradientDescent => {
            let budget = config.iterations * 5 / 4 + 5;
            gradient_descent(
                config.iterations,
                budget,
                net,
                initial_loss,
                first_grads,
                evaluate,
            )
        }
        Method::Sgd | Method::Adam => {
            let mut optim = first_order(config)?;
            let mut net = net;
            let mut grads = first_grads;
            let mut best = (initial_loss, net.clone());
            for step in 0..config.iterations {
                net = optim.step(config.learning_rate_at(step), net, grads);
                let (v, g) = evaluate(&net);
                if !v.is_finite() {
                    eprintln!("warning: gradient descent diverged; keeping the best point");
                    break;
                }
                if v < best.0 {
                    best = (v, net.clone());
                }
                grads = g;
            }
            (best.1, best.0)
        }
    };
    if !final_loss.is_finite() || final_loss == f64::MAX {
        bail!("the objective is not finite after optimization ({final_loss})");
    }
    Ok((
        net,
        OptimizeReport {
            initial_loss,
            final_loss,
            evaluations,
        },
    ))
}

/// Armijo's sufficient decrease: f(θ + t d) ≤ f(θ) + c₁ t gᵀd.
const ARMIJO: f64 = 1e-4;

/// Steepest descent with a backtracking line search, minFunc's `sd`: the first step
/// tries t = min(1, 1/‖g‖₁), later ones t = min(1, 2 Δf / gᵀd) (the step at which a
/// quadratic model repeats the last decrease); a step that fails Armijo's condition (or
/// meets a non-finite objective) shrinks by quadratic interpolation, kept within
/// [0.1 t, 0.5 t]. Stops after `iterations` steps, `budget` evaluations, or when a step
/// no longer moves the parameters or the objective.
fn gradient_descent(
    iterations: usize,
    budget: usize,
    net: PolicyNet,
    initial_loss: f64,
    first_grads: GradientsParams,
    mut evaluate: impl FnMut(&PolicyNet) -> (f64, GradientsParams),
) -> (PolicyNet, f64) {
    let dtype = parameter_dtype(&net);
    let mut theta = net.flat_parameters();
    let mut g = flat_gradient(&net, &first_grads);
    let (mut net, mut f) = (net, initial_loss);
    let mut evaluations = 1usize;
    let mut t = (1.0 / g.iter().map(|x| x.abs()).sum::<f64>()).min(1.0);
    for _ in 0..iterations {
        // d = −g, so gᵀd = −‖g‖².
        let gtd = -g.iter().map(|x| x * x).sum::<f64>();
        if !(gtd < 0.0 && t.is_finite() && t > 0.0) {
            break;
        }
        let accepted = loop {
            if evaluations >= budget {
                break None;
            }
            let trial: Vec<f64> = theta.iter().zip(&g).map(|(x, gx)| x - t * gx).collect();
            let trial_net = net.clone().with_flat_parameters(&trial, dtype);
            let (f_new, grads) = evaluate(&trial_net);
            evaluations += 1;
            if f_new.is_finite() && f_new <= f + ARMIJO * t * gtd {
                break Some((trial, trial_net, f_new, grads));
            }
            let shrunk = if f_new.is_finite() {
                -gtd * t * t / (2.0 * (f_new - f - t * gtd))
            } else {
                0.5 * t
            };
            t = shrunk.clamp(0.1 * t, 0.5 * t);
            let largest_move = t * g.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            if largest_move < 1e-12 {
                break None;
            }
        };
        let Some((trial, trial_net, f_new, grads)) = accepted else {
            break;
        };
        let decrease = f_new - f;
        (theta, net, f) = (trial, trial_net, f_new);
        g = flat_gradient(&net, &grads);
        if decrease.abs() <= 1e-12 * f.abs() {
            break;
        }
        let gtd_new = -g.iter().map(|x| x * x).sum::<f64>();
        t = (2.0 * decrease / gtd_new).min(1.0);
    }
    (net, f)
}

/// The gradient of every trainable value, in the order of
/// [`PolicyNet::flat_parameters`](crate::policy::PolicyNet::flat_parameters) (zero where a value has none: a frozen one).
pub(crate) fn flat_gradient(net: &PolicyNet, grads: &GradientsParams) -> Vec<f64> {
    struct Collect<'a> {
        grads: &'a GradientsParams,
        values: Vec<f64>,
    }
    impl ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            match self.grads.get::<D>(param.id) {
                Some(g) => self
                    .values
                    .extend(crate::policy::inference::tensor_values(&g)),
                None => self
                    .values
                    .extend(std::iter::repeat_n(0.0, param.val().shape().num_elements())),
            }
        }
    }
    let mut c = Collect {
        grads,
        values: Vec::new(),
    };
    net.visit(&mut c);
    c.values
}

fn parameter_dtype(net: &PolicyNet) -> burn::tensor::DType {
    net.output.weight.val().dtype()
}

/// Stochastic gradient descent or Adam on minibatches: `batch_loss(net, step)` is the
/// loss of the step's minibatch. Returns the final network (minibatch losses are too
/// noisy to pick a best one by); the report's losses are the first and the mean of the
/// last ten minibatches.
pub fn minimize_stochastic(
    config: &OptimizerConfig,
    mut net: PolicyNet,
    mut batch_loss_and_gradient: impl FnMut(&PolicyNet, usize) -> (f64, GradientsParams),
) -> Result<(PolicyNet, OptimizeReport)> {
    config.validate()?;
    let mut optim = first_order(config)?;
    let mut losses = Vec::with_capacity(config.iterations);
    for step in 0..config.iterations {
        let (value, grads) = batch_loss_and_gradient(&net, step);
        if !value.is_finite() {
            bail!("the objective is not finite at step {step} of optimization ({value})");
        }
        losses.push(value);
        net = optim.step(config.learning_rate_at(step), net, grads);
    }
    let tail = &losses[losses.len().saturating_sub(10)..];
    Ok((
        net,
        OptimizeReport {
            initial_loss: losses[0],
            final_loss: tail.iter().sum::<f64>() / tail.len() as f64,
            evaluations: losses.len(),
        },
    ))
}
