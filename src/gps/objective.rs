//! The losses GPS optimizes, as Burn functions of the policy's log-likelihoods.
//!
//! For the samples ζ_1..ζ_m of one terrain, the regularized, self-normalized
//! importance-sampled estimate of the return is
//!
//! ```text
//! Φ(θ) = Σ_t [ Σ_i w_t^i r_t^i + w_r log Z_t ],   w_t^i = ρ_t^i / Z_t,   Z_t = Σ_i ρ_t^i,
//! log ρ_t^i = Σ_{s≤t} log π_θ(u_s^i | x^i_{1:s}) − log q(ζ^i_{1:t}),
//! ```
//!
//! computed in log space (cumulative sums and log-sum-exp), normalized within each
//! terrain and summed over terrains. `Z_t` has no `1/m`: that changes Φ by a constant.
//!
//! # What is tested
//!
//! Φ here: cumulative log-ratios `Σ_{s≤t} log π − log q(ζ_{1:t})`,
//! weights normalized per time step within each terrain by log-sum-exp, the `w_r log Z_t`
//! regularizer, and the same sum without it as the estimate that compares policies.
//! Tests check it against independent truths: weights sum to one at every step and
//! terrain; a constant added to every `log q` leaves the estimate unchanged and shifts Φ
//! by exactly `−w_r·T·terrains·c` (`Z_t` has no `1/m` and the regularizer is `log Z_t`,
//! so Φ itself is unchanged only up to that θ-independent constant); one sample per
//! terrain and `w_r = 0` give the plain sum of rewards; autodiff gradients of Φ and of
//! the supervised loss match central differences in f64 to 1e-5 for all six nets with
//! both unit types, the recurrent ones through 50 steps; the supervised loss equals the
//! Gaussian density written out by hand; ndarray and flex agree to 1e-4; LBFGS fits a
//! deep 50 student to a known deep 50 teacher's noisy actions (loss 4.21 against the
//! teacher's own 4.37).
//!
//! # Choices the paper leaves open, and the reasons
//!
//! - **The policy's noise is held fixed while Φ is optimized**: at `gps.policy_std`
//!   (10 N·m on every joint in the configs, which also draw the on-policy samples with
//!   it) or, without that key, at the value the supervised fit gave it. With a learned noise Φ is unbounded: `log Z_t` grows
//!   without limit as σ → 0 around any single sample the network can match, and LBFGS
//!   found exactly that (Φ → +3·10⁸ on the smoke run).
//! - **The guiding samples are SIMBICON's own torques plus DDP's offsets and noise**
//!   (`ddp.base = "demonstrator"`, see [`crate::ddp::biped`]): the distribution's mean is SIMBICON with its
//!   state machine, not a time-indexed linear law, so its density is computed by
//!   replaying SIMBICON along each sample. DDP finds no robust improvement on top of it,
//!   and the configs widen its noise (temperature 10⁻²).
//! - **Policy input 29** (the lowest sole's height above the ground below it) is terrain
//!   information beyond the paper's list (state without horizontal position, height above
//!   the ground, velocities, contacts, segment positions relative to the trunk). It made no
//!   difference on deep 50's validation terrains (`experiments/results/README.md`,
//!   ablations), so the configs hide it (`ignored_features = [29]`: its standardized
//!   input held at 0); `experiments/ablations/deep50-with-feature-29.toml` shows it again.
//!   The runs before this change, `models/reference/deep50-paper/` among them, saw it.
//! - **DAgger, as an option** (`<net>-dagger.toml`, Ross et al. 2011): before the guiding
//!   samples came from SIMBICON itself, a deep 50 net fitted to them walked 14–16% of its
//!   training trials and GPS from there never recovered; SIMBICON can be asked for
//!   its torque in any state, so the network's own trials are relabeled and added, round
//!   after round. The guiding samples themselves, Φ and Algorithm 1 are unchanged.
//! - **θ* is sampled too**: once before the first iteration and after every rejection
//!   (Algorithm 1's optional resampling). Otherwise θ* is judged only on off-policy DDP
//!   samples, which flatter it, while each candidate is judged on its own.
//! - **Torques are penalized as commanded**, before the motors' limits, as in the paper's
//!   reward; a fallen policy that commands 10⁴ N·m scores accordingly. (Saturating the
//!   policy's output instead makes `log q` of the saturated samples meaningless, and Φ
//!   exploited that too.)
//! - The gradient is computed on column chunks of the batch in parallel threads (exact
//!   chain rule, tested against the whole-batch gradient to 1e-9), each chunk on its own
//!   copy of the network: concurrent backward passes over shared graph nodes race in
//!   Burn's autodiff.

