//! The networks as Burn modules: shallow (one hidden layer), deep (two) and recurrent
//! (`h_t = a(W x_t + U h_{t-1} + b)`, `u_t = V h_t + c`, learned `h_0`), each with a
//! state-independent Gaussian output noise (learned log standard deviations).
//!
//! The module works in normalized units: inputs are standardized features and outputs
//! are standardized torques; [`super::Normalization`] converts.

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

use super::{Activation, Architecture, PolicyConfig, matmul::matmul, recurrent, units};
use crate::biped::ACTION_DIM;
use crate::task::FEATURE_DIM;

/// The trainable part of a policy.
#[derive(Module, Debug)]
pub struct PolicyNet {
    /// Feed-forward: the hidden layers in order. Recurrent: `W x + b` alone.
    pub hidden: Vec<Linear>,
    /// Recurrent only: `U`, without bias.
    pub recurrent: Option<Linear>,
    /// Recurrent only: the learned `h_0`.
    pub initial_state: Option<Param<Tensor<1>>>,
    /// `V h + c`: the mean torques (normalized).
    pub output: Linear,
    /// Log standard deviation of each torque (normalized units).
    pub log_std: Param<Tensor<1>>,
    #[module(skip)]
    pub activation: Activation,
}

impl PolicyConfig {
    /// A freshly initialized network for this configuration.
    pub fn init_net(&self, device: &Device) -> PolicyNet {
        let h = self.hidden;
        let layers = match self.architecture {
            Architecture::Shallow | Architecture::Recurrent => 1,
            Architecture::Deep => 2,
        };
        let hidden = (0..layers)
            .map(|l| LinearConfig::new(if l == 0 { FEATURE_DIM } else { h }, h).init(device))
            .collect();
        let recurrent = (self.architecture == Architecture::Recurrent)
            .then(|| LinearConfig::new(h, h).with_bias(false).init(device));
        let initial_state = (self.architecture == Architecture::Recurrent)
            .then(|| Param::from_tensor(Tensor::zeros([h], device)));
        PolicyNet {
            hidden,
            recurrent,
            initial_state,
            output: LinearConfig::new(h, ACTION_DIM).init(device),
            log_std: Param::from_tensor(Tensor::full([ACTION_DIM], self.init_log_std, device)),
            activation: self.activation,
        }
    }
}

impl PolicyNet {
    /// A hidden layer: `a(z W + b)` for a `z` `[rows, in]`, the bias and unit fused
    /// into one operation (see [`super::units`]). Softplus units are computed as
    /// `log σ(s) = −softplus(−s)`: a softplus unit with its input and output negated,
    /// which the neighbouring layers' weights absorb exactly (negate the layer's weights
    /// and bias and the next layer's weights), so the nets are the same function class
    /// with the same parameters up to sign.
    fn hidden_layer(&self, layer: &Linear, input: Tensor<2>) -> Tensor<2> {
        let z = matmul(input, layer.weight.val());
        let bias = layer
            .bias
            .as_ref()
            .expect("hidden layers have a bias")
            .val();
        units::bias_activation(z, bias, self.activation)
    }

