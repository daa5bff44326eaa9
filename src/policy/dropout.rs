//! Dropout on the hidden units (`[policy] dropout`), the paper's proposed stochastic
//! regularization against controllers that memorize a pattern of slopes.
//!
//! # How it is applied
//!
//! - **Where**: to the outputs of every hidden layer, one rate per layer, as inverted
//!   dropout (a kept unit is scaled by `1/(1 − p)`, so the deterministic net is the
//!   expectation of a unit and needs no rescaling). Recurrent nets: to the hidden state's
//!   connection to the output `V h_t`, the recurrence `U h_{t−1}` unmasked (the
//!   non-recurrent connections, as in Zaremba et al. 2014).
//! - **One mask per trajectory, held through its time steps** (for every architecture):
//!   for recurrent nets this is variational dropout (Gal and Ghahramani 2016); for
//!   feed-forward ones it keeps the masks of Φ's 1000 trajectories a `[N, H]` tensor
//!   instead of `[700·N, H]` (140 MB per layer at deep 50's scale). A feed-forward
//!   supervised fit on single time steps ([`super::TrajectoryBatch::steps_of`]) draws one
//!   per time step, the usual dropout.
//! - **When**: in the supervised fit (fresh masks for every minibatch; off there with
//!   `dropout_in_fit = false`) and in the optimization of Φ, where LBFGS and its line search need one deterministic function:
//!   the masks are drawn once per GPS iteration from the run's seed
//!   ([`crate::seeds::Purpose::Dropout`]) and held for that whole optimization.
//! - **Never** in sampling, in the importance weights of the policies that drew samples,
//!   in the estimate that accepts or rejects a candidate, or in evaluation: those run
//!   the deterministic net (masks are a field of the training batch, which nothing else
//!   builds, and [`super::InferencePolicy`] has none).

use anyhow::{Result, ensure};
use burn::tensor::{DType, Device, Tensor, TensorData};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

/// The most hidden layers a network has (deep: 2).
pub const MAX_LAYERS: usize = 2;

/// The dropout rate of each hidden layer; none (the default) is off.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(try_from = "Vec<f64>", into = "Vec<f64>")]
pub struct Dropout {
    rates: [f64; MAX_LAYERS],
    layers: usize,
}

impl TryFrom<Vec<f64>> for Dropout {
    type Error = anyhow::Error;
    fn try_from(rates: Vec<f64>) -> Result<Self> {
        Dropout::new(&rates)
    }
}

impl From<Dropout> for Vec<f64> {
    fn from(d: Dropout) -> Self {
        d.rates().to_vec()
    }
}

impl Dropout {
    /// Off: no masks anywhere.
    pub const OFF: Dropout = Dropout {
        rates: [0.0; MAX_LAYERS],
        layers: 0,
    };

    /// One rate per hidden layer, each in `[0, 1)`.
    pub fn new(rates: &[f64]) -> Result<Self> {
        ensure!(
            rates.len() <= MAX_LAYERS,
            "dropout: {} rates, but a network has at most {MAX_LAYERS} hidden layers",
            rates.len()
        );
        for &p in rates {
            ensure!(
                p.is_finite() && (0.0..1.0).contains(&p),
                "dropout: every rate must be in [0, 1), got {p}"
            );
        }
        let mut out = Dropout {
            rates: [0.0; MAX_LAYERS],
            layers: rates.len(),
        };
        out.rates[..rates.len()].copy_from_slice(rates);
        Ok(out)
    }

    /// The same rate on `layers` hidden layers.
    pub fn uniform(rate: f64, layers: usize) -> Result<Self> {
        Dropout::new(&vec![rate; layers])
    }

    pub fn is_off(&self) -> bool {
        self.layers == 0
    }

    pub fn rates(&self) -> &[f64] {
        &self.rates[..self.layers]
    }

    /// Masks for `count` columns (trajectories, or single steps) of `hidden` units, one
    /// `[count, hidden]` tensor per layer: 0 where a unit is dropped, `1/(1 − p)` where
    /// it is kept (exactly 1 at rate 0), drawn from `seed` alone.
    pub fn masks(
        &self,
        count: usize,
        hidden: usize,
        seed: u64,
        (device, dtype): (&Device, DType),
    ) -> Vec<Tensor<2>> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        self.rates()
            .iter()
            .map(|&p| {
                let kept = (1.0 / (1.0 - p)) as f32;
                let values: Vec<f32> = (0..count * hidden)
                    .map(|_| if rng.random::<f64>() < p { 0.0 } else { kept })
                    .collect();
                Tensor::from_data(TensorData::new(values, [count, hidden]), (device, dtype))
            })
            .collect()
    }
}

/// `h` (`[T, N, H]` or `[T·N, H]` with `rows_per_step` = N) with `mask` (`[N, H]`)
/// applied to every time step.
pub fn apply(h: Tensor<2>, mask: &Tensor<2>) -> Tensor<2> {
    let [rows, units] = h.dims();
    let [n, _] = mask.dims();
    (h.reshape([rows / n, n, units]) * mask.clone().unsqueeze_dim(0)).reshape([rows, units])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_are_checked_and_round_trip_through_toml() {
        assert!(Dropout::new(&[1.0]).is_err());
        assert!(Dropout::new(&[-0.1]).is_err());
        assert!(Dropout::new(&[f64::NAN]).is_err());
        assert!(Dropout::new(&[0.1, 0.2, 0.3]).is_err());
        #[derive(Serialize, Deserialize)]
        struct C {
            dropout: Dropout,
        }
        let c: C = toml::from_str("dropout = [0.1, 0.5]").unwrap();
        assert_eq!(c.dropout.rates(), &[0.1, 0.5]);
        assert_eq!(toml::to_string(&c).unwrap().trim(), "dropout = [0.1, 0.5]");
        assert!(toml::from_str::<C>("dropout = [1.5]").is_err());
    }

    #[test]
    fn masks_drop_the_rate_and_scale_the_rest_to_keep_the_mean() {
        let device = Device::flex();
        let d = Dropout::new(&[0.2, 0.5]).unwrap();
        let masks = d.masks(400, 50, 7, (&device, DType::F32));
        assert_eq!(masks.len(), 2);
        for (mask, p) in masks.into_iter().zip([0.2, 0.5]) {
            let v = mask.into_data().try_to_vec::<f32>().unwrap();
            let dropped = v.iter().filter(|&&x| x == 0.0).count() as f64 / v.len() as f64;
            // 20 000 Bernoulli draws: 4.5 standard deviations is about 0.016.
            assert!((dropped - p).abs() < 0.016, "rate {p}: dropped {dropped}");
            let kept = (1.0 / (1.0 - p)) as f32;
            assert!(v.iter().all(|&x| x == 0.0 || x == kept));
            let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len() as f64;
            assert!((mean - 1.0).abs() < 0.03, "rate {p}: mean {mean}");
        }
        // The same seed, the same masks; another seed, others.
        let a = d.masks(10, 5, 1, (&device, DType::F32))[0]
            .clone()
            .into_data();
        let b = d.masks(10, 5, 1, (&device, DType::F32))[0]
            .clone()
            .into_data();
        let c = d.masks(10, 5, 2, (&device, DType::F32))[0]
            .clone()
            .into_data();
        assert_eq!(a, b);
        assert_ne!(a, c);
        // Rate 0: exactly ones.
        let ones = Dropout::new(&[0.0])
            .unwrap()
            .masks(10, 5, 3, (&device, DType::F32))[0]
            .clone()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(ones.iter().all(|&x| x == 1.0));
    }
}
