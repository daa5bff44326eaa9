//! The policies: shallow, deep and recurrent networks from the 30 task features to the
//! 6 joint torques, with a Gaussian output noise. The trainable network is a Burn module
//! ([`PolicyNet`]); fixed input and output statistics ([`Normalization`]) are computed
//! from the training samples and saved beside it; [`inference`] evaluates a copy of the
//! weights with plain nalgebra inside the simulator.
//!
//! # The networks and their sizes
//!
//! Parameter counts (`train --config <net> --describe` prints them):
//!
//! | net | weights and biases | + noise model | paper |
//! |---|---|---|---|
//! | shallow 50 | 1856 | 1862 | 1880 |
//! | shallow 100 | 3706 | 3712 | 3730 |
//! | deep 20 | 1166 | 1172 | 1190 |
//! | deep 50 | 4406 | 4412 | 4430 |
//! | recurrent 20 (with learned h₀) | 1166 | 1172 | 1190 |
//! | recurrent 50 (with learned h₀) | 4406 | 4412 | 4430 |
//!
//! Our output noise is a learned log standard deviation per torque: 6 parameters. The
//! paper's counts are all exactly 24 above the weights and biases; which 24 it added is
//! not stated (a full 6×6 covariance factor has 21, diagonal mean and std offsets 12).
//!
//! Each net's input is standardized (means and deviations of the guiding samples'
//! features) and its output is in standardized torque units; `log π` in N·m adds the
//! Jacobian of that scaling. Softplus units are computed as `log σ(z) = −softplus(−z)`,
//! Burn's fused operation: a softplus unit with its input and output negated, which the
//! neighbouring weights absorb exactly, so the function class and parameter count are
//! the same; Burn's own `softplus` is seven tensor passes in the hottest loop. Rollouts
//! evaluate a copy of the weights in nalgebra ([`inference`]), tested against the
//! Burn module to 1e-4.

pub mod dropout;
#[cfg(feature = "export")]
pub mod export;
pub mod inference;
pub mod matmul;
pub mod network;
pub mod recurrent;
pub mod simd;
pub mod units;

use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

pub use dropout::Dropout;
pub use inference::{InferencePolicy, PolicyController};
pub use network::PolicyNet;

use crate::biped::ACTION_DIM;
use crate::rollout::Trajectory;
use crate::task::FEATURE_DIM;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Architecture {
    /// One hidden layer.
    Shallow,
    /// Two hidden layers.
    Deep,
    /// One recurrent hidden layer.
    Recurrent,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    Softplus,
    Relu,
}

/// What network to build.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    pub architecture: Architecture,
    /// Units per hidden layer.
    pub hidden: usize,
    pub activation: Activation,
    /// Initial log standard deviation of the output noise, in normalized torque units.
    #[serde(default)]
    pub init_log_std: f64,
    /// Dropout rate of each hidden layer during training ([`dropout`]); off by default,
    /// and then not written to `policy.json`.
    #[serde(default, skip_serializing_if = "Dropout::is_off")]
    pub dropout: Dropout,
    /// Whether dropout applies in the supervised fit too (the default), or only in Φ's
    /// optimization.
    #[serde(default = "yes", skip_serializing_if = "is_yes")]
    pub dropout_in_fit: bool,
}

fn yes() -> bool {
    true
}

fn is_yes(v: &bool) -> bool {
    *v
}

impl PolicyConfig {
    pub fn new(architecture: Architecture, hidden: usize, activation: Activation) -> Self {
        Self {
            architecture,
            hidden,
            activation,
            init_log_std: 0.0,
            dropout: Dropout::OFF,
            dropout_in_fit: true,
        }
    }

    /// The paper's six networks by name: `shallow50`, `shallow100`, `deep20`, `deep50`,
    /// `rnn20` (or `recurrent20`), `rnn50`, with softplus units.
    /// The paper's six networks, in its order.
    pub const PRESETS: [&'static str; 6] = [
        "shallow50",
        "shallow100",
        "deep20",
        "deep50",
        "rnn20",
        "rnn50",
    ];

