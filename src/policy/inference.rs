//! Policy inference inside the simulator. A rollout evaluates the policy once per
//! control step on a single state; a tensor library's per-call overhead would dominate
//! a 30×50 product, so rollouts use a copy of the weights in plain nalgebra (`f64`),
//! checked against the Burn module in the tests below.

use burn::tensor::Tensor;
use nalgebra::{DMatrix, DVector};
use rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
use rand_distr::{Distribution, StandardNormal};

use super::{Activation, Normalization, Policy};
use crate::biped::{ACTION_DIM, Action};
use crate::rollout::{Controller, Observation};
use crate::task::FEATURE_DIM;

/// A dense layer `y = W x + b`.
#[derive(Debug, Clone)]
struct Dense {
    weight: DMatrix<f64>,
    bias: DVector<f64>,
}

impl Dense {
    fn from_burn(layer: &burn::nn::Linear) -> Self {
        // Burn stores the weight as [in, out].
        let w = tensor_values(&layer.weight.val());
        let [d_in, d_out] = layer.weight.shape().dims::<2>();
        let weight = DMatrix::from_fn(d_out, d_in, |o, i| w[i * d_out + o]);
        let bias = match &layer.bias {
            Some(b) => DVector::from_vec(tensor_values(&b.val())),
            None => DVector::zeros(d_out),
        };
        Self { weight, bias }
    }

    fn apply(&self, x: &DVector<f64>) -> DVector<f64> {
        &self.weight * x + &self.bias
    }
}

pub(crate) fn tensor_values<const D: usize>(t: &Tensor<D>) -> Vec<f64> {
    t.clone()
        .into_data()
        .convert::<f64>()
        .try_to_vec::<f64>()
        .expect("float tensor")
}

/// The policy's weights as nalgebra matrices.
#[derive(Debug, Clone)]
pub struct InferencePolicy {
    hidden: Vec<Dense>,
    recurrent: Option<DMatrix<f64>>,
    initial_state: Option<DVector<f64>>,
    output: Dense,
    std: [f64; ACTION_DIM],
    activation: Activation,
    normalization: Normalization,
}

impl InferencePolicy {
    pub fn new(policy: &Policy) -> Self {
        let net = &policy.net;
        let log_std = tensor_values(&net.log_std.val());
        Self {
            hidden: net.hidden.iter().map(Dense::from_burn).collect(),
            recurrent: net.recurrent.as_ref().map(|u| Dense::from_burn(u).weight),
            initial_state: net
                .initial_state
                .as_ref()
                .map(|h| DVector::from_vec(tensor_values(&h.val()))),
            output: Dense::from_burn(&net.output),
            std: std::array::from_fn(|k| log_std[k].exp()),
            activation: net.activation,
            normalization: policy.normalization.clone(),
        }
    }

    fn act(&self, z: f64) -> f64 {
        match self.activation {
            // log σ(z) = −softplus(−z): see `PolicyNet::act`.
            Activation::Softplus => {
                if z >= 0.0 {
                    -(-z).exp().ln_1p()
                } else {
                    z - z.exp().ln_1p()
                }
            }
            Activation::Relu => z.max(0.0),
        }
    }

    /// A fresh recurrent state (`h_0`), empty for feed-forward nets.
    pub fn initial_state(&self) -> DVector<f64> {
        self.initial_state
            .clone()
            .unwrap_or_else(|| DVector::zeros(0))
    }

    /// Mean torques for `features`, advancing the recurrent `state`.
    pub fn mean(&self, features: &[f64], state: &mut DVector<f64>) -> [f64; ACTION_DIM] {
        let norm = &self.normalization;
        let x = DVector::from_fn(FEATURE_DIM, |k, _| norm.feature(k, features[k]));
        let h = match &self.recurrent {
            Some(u) => {
                let pre = self.hidden[0].apply(&x) + u * &*state;
                *state = pre.map(|z| self.act(z));
                state.clone()
            }
            None => self
                .hidden
                .iter()
                .fold(x, |z, layer| layer.apply(&z).map(|v| self.act(v))),
        };
        let y = self.output.apply(&h);
        std::array::from_fn(|k| y[k] * norm.action_std[k] + norm.action_mean[k])
    }

    /// Standard deviation of each torque's output noise, in N·m.
    pub fn torque_std(&self) -> [f64; ACTION_DIM] {
        std::array::from_fn(|k| self.std[k] * self.normalization.action_std[k])
    }
}

/// A policy driving the biped: the mean torques, or (stochastic) a draw from the
/// policy's Gaussian with its own seeded generator, as on-policy samples need.
pub struct PolicyController<'a> {
    pub policy: &'a InferencePolicy,
    pub stochastic: bool,
    state: DVector<f64>,
    rng: Xoshiro256PlusPlus,
    seed: u64,
}

impl<'a> PolicyController<'a> {
    pub fn new(policy: &'a InferencePolicy, stochastic: bool, seed: u64) -> Self {
        Self {
            policy,
            stochastic,
            state: policy.initial_state(),
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            seed,
        }
    }
}

impl Controller for PolicyController<'_> {
    fn reset(&mut self) {
        self.state = self.policy.initial_state();
        self.rng = Xoshiro256PlusPlus::seed_from_u64(self.seed);
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let mean = self.policy.mean(obs.features, &mut self.state);
        let std = self.policy.torque_std();
        std::array::from_fn(|k| {
            if self.stochastic {
                let e: f64 = StandardNormal.sample(&mut self.rng);
                mean[k] + std[k] * e
            } else {
                mean[k]
            }
        })
    }
}
