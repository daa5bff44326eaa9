//! A trained policy as a SafeTensors file in PyTorch's layout, for use outside Burn
//! (`export --model X.bpk --out X.safetensors`; `python/gps_biped/policy.py` rebuilds the
//! network in numpy or PyTorch and loads it).
//!
//! # The file
//!
//! Tensors, named as a PyTorch `state_dict` of the same network would name them, each
//! linear weight `[out, in]` (`y = x Wᵀ + b`, `torch.nn.Linear`'s convention; Burn stores
//! `[in, out]`):
//!
//! | network | tensors |
//! |---|---|
//! | shallow, deep | `hidden.{l}.weight`, `hidden.{l}.bias` for each hidden layer |
//! | recurrent | `input.weight` (W), `input.bias` (b), `recurrent.weight` (U, no bias), `initial_state` (h₀) |
//! | all | `output.weight`, `output.bias`, `log_std` (the output noise, normalized units) |
//! | all | `normalization.feature_mean`, `.feature_std`, `.action_mean`, `.action_std` (f64) |
//!
//! Metadata: `format` (`gps-biped-policy-1`), `architecture`, `hidden`, `activation`
//! (`softplus` or `relu`), `ignored_features` (a JSON list: those standardized inputs are
//! held at 0) and, where `policy.json` records it, `trained_on` (JSON).
//!
//! **Softplus nets are exported as softplus nets.** Inside, a softplus unit is computed
//! as `log σ(s) = −softplus(−s)` with the neighbouring weights absorbing the signs
//! ([`super::network`]); the export undoes that: with `g = −h`, the first hidden
//! layer's weight and every hidden bias are negated, a second hidden layer's weight and
//! the recurrent `U` keep their sign, `h₀` and the output weight are negated. The file
//! then describes the paper's network, `softplus(x W₁ᵀ + b₁) …`, exactly.
//!
//! The mean torque for features `f` (N·m):
//! `x = (f − feature_mean) / feature_std` (0 for ignored features), the hidden layers,
//! `y = h outputᵀ + b`, `u = y · action_std + action_mean`.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result};
use safetensors::Dtype;

use super::inference::tensor_values;
use super::{Activation, Architecture, Policy, PolicyMeta};

/// The format name in the file's metadata.
pub const FORMAT: &str = "gps-biped-policy-1";

/// One tensor to write: its name, shape and values.
struct Entry {
    name: String,
    shape: Vec<usize>,
    bytes: Vec<u8>,
    dtype: Dtype,
}

impl Entry {
    fn f32(name: &str, shape: Vec<usize>, values: &[f64]) -> Self {
        let bytes = values
            .iter()
            .flat_map(|&v| (v as f32).to_le_bytes())
            .collect();
        Self {
            name: name.to_string(),
            shape,
            bytes,
            dtype: Dtype::F32,
        }
    }

    fn f64(name: &str, values: &[f64]) -> Self {
        Self {
            name: name.to_string(),
            shape: vec![values.len()],
            bytes: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            dtype: Dtype::F64,
        }
    }
}

/// A Burn linear layer as (weight `[out, in]` row-major, bias), each scaled by its sign.
fn linear(
    layer: &burn::nn::Linear,
    weight_sign: f64,
    bias_sign: f64,
) -> (Vec<usize>, Vec<f64>, Vec<f64>) {
    let w = tensor_values(&layer.weight.val());
    let [d_in, d_out] = layer.weight.shape().dims::<2>();
    let mut out = vec![0.0; d_in * d_out];
    for i in 0..d_in {
        for o in 0..d_out {
            out[o * d_in + i] = weight_sign * w[i * d_out + o];
        }
    }
    let bias = match &layer.bias {
        Some(b) => tensor_values(&b.val())
            .iter()
            .map(|v| bias_sign * v)
            .collect(),
        None => vec![0.0; d_out],
    };
    (vec![d_out, d_in], out, bias)
}

/// Writes `policy` (with the description `meta`, when it has one) to `path`.
pub fn export(policy: &Policy, meta: Option<&PolicyMeta>, path: &Path) -> Result<()> {
    let net = &policy.net;
    let soft = net.activation == Activation::Softplus;
    // With g = −h (softplus form), see the module's doc.
    let flip = if soft { -1.0 } else { 1.0 };
    let mut entries = Vec::new();
    if let (Some(u), Some(h0)) = (&net.recurrent, &net.initial_state) {
        let (shape, w, b) = linear(&net.hidden[0], flip, flip);
        entries.push(Entry::f32("input.weight", shape.clone(), &w));
        entries.push(Entry::f32("input.bias", vec![shape[0]], &b));
        let (shape, w, _) = linear(u, 1.0, 1.0);
        entries.push(Entry::f32("recurrent.weight", shape, &w));
        let h0: Vec<f64> = tensor_values(&h0.val()).iter().map(|v| flip * v).collect();
        entries.push(Entry::f32("initial_state", vec![h0.len()], &h0));
    } else {
        for (l, layer) in net.hidden.iter().enumerate() {
            // The first layer's input is not negated; later layers' inputs and outputs
            // both are, so their weights keep their sign.
            let weight_sign = if l == 0 { flip } else { 1.0 };
            let (shape, w, b) = linear(layer, weight_sign, flip);
            entries.push(Entry::f32(&format!("hidden.{l}.weight"), shape.clone(), &w));
            entries.push(Entry::f32(&format!("hidden.{l}.bias"), vec![shape[0]], &b));
        }
    }
    let (shape, w, b) = linear(&net.output, flip, 1.0);
    entries.push(Entry::f32("output.weight", shape.clone(), &w));
    entries.push(Entry::f32("output.bias", vec![shape[0]], &b));
    let log_std = tensor_values(&net.log_std.val());
    entries.push(Entry::f32("log_std", vec![log_std.len()], &log_std));
    let n = &policy.normalization;
    entries.push(Entry::f64("normalization.feature_mean", &n.feature_mean));
    entries.push(Entry::f64("normalization.feature_std", &n.feature_std));
    entries.push(Entry::f64("normalization.action_mean", &n.action_mean));
    entries.push(Entry::f64("normalization.action_std", &n.action_std));

    let config = &policy.config;
    let mut metadata = HashMap::from([
        ("format".to_string(), FORMAT.to_string()),
        (
            "architecture".to_string(),
            match config.architecture {
                Architecture::Shallow => "shallow",
                Architecture::Deep => "deep",
                Architecture::Recurrent => "recurrent",
            }
            .to_string(),
        ),
        ("hidden".to_string(), config.hidden.to_string()),
        (
            "activation".to_string(),
            if soft { "softplus" } else { "relu" }.to_string(),
        ),
        (
            "ignored_features".to_string(),
            serde_json::to_string(&n.ignored_features)?,
        ),
    ]);
    if let Some(trained) = meta.and_then(|m| m.trained.as_ref()) {
        metadata.insert("trained_on".to_string(), serde_json::to_string(trained)?);
    }
    let views = entries
        .iter()
        .map(|e| {
            let view = safetensors::tensor::TensorView::new(e.dtype, e.shape.clone(), &e.bytes)
                .with_context(|| format!("tensor {}", e.name))?;
            Ok((e.name.clone(), view))
        })
        .collect::<Result<Vec<_>>>()?;
    let bytes = safetensors::serialize(views, Some(metadata))
        .map_err(|e| anyhow::anyhow!("cannot serialize the policy: {e}"))?;
    crate::io::write_atomic(path, &bytes)
}