    pub fn preset(name: &str) -> Result<Self> {
        let (arch, hidden) = match name {
            "shallow50" => (Architecture::Shallow, 50),
            "shallow100" => (Architecture::Shallow, 100),
            "deep20" => (Architecture::Deep, 20),
            "deep50" => (Architecture::Deep, 50),
            "rnn20" | "recurrent20" => (Architecture::Recurrent, 20),
            "rnn50" | "recurrent50" => (Architecture::Recurrent, 50),
            _ => bail!(
                "unknown network '{name}' (known: shallow50, shallow100, deep20, deep50, rnn20, rnn50)"
            ),
        };
        Ok(Self::new(arch, hidden, Activation::Softplus))
    }

    pub fn validate(&self) -> Result<()> {
        ensure!(
            (1..=4096).contains(&self.hidden),
            "hidden must be between 1 and 4096, got {}",
            self.hidden
        );
        ensure!(
            self.init_log_std.is_finite() && self.init_log_std.abs() <= 10.0,
            "init_log_std must be finite and at most 10 in size"
        );
        ensure!(
            self.dropout.is_off() || self.dropout.rates().len() == self.hidden_layers(),
            "policy.dropout has {} rates, but a {:?} net has {} hidden layer(s): give one rate per layer",
            self.dropout.rates().len(),
            self.architecture,
            self.hidden_layers()
        );
        Ok(())
    }

    /// The dropout of the supervised fit: off unless `dropout_in_fit`.
    pub fn fit_dropout(&self) -> Dropout {
        if self.dropout_in_fit {
            self.dropout
        } else {
            Dropout::OFF
        }
    }

    /// Hidden layers: 2 for the deep nets, 1 for the others.
    pub fn hidden_layers(&self) -> usize {
        match self.architecture {
            Architecture::Shallow | Architecture::Recurrent => 1,
            Architecture::Deep => 2,
        }
    }

    /// Weights and biases (with `h_0` for the recurrent nets), computed from the shapes.
    pub fn weights_and_biases(&self) -> usize {
        let (f, h, a) = (FEATURE_DIM, self.hidden, ACTION_DIM);
        match self.architecture {
            Architecture::Shallow => f * h + h + h * a + a,
            Architecture::Deep => f * h + h + h * h + h + h * a + a,
            Architecture::Recurrent => f * h + h + h * h + h + h * a + a,
        }
    }
}

/// Fixed affine maps: standardized features in, standardized torques out. Computed
/// once from the guiding samples and never trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    pub feature_mean: Vec<f64>,
    pub feature_std: Vec<f64>,
    pub action_mean: Vec<f64>,
    pub action_std: Vec<f64>,
    /// Features the network never sees: their standardized input is held at 0.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ignored_features: Vec<usize>,
}

impl Normalization {
    /// No change of units.
    pub fn identity() -> Self {
        Self {
            feature_mean: vec![0.0; FEATURE_DIM],
            feature_std: vec![1.0; FEATURE_DIM],
            action_mean: vec![0.0; ACTION_DIM],
            action_std: vec![1.0; ACTION_DIM],
            ignored_features: Vec::new(),
        }
    }

    /// The network's input for feature `k` of value `v`.
    pub fn feature(&self, k: usize, v: f64) -> f64 {
        if self.ignored_features.contains(&k) {
            0.0
        } else {
            (v - self.feature_mean[k]) / self.feature_std[k]
        }
    }

    /// Means and standard deviations over every step of `trajectories`. A nearly
    /// constant feature keeps a unit scale rather than blowing up.
    pub fn fit(trajectories: &[&Trajectory]) -> Result<Self> {
        let steps: usize = trajectories.iter().map(|t| t.len()).sum();
        ensure!(steps > 1, "normalization needs at least two samples");
        let stats = |dim: usize, value: &dyn Fn(&Trajectory, usize, usize) -> f64| {
            let mut mean = vec![0.0; dim];
            let mut sq = vec![0.0; dim];
            for traj in trajectories {
                for t in 0..traj.len() {
                    for k in 0..dim {
                        let v = value(traj, t, k);
                        mean[k] += v;
                        sq[k] += v * v;
                    }
                }
            }
            let n = steps as f64;
            let std: Vec<f64> = (0..dim)
                .map(|k| {
                    let m = mean[k] / n;
                    let var = (sq[k] / n - m * m).max(0.0);
                    if var.sqrt() < 1e-3 { 1.0 } else { var.sqrt() }
                })
                .collect();
            (mean.iter().map(|m| m / n).collect::<Vec<_>>(), std)
        };
        let (feature_mean, feature_std) = stats(FEATURE_DIM, &|tr, t, k| tr.features[t][k]);
        let (action_mean, action_std) = stats(ACTION_DIM, &|tr, t, k| tr.actions[t][k]);
        Ok(Self {
            feature_mean,
            feature_std,
            action_mean,
            action_std,
            ignored_features: Vec::new(),
        })
    }