use std::ops::Range;

use anyhow::{Result, ensure};
use burn::tensor::{DType, Device, Tensor, TensorData};

/// The importance-sampling inputs of a set of samples, all `[T, N]` (time-major), with
/// the columns of each terrain.
///
/// They are held in f64 on the CPU backends (flex, ndarray), and Φ is then computed in
/// f64 from the network's f32 `log π`: `log ρ` is a cumulative sum over 700 steps of
/// terms whose sum reaches about 10⁴, where f32's rounding alone is about 10⁻² nat. On
/// wgpu they stay f32.
pub struct ImportanceBatch {
    /// `log q(ζ_{1:t})` of every sample's prefix under the sampling mixture.
    pub log_q: Tensor<2>,
    /// `r(x_t, u_t)`.
    pub rewards: Tensor<2>,
    /// The samples (columns) of each terrain.
    pub groups: Vec<Range<usize>>,
    /// `1` at the steps whose action a sample's return depends on, `0` after an
    /// absorbing failure (the failure-aware return): there `log π` does not enter
    /// `log ρ`, and `log q` holds its value at the failure, so the weight of a fallen
    /// sample cannot be moved by what the policy would do on the ground. `None`: every
    /// step is live (the paper's return), and Φ is computed as before, bit for bit.
    pub live: Option<Tensor<2>>,
}

impl ImportanceBatch {
    /// From per-sample rows (`log_q[i][t]`, `rewards[i][t]`), grouped by terrain.
    pub fn new(
        log_q: &[impl AsRef<[f64]>],
        rewards: &[impl AsRef<[f64]>],
        steps: usize,
        groups: Vec<Range<usize>>,
        device: &Device,
    ) -> Result<Self> {
        let n = log_q.len();
        ensure!(
            n == rewards.len(),
            "log q and rewards differ in sample count"
        );
        ensure!(
            groups.iter().map(|g| g.len()).sum::<usize>() == n
                && groups.iter().all(|g| !g.is_empty() && g.end <= n),
            "terrain groups must cover every sample once"
        );
        fn to_tensor(
            rows: &[impl AsRef<[f64]>],
            steps: usize,
            device: &Device,
        ) -> Result<Tensor<2>> {
            let dtype = ImportanceBatch::dtype_on(device);
            let n = rows.len();
            let mut v = vec![0f64; steps * n];
            for (i, row) in rows.iter().enumerate() {
                let row = row.as_ref();
                ensure!(
                    row.len() >= steps,
                    "sample {i} is shorter than {steps} steps"
                );
                for t in 0..steps {
                    ensure!(
                        row[t].is_finite(),
                        "sample {i} has a non-finite value at step {t}"
                    );
                    v[t * n + i] = row[t];
                }
            }
            Ok(Tensor::from_data(
                TensorData::new(v, [steps, n]),
                (device, dtype),
            ))
        }
        Ok(Self {
            log_q: to_tensor(log_q, steps, device)?,
            rewards: to_tensor(rewards, steps, device)?,
            groups,
            live: None,
        })
    }

    /// The batch with sample `i`'s first `live_steps[i]` steps live and the rest
    /// absorbed ([`Self::live`]). The caller freezes `log q` after them.
    pub fn with_live_steps(mut self, live_steps: &[usize], device: &Device) -> Self {
        let [steps, n] = self.log_q.dims();
        assert_eq!(live_steps.len(), n, "one count of live steps per sample");
        let mut v = vec![0f64; steps * n];
        for (i, &live) in live_steps.iter().enumerate() {
            for t in 0..live.min(steps) {
                v[t * n + i] = 1.0;
            }
        }
        self.live = Some(Tensor::from_data(
            TensorData::new(v, [steps, n]),
            (device, self.log_q.dtype()),
        ));
        self
    }

    /// The precision Φ is computed in on `device`: f64 on the CPU backends, f32 on wgpu
    /// (whose f64, where a driver has it at all, is not relied on).
    pub fn dtype_on(device: &Device) -> DType {
        #[cfg(feature = "wgpu")]
        if matches!(
            device.clone().inner().as_dispatch(),
            burn::backend::DispatchDevice::Cube(_)
        ) {
            return DType::F32;
        }
        if device.supports_dtype(DType::F64) {
            DType::F64
        } else {
            DType::F32
        }
    }

    /// Terrain `g`'s columns alone, as a batch of one terrain.
    pub fn terrain(&self, g: usize) -> ImportanceBatch {
        let range = self.groups[g].clone();
        let [t_len, _] = self.log_q.dims();
        ImportanceBatch {
            log_q: self.log_q.clone().slice([0..t_len, range.clone()]),
            rewards: self.rewards.clone().slice([0..t_len, range.clone()]),
            live: self
                .live
                .as_ref()
                .map(|m| m.clone().slice([0..t_len, range.clone()])),
            groups: std::iter::once(0..range.len()).collect(),
        }
    }
}

