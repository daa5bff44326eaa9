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

mod batch;
pub mod dropout;
#[cfg(feature = "export")]
pub mod export;
pub mod inference;
pub mod kernels;
pub mod network;
mod normalization;
pub mod recurrent;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

pub use batch::TrajectoryBatch;
pub use dropout::Dropout;
pub use inference::{InferencePolicy, PolicyController};
pub use kernels::{matmul, simd, units};
pub use network::PolicyNet;
pub use normalization::Normalization;

use crate::biped::ACTION_DIM;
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
        // The checkpoint first: a missing one is named, not its absent `policy.json`.
        std::fs::metadata(weights)
            .with_context(|| format!("cannot read the checkpoint {}", weights.display()))?;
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
        let values = net.flat_parameters();
        ensure!(
            values.iter().all(|v| v.is_finite()),
            "{what} holds non-finite weights"
        );
        Ok(net)
    }
}

#[cfg(test)]
pub(crate) mod tests;