    /// The same maps with `features` hidden from the network.
    pub fn ignoring(mut self, features: &[usize]) -> Self {
        self.ignored_features = features.to_vec();
        self
    }

    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.feature_mean.len() == FEATURE_DIM
                && self.feature_std.len() == FEATURE_DIM
                && self.action_mean.len() == ACTION_DIM
                && self.action_std.len() == ACTION_DIM,
            "normalization has the wrong sizes"
        );
        let all = self
            .feature_mean
            .iter()
            .chain(&self.feature_std)
            .chain(&self.action_mean)
            .chain(&self.action_std);
        ensure!(
            all.into_iter().all(|v| v.is_finite()),
            "normalization is not finite"
        );
        ensure!(
            self.feature_std
                .iter()
                .chain(&self.action_std)
                .all(|&s| s > 0.0),
            "normalization scales must be positive"
        );
        ensure!(
            self.ignored_features.iter().all(|&k| k < FEATURE_DIM),
            "an ignored feature is not one of the {FEATURE_DIM} features"
        );
        Ok(())
    }

    /// `log π(u)` in torque units = `log π(ũ)` in normalized units + this constant
    /// (the Jacobian of the output scaling).
    pub fn log_jacobian(&self) -> f64 {
        -self.action_std.iter().map(|s| s.ln()).sum::<f64>()
    }

    pub fn normalize_features(&self, x: &[f64], out: &mut [f32]) {
        for k in 0..FEATURE_DIM {
            out[k] = self.feature(k, x[k]) as f32;
        }
    }

    pub fn normalize_action(&self, u: &[f64], out: &mut [f32]) {
        for k in 0..ACTION_DIM {
            out[k] = ((u[k] - self.action_mean[k]) / self.action_std[k]) as f32;
        }
    }
}

/// Trajectories of equal length as time-major tensors, normalized for the network.
#[derive(Clone)]
pub struct TrajectoryBatch {
    /// `[T, N, FEATURE_DIM]`
    pub features: Tensor<3>,
    /// `[T, N, ACTION_DIM]`
    pub actions: Tensor<3>,
    pub steps: usize,
    pub count: usize,
    /// `[T, N]`, 1 where a step is real and 0 past a shorter trajectory's end; `None`
    /// when every trajectory is whole.
    pub mask: Option<Tensor<2>>,
    /// Training only: a dropout mask per hidden layer, `[N, H]`, one row per column
    /// ([`Self::with_dropout`]); `None` runs the deterministic net.
    pub dropout: Option<Vec<Tensor<2>>>,
}

impl TrajectoryBatch {
    /// `steps` steps of every trajectory; each must have at least that many.
    pub fn new(
        trajectories: &[&Trajectory],
        steps: usize,
        norm: &Normalization,
        device: &Device,
    ) -> Result<Self> {
        for t in trajectories {
            ensure!(
                t.len() >= steps,
                "trajectory on {} has {} steps, the batch needs {steps}",
                t.terrain,
                t.len()
            );
        }
        Self::padded(trajectories, steps, norm, device)
    }