/// Φ and the estimate without the regularizer, both scalars (`[1]`) to maximize.
pub struct Objective {
    pub phi: Tensor<1>,
    pub estimate: Tensor<1>,
}

/// `log Σ_i exp(x_i)` along `dim`, shifted by the (constant) maximum for stability.
fn log_sum_exp(x: Tensor<2>, dim: usize) -> Tensor<2> {
    let m = x.clone().max_dim(dim).detach();
    (x - m.clone()).exp().sum_dim(dim).log() + m
}

/// `log ρ_t^i`: `[T, N]`, in `log q`'s precision (the cast is differentiable, so the
/// gradient reaches `log π` in its own); only the live steps' `log π` count.
fn log_ratios(log_pi: Tensor<2>, batch: &ImportanceBatch) -> Tensor<2> {
    let log_pi = log_pi.cast(batch.log_q.dtype());
    let log_pi = match &batch.live {
        Some(live) => log_pi * live.clone(),
        None => log_pi,
    };
    log_pi.cumsum(0) - batch.log_q.clone()
}

/// One terrain's normalized weights `w_t^i = ρ_t^i / Z_t` and `log Z_t`, from its
/// `log ρ` (`[T, n]`): what [`gps_objective`] weighs the rewards with.
fn terrain_weights(log_rho: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    let log_z = log_sum_exp(log_rho.clone(), 1);
    ((log_rho - log_z.clone()).exp(), log_z)
}

/// The normalized weights `w_t^i` (`[T, N]`) the objective uses, summing to one over
/// each terrain's samples at every step.
pub fn normalized_weights(log_pi: Tensor<2>, batch: &ImportanceBatch) -> Tensor<2> {
    let log_rho = log_ratios(log_pi, batch);
    let [t_len, _] = log_rho.dims();
    let parts = batch
        .groups
        .iter()
        .map(|g| terrain_weights(log_rho.clone().slice([0..t_len, g.clone()])).0)
        .collect();
    Tensor::cat(parts, 1)
}

/// Φ with regularizer weight `w_r`, from the policy's `log π(u_t | x_{1:t})` (`[T, N]`).
pub fn gps_objective(log_pi: Tensor<2>, batch: &ImportanceBatch, w_r: f64) -> Objective {
    let log_rho = log_ratios(log_pi, batch);
    let [t_len, _] = log_rho.dims();
    let mut estimate: Option<Tensor<1>> = None;
    let mut regularizer: Option<Tensor<1>> = None;
    for g in &batch.groups {
        let lr = log_rho.clone().slice([0..t_len, g.clone()]);
        let r = batch.rewards.clone().slice([0..t_len, g.clone()]);
        let (w, log_z) = terrain_weights(lr);
        let e = (w * r).sum();
        let z = log_z.sum();
        estimate = Some(match estimate {
            Some(acc) => acc + e,
            None => e,
        });
        regularizer = Some(match regularizer {
            Some(acc) => acc + z,
            None => z,
        });
    }
    let estimate = estimate.expect("at least one terrain");
    let phi = estimate.clone() + regularizer.expect("at least one terrain").mul_scalar(w_r);
    Objective { phi, estimate }
}

/// The supervised loss of GPS's initialization: the negative mean log-likelihood of the
/// guiding samples' actions.
pub fn supervised_loss(log_pi: Tensor<2>) -> Tensor<1> {
    log_pi.mean().neg()
}

/// [`supervised_loss`] over the steps `mask` keeps (`[T, N]`, 1 or 0; `None`: all).
pub fn masked_supervised_loss(log_pi: Tensor<2>, mask: Option<&Tensor<2>>) -> Tensor<1> {
    match mask {
        None => supervised_loss(log_pi),
        Some(m) => (log_pi * m.clone()).sum().div(m.clone().sum()).neg(),
    }
}

/// Column chunks the network runs on in [`loss_and_gradient_by_chunks`]: fixed, not the
/// number of threads, so that a run's numbers do not depend on the cores it ran on (the
/// chunks' sums round differently); 2 is what `train` ran with on 2 cores before.
pub const CHUNKS: usize = 2;

