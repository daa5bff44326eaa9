//! Trajectories as the time-major tensors the networks read, normalized.

use std::ops::Range;

use anyhow::{Result, ensure};
use burn::tensor::{Device, Tensor, TensorData};

use super::{Dropout, Normalization};
use crate::biped::ACTION_DIM;
use crate::rollout::Trajectory;
use crate::task::FEATURE_DIM;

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