    /// Like [`Self::new`], but a trajectory may be shorter than `steps` (a trial cut
    /// where it fell): it is padded with zeros, and [`Self::mask`] says which steps
    /// are real. A recurrent net runs through the padding, but only after the real
    /// steps, so they are unaffected.
    pub fn padded(
        trajectories: &[&Trajectory],
        steps: usize,
        norm: &Normalization,
        device: &Device,
    ) -> Result<Self> {
        let n = trajectories.len();
        ensure!(n > 0, "a batch needs at least one trajectory");
        let mut x = vec![0f32; steps * n * FEATURE_DIM];
        let mut u = vec![0f32; steps * n * ACTION_DIM];
        let mut m = vec![0f32; steps * n];
        for (i, traj) in trajectories.iter().enumerate() {
            for t in 0..steps.min(traj.len()) {
                let row = t * n + i;
                norm.normalize_features(
                    &traj.features[t],
                    &mut x[row * FEATURE_DIM..(row + 1) * FEATURE_DIM],
                );
                norm.normalize_action(
                    &traj.actions[t][..ACTION_DIM],
                    &mut u[row * ACTION_DIM..(row + 1) * ACTION_DIM],
                );
                m[row] = 1.0;
            }
        }
        let whole = trajectories.iter().all(|t| t.len() >= steps);
        Ok(Self {
            features: Tensor::from_data(TensorData::new(x, [steps, n, FEATURE_DIM]), device),
            actions: Tensor::from_data(TensorData::new(u, [steps, n, ACTION_DIM]), device),
            steps,
            count: n,
            mask: (!whole).then(|| Tensor::from_data(TensorData::new(m, [steps, n]), device)),
            dropout: None,
        })
    }

    /// `size` distinct columns drawn at random (a minibatch), on the batch's device.
    pub fn random_columns(&self, rng: &mut impl rand::Rng, size: usize) -> Self {
        let size = size.min(self.count);
        let chosen: Vec<i64> = rand::seq::index::sample(rng, self.count, size)
            .into_iter()
            .map(|i| i as i64)
            .collect();
        let index = Tensor::<1, burn::tensor::Int>::from_data(
            TensorData::new(chosen, [size]),
            &self.features.device(),
        );
        self.columns(index)
    }

    /// The trajectories (columns) at `index`, in that order.
    pub fn columns(&self, index: Tensor<1, burn::tensor::Int>) -> Self {
        let count = index.dims()[0];
        Self {
            features: self.features.clone().select(1, index.clone()),
            actions: self.actions.clone().select(1, index.clone()),
            steps: self.steps,
            count,
            mask: self.mask.clone().map(|m| m.select(1, index.clone())),
            dropout: self.dropout.as_ref().map(|masks| {
                masks
                    .iter()
                    .map(|m| m.clone().select(0, index.clone()))
                    .collect()
            }),
        }
    }

    /// The batch with fresh dropout masks for its columns drawn from `seed` (none when
    /// `dropout` is off): what the training losses see.
    pub fn with_dropout(mut self, dropout: &Dropout, hidden: usize, seed: u64) -> Self {
        self.dropout = (!dropout.is_off()).then(|| {
            let target = (&self.features.device(), self.features.dtype());
            dropout.masks(self.count, hidden, seed, target)
        });
        self
    }
}

impl TrajectoryBatch {
    /// Every step of `trajectories` (of any lengths) as a batch of one-step
    /// trajectories, `[1, Σ len, ·]`: for feed-forward nets, whose loss is a sum over
    /// independent steps.
    pub fn steps_of(
        trajectories: &[&Trajectory],
        norm: &Normalization,
        device: &Device,
    ) -> Result<Self> {
        let n: usize = trajectories.iter().map(|t| t.len()).sum();
        ensure!(n > 0, "a batch needs at least one step");
        let mut x = vec![0f32; n * FEATURE_DIM];
        let mut u = vec![0f32; n * ACTION_DIM];
        let steps = trajectories
            .iter()
            .flat_map(|t| t.features.iter().zip(&t.actions));
        for (row, (features, action)) in steps.enumerate() {
            norm.normalize_features(features, &mut x[row * FEATURE_DIM..(row + 1) * FEATURE_DIM]);
            norm.normalize_action(
                &action[..ACTION_DIM],
                &mut u[row * ACTION_DIM..(row + 1) * ACTION_DIM],
            );
        }
        Ok(Self {
            features: Tensor::from_data(TensorData::new(x, [1, n, FEATURE_DIM]), device),
            actions: Tensor::from_data(TensorData::new(u, [1, n, ACTION_DIM]), device),
            steps: 1,
            count: n,
            mask: None,
            dropout: None,
        })
    }