    /// Mean torques (normalized) for a batch of trajectories laid out time-major:
    /// `x` is `[T, N, FEATURE_DIM]`, the result `[T, N, ACTION_DIM]`. The recurrent net
    /// runs its T steps for every trajectory at once (see [`super::recurrent`]).
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.forward_masked(x, None)
    }

    /// [`Self::forward`] with a dropout mask (`[N, H]`, held over the T steps) on the
    /// outputs of each hidden layer; for the recurrent net, on the states' connection to
    /// the output (see [`super::dropout`]).
    pub fn forward_masked(&self, x: Tensor<3>, dropout: Option<&[Tensor<2>]>) -> Tensor<3> {
        let [t_len, n, f] = x.dims();
        let mask = |l: usize, h: Tensor<2>| match dropout {
            Some(masks) => super::dropout::apply(h, &masks[l]),
            None => h,
        };
        let hidden = match (&self.recurrent, &self.initial_state) {
            (Some(u), Some(h0)) => {
                let layer = &self.hidden[0];
                let bias = layer
                    .bias
                    .as_ref()
                    .expect("hidden layers have a bias")
                    .val();
                let states = recurrent::recurrent_states(
                    x,
                    layer.weight.val(),
                    u.weight.val(),
                    bias,
                    h0.val(),
                    self.activation,
                );
                let h = layer.out_features();
                mask(0, states.reshape([t_len * n, h]))
            }
            _ => self
                .hidden
                .iter()
                .enumerate()
                .fold(x.reshape([t_len * n, f]), |z, (l, layer)| {
                    mask(l, self.hidden_layer(layer, z))
                }),
        };
        let bias = self
            .output
            .bias
            .as_ref()
            .expect("the output layer has a bias");
        (matmul(hidden, self.output.weight.val()) + bias.val().unsqueeze_dim(0))
            .reshape([t_len, n, ACTION_DIM])
    }

    /// Log density (normalized units) of the actions `u` (`[T, N, ACTION_DIM]`) given
    /// the inputs `x` (`[T, N, FEATURE_DIM]`): `[T, N]`.
    pub fn log_prob(&self, x: Tensor<3>, u: Tensor<3>) -> Tensor<2> {
        self.log_prob_with(x, u, None)
    }

    /// [`Self::log_prob`] with the noise held at `fixed_log_std` when given: the
    /// log-stds then get a zero gradient (they stay in the graph, as the optimizers
    /// expect one gradient per parameter) and do not move.
    pub fn log_prob_with(
        &self,
        x: Tensor<3>,
        u: Tensor<3>,
        fixed_log_std: Option<&[f64]>,
    ) -> Tensor<2> {
        self.log_prob_masked(x, u, fixed_log_std, None)
    }

    /// [`Self::log_prob_with`] of the net with the dropout masks `dropout`
    /// ([`Self::forward_masked`]).
    pub fn log_prob_masked(
        &self,
        x: Tensor<3>,
        u: Tensor<3>,
        fixed_log_std: Option<&[f64]>,
        dropout: Option<&[Tensor<2>]>,
    ) -> Tensor<2> {
        let [t_len, n, _] = u.dims();
        let mean = self.forward_masked(x, dropout);
        let log_std = match fixed_log_std {
            None => self.log_std.val(),
            Some(values) => {
                let own = self.log_std.val();
                let fixed = Tensor::<1>::from_data(
                    burn::tensor::TensorData::new(values.to_vec(), [ACTION_DIM]),
                    (&own.device(), own.dtype()),
                );
                own.mul_scalar(0.0) + fixed
            }
        };
        let inv_std = log_std.clone().neg().exp().reshape([1, 1, ACTION_DIM]);
        let z = (u - mean) * inv_std;
        let quad = (z.clone() * z).sum_dim(2).reshape([t_len, n]);
        let norm = log_std.sum() + 0.5 * ACTION_DIM as f64 * (2.0 * std::f64::consts::PI).ln();
        quad.mul_scalar(-0.5) - norm.reshape([1, 1])
    }

    /// Trainable scalars: weights, biases, `h_0` and the log standard deviations.
    pub fn parameters(&self) -> usize {
        self.num_params()
    }

    /// Weights and biases (and `h_0`) alone: the count to compare with the paper's.
    pub fn weights_and_biases(&self) -> usize {
        self.num_params() - ACTION_DIM
    }
}

impl PolicyNet {
    /// Every trainable value, in visiting order ([`Self::with_flat_parameters`] is its
    /// inverse).
    pub fn flat_parameters(&self) -> Vec<f64> {
        struct Collect(Vec<f64>);
        impl burn::module::ModuleVisitor for Collect {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                self.0.extend(super::inference::tensor_values(&param.val()));
            }
        }
        let mut c = Collect(Vec::new());
        self.visit(&mut c);
        c.0
    }

    /// The same network with its trainable values replaced, in visiting order (the
    /// order of [`Self::flat_parameters`]), stored as `dtype`.
    /// Finite-difference checks and precision changes use it.
    pub fn with_flat_parameters(self, values: &[f64], dtype: burn::tensor::DType) -> Self {
        struct SetFlat<'a> {
            values: &'a [f64],
            offset: usize,
            dtype: burn::tensor::DType,
        }
        impl burn::module::ModuleMapper for SetFlat<'_> {
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                let (dtype, offset) = (self.dtype, &mut self.offset);
                let values = self.values;
                param.map(|t| {
                    let shape = t.shape();
                    let n = shape.num_elements();
                    let data =
                        burn::tensor::TensorData::new(values[*offset..*offset + n].to_vec(), shape);
                    *offset += n;
                    let fresh = Tensor::from_data(data, (&t.device(), dtype));
                    if t.is_require_grad() {
                        fresh.require_grad()
                    } else {
                        fresh
                    }
                })
            }
        }
        let mut mapper = SetFlat {
            values,
            offset: 0,
            dtype,
        };
        let net = self.map(&mut mapper);
        assert_eq!(mapper.offset, values.len(), "one value per parameter");
        net
    }
}

trait OutFeatures {
    fn out_features(&self) -> usize;
}

impl OutFeatures for Linear {
    fn out_features(&self) -> usize {
        self.weight.shape().dims::<2>()[1]
    }
}