/// A loss `f(log π)` of the log-likelihoods of every sample, and its gradient, with the
/// network run on column chunks of the batch in parallel threads: each chunk's forward
/// pass and backward pass run on their own thread, and only the cheap `f` sees all
/// samples. Exactly the chain rule: `∇θ f = Σ_c J_cᵀ ∂f/∂(log π_c)`. Burn's autodiff
/// runs a backward pass on one thread, and the elementwise work of the network's
/// hidden layers dominates the cost, so this halves it on two cores.
pub fn loss_and_gradient_by_chunks(
    net: &crate::policy::PolicyNet,
    chunks: &[crate::policy::TrajectoryBatch],
    log_pi: impl Fn(&crate::policy::PolicyNet, &crate::policy::TrajectoryBatch) -> Tensor<2> + Sync,
    loss: impl FnOnce(Tensor<2>) -> Tensor<1>,
) -> (f64, burn::optim::GradientsParams) {
    use burn::optim::GradientsParams;
    use rayon::prelude::*;

    // Each chunk gets its own copy of the network: the same parameter ids, fresh leaf
    // tensors, so the chunks' graphs share no node and their backward passes can run at
    // once (concurrent backward passes over shared nodes race in Burn's autodiff).
    let values = net.flat_parameters();
    let dtype = net.log_std.val().dtype();
    let copies: Vec<crate::policy::PolicyNet> = chunks
        .iter()
        .map(|_| net.clone().with_flat_parameters(&values, dtype))
        .collect();
    // Each chunk's log-likelihoods, with their graphs.
    let parts: Vec<Tensor<2>> = chunks
        .par_iter()
        .zip(&copies)
        .map(|(c, copy)| log_pi(copy, c))
        .collect();
    // ∂f/∂(log π) through a small graph on a leaf holding all samples.
    let leaf = Tensor::cat(parts.iter().map(|p| p.clone().detach()).collect(), 1).require_grad();
    let value = loss(leaf.clone());
    let loss_value = value.clone().into_scalar::<f64>();
    let outer = value.backward();
    let upstream = leaf.grad(&outer).expect("the loss depends on log π");
    let [t_len, _] = upstream.dims();
    let mut start = 0;
    let weights: Vec<Tensor<2>> = parts
        .iter()
        .map(|p| {
            let n = p.dims()[1];
            let w = upstream.clone().slice([0..t_len, start..start + n]);
            start += n;
            w
        })
        .collect();
    // Each chunk's vector-Jacobian product, in parallel.
    let per_chunk: Vec<GradientsParams> = parts
        .into_par_iter()
        .zip(weights)
        .zip(&copies)
        .map(|((p, w), copy)| GradientsParams::from_grads((p * w.detach()).sum().backward(), copy))
        .collect();
    (loss_value, sum_gradients(net, &per_chunk))
}

/// A loss that is a sum of independent parts, `Σ_g f_g(log π_g)` (Φ is a sum over
/// terrains), and its gradient: each part's network chunks run as in
/// [`loss_and_gradient_by_chunks`], one part after another, so that only one part's
/// graphs are alive at a time, never the whole batch's. The parts' values and gradients
/// are added in order: the numbers do not depend on the machine.
pub fn loss_and_gradient_by_parts(
    net: &crate::policy::PolicyNet,
    parts: &[Vec<crate::policy::TrajectoryBatch>],
    log_pi: impl Fn(&crate::policy::PolicyNet, &crate::policy::TrajectoryBatch) -> Tensor<2> + Sync,
    loss: impl Fn(usize, Tensor<2>) -> Tensor<1>,
) -> (f64, burn::optim::GradientsParams) {
    let mut value = 0.0;
    let mut grads = Vec::with_capacity(parts.len());
    for (g, chunks) in parts.iter().enumerate() {
        let (v, grad) = loss_and_gradient_by_chunks(net, chunks, &log_pi, |lp| loss(g, lp));
        value += v;
        grads.push(grad);
    }
    (value, sum_gradients(net, &grads))
}

/// `Σ_k parts[k]`, parameter by parameter, in order.
fn sum_gradients(
    net: &crate::policy::PolicyNet,
    parts: &[burn::optim::GradientsParams],
) -> burn::optim::GradientsParams {
    use burn::module::{Module, ModuleVisitor, Param};
    use burn::optim::GradientsParams;

    struct Sum<'a> {
        parts: &'a [GradientsParams],
        total: GradientsParams,
    }
    impl ModuleVisitor for Sum<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let mut acc: Option<Tensor<D>> = None;
            for g in self.parts.iter().filter_map(|p| p.get::<D>(param.id)) {
                acc = Some(match acc {
                    Some(a) => a + g,
                    None => g,
                });
            }
            if let Some(a) = acc {
                self.total.register(param.id, a);
            }
        }
    }
    let mut sum = Sum {
        parts,
        total: GradientsParams::new(),
    };
    net.visit(&mut sum);
    sum.total
}