    /// The same tensors without autodiff, for evaluating a network outside any graph.
    pub fn without_autodiff(&self) -> Self {
        Self {
            features: self.features.clone().without_autodiff(),
            actions: self.actions.clone().without_autodiff(),
            steps: self.steps,
            count: self.count,
            mask: self.mask.clone().map(Tensor::without_autodiff),
            dropout: self.dropout.as_ref().map(|masks| {
                masks
                    .iter()
                    .cloned()
                    .map(Tensor::without_autodiff)
                    .collect()
            }),
        }
    }

    /// The batch cut into `parts` runs of whole trajectories (columns), in order, each
    /// copied into its own contiguous tensors. A column range of a time-major tensor is
    /// a strided view, which the network would copy on every forward pass (to flatten
    /// it) and keep alive for the backward pass; copied once here, the whole batch can go.
    pub fn split(self, parts: usize) -> Vec<TrajectoryBatch> {
        let parts = parts.clamp(1, self.count);
        if parts == 1 {
            return vec![self];
        }
        (0..parts)
            .map(|p| self.column_range(p * self.count / parts..(p + 1) * self.count / parts))
            .collect()
    }

    /// The columns of each group (a terrain's samples), each cut into `parts` as by
    /// [`Self::split`].
    pub fn split_groups(self, groups: &[Range<usize>], parts: usize) -> Vec<Vec<TrajectoryBatch>> {
        if groups.len() == 1 && groups[0] == (0..self.count) {
            return vec![self.split(parts)];
        }
        groups
            .iter()
            .map(|g| self.column_range(g.clone()).split(parts))
            .collect()
    }

    /// The trajectories (columns) `range`, in contiguous tensors of their own.
    fn column_range(&self, range: Range<usize>) -> TrajectoryBatch {
        fn contiguous<const D: usize>(t: Tensor<D>) -> Tensor<D> {
            let (device, dtype) = (t.device(), t.dtype());
            Tensor::from_data(t.into_data(), (&device, dtype))
        }
        let len = range.len();
        TrajectoryBatch {
            features: contiguous(self.features.clone().narrow(1, range.start, len)),
            actions: contiguous(self.actions.clone().narrow(1, range.start, len)),
            steps: self.steps,
            count: len,
            mask: self
                .mask
                .as_ref()
                .map(|m| contiguous(m.clone().narrow(1, range.start, len))),
            dropout: self.dropout.as_ref().map(|masks| {
                masks
                    .iter()
                    .map(|m| contiguous(m.clone().narrow(0, range.start, len)))
                    .collect()
            }),
        }
    }
}

/// A network with its configuration and normalization: everything needed to act.
#[derive(Debug, Clone)]
pub struct Policy {
    pub config: PolicyConfig,
    pub normalization: Normalization,
    pub net: PolicyNet,
}

/// The description written beside a policy's weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyMeta {
    pub config: PolicyConfig,
    pub normalization: Normalization,
    /// The run that trained it (absent for a policy saved outside `train`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained: Option<TrainedOn>,
}

/// What `policy.json` records of the run that trained a policy, so that `eval --set
/// train` scores it on its own training terrains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainedOn {
    pub run: String,
    pub train_terrains: Vec<String>,
    pub seed: u64,
}

impl PolicyMeta {
    /// Reads the `policy.json` beside a weights file.
    pub fn load(weights: &Path) -> Result<Self> {
        let meta_path = Policy::meta_path(weights);
        let meta: PolicyMeta = serde_json::from_str(
            &std::fs::read_to_string(&meta_path)
                .with_context(|| format!("cannot read {}", meta_path.display()))?,
        )
        .with_context(|| format!("{} is not a policy description", meta_path.display()))?;
        meta.config.validate()?;
        meta.normalization.validate()?;
        Ok(meta)
    }
}

impl Policy {
    pub fn new(config: PolicyConfig, normalization: Normalization, device: &Device) -> Self {
        let net = config.init_net(device);
        Self {
            config,
            normalization,
            net,
        }
    }

    /// `log π(u_t | x_{1:t})` in torque units for every step of every trajectory of the
    /// batch: `[T, N]`.
    /// Sets the output noise to `std` N·m on every torque.
    pub fn set_torque_std(&mut self, std: f64, device: &Device) {
        let values: Vec<f32> = (0..ACTION_DIM)
            .map(|k| (std / self.normalization.action_std[k]).ln() as f32)
            .collect();
        let log_std = Tensor::from_data(TensorData::new(values, [ACTION_DIM]), device);
        self.net.log_std = burn::module::Param::from_tensor(log_std);
    }

    pub fn log_prob(&self, batch: &TrajectoryBatch) -> Tensor<2> {
        self.net
            .log_prob(batch.features.clone(), batch.actions.clone())
            .add_scalar(self.normalization.log_jacobian())
    }

    /// The same, read back as `f64`, one row per trajectory.
    pub fn log_prob_values(&self, batch: &TrajectoryBatch) -> Vec<Vec<f64>> {
        let logp = self.log_prob(batch).into_data().convert::<f32>();
        let values = logp.as_slice::<f32>().expect("f32 data");
        (0..batch.count)
            .map(|i| {
                (0..batch.steps)
                    .map(|t| values[t * batch.count + i] as f64)
                    .collect()
            })
            .collect()
    }

    /// The `.json` description that sits beside a weights file.
    pub fn meta_path(weights: &Path) -> PathBuf {
        weights.with_file_name("policy.json")
    }

    /// Writes the description (once per run) beside `weights`, then the weights, both
    /// atomically.
    pub fn save(&self, weights: &Path) -> Result<()> {
        self.save_trained(weights, None)
    }

    /// [`Policy::save`], with the run that trained the policy in its description.
    pub fn save_trained(&self, weights: &Path, trained: Option<TrainedOn>) -> Result<()> {
        let meta = PolicyMeta {
            config: self.config,
            normalization: self.normalization.clone(),
            trained,
        };
        crate::io::write_atomic(
            &Self::meta_path(weights),
            serde_json::to_string_pretty(&meta)?.as_bytes(),
        )?;
        self.save_weights(weights)
    }

    /// Writes only the network's weights (Burn's burnpack record), atomically.
    pub fn save_weights(&self, weights: &Path) -> Result<()> {
        crate::io::write_atomic(weights, &Self::weights_bytes(&self.net)?)
    }

    /// A network's weights as Burn's burnpack record.
    pub fn weights_bytes(net: &PolicyNet) -> Result<Vec<u8>> {
        Ok(net
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| anyhow::anyhow!("cannot encode the policy weights: {e:?}"))?
            .to_vec())
    }

    /// Loads a policy from its weights file and the `policy.json` beside it.
    pub fn load(weights: &Path, device: &Device) -> Result<Self> {
        let meta = PolicyMeta::load(weights)?;
        let mut policy = Self::new(meta.config, meta.normalization, device);
        policy.net = Self::load_weights(policy.net, weights)?;
        Ok(policy)
    }

    /// Loads weights into a network of the right shape.
    pub fn load_weights(net: PolicyNet, weights: &Path) -> Result<PolicyNet> {
        let bytes = std::fs::read(weights)
            .with_context(|| format!("cannot read the checkpoint {}", weights.display()))?;
        Self::weights_from_bytes(net, bytes, &weights.display().to_string())
    }

    /// [`Policy::load_weights`] from the record's bytes, `what` naming them in errors.
    pub fn weights_from_bytes(net: PolicyNet, bytes: Vec<u8>, what: &str) -> Result<PolicyNet> {
        let record = ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| anyhow::anyhow!("{what} is not a Burn record: {e:?}"))?;
        let net = net
            .try_load_record(record)
            .map_err(|e| anyhow::anyhow!("{what} does not fit this network: {e:?}"))?;
        let values = inference::InferencePolicy::flat_parameters(&net);
        ensure!(
            values.iter().all(|v| v.is_finite()),
            "{what} holds non-finite weights"
        );
        Ok(net)
    }
}

#[cfg(test)]
pub(crate) mod tests;
