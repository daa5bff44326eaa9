//! The hidden units with their bias folded in, `a(z + b)`, as one Burn operation.
//!
//! Softplus units spend most of a training's time in `exp` and `log1p`: Burn's generic
//! composition makes a pass for the bias and one for the unit, and the flex backend
//! evaluates each through libm, one element at a time. Here, on flex, the forward pass
//! is one pass (bias and unit) and the backward pass one pass (the unit's derivative
//! from its output, and the bias gradient's column sums), parallel over blocks of rows,
//! with an `exp`/`log1p` written so the compiler vectorizes them (AVX-512 or AVX2 chosen
//! at run time). It is a backend extension with its own backward pass for autodiff; on
//! the other backends (ndarray, wgpu) the same function is Burn's composition.
//!
//! Softplus units are `log σ(s) = −softplus(−s)` (see [`crate::policy::network`]); the
//! derivative from the output `y = log σ(s)` is `σ(−s) = −expm1(y)`, so the backward
//! pass keeps only the output, which the next layer keeps anyway.

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, DispatchDevice, Flex, TensorMetadata, backend_extension};
use burn::tensor::activation;
use burn::tensor::{DType, Shape, Tensor, TensorData};
use burn_flex::FlexTensor;

use crate::policy::Activation;

/// `a(z + b)` for `z` `[rows, h]` and `b` `[h]`, on any backend.
pub fn bias_activation(z: Tensor<2>, bias: Tensor<1>, unit: Activation) -> Tensor<2> {
    if matches!(z.device().inner().as_dispatch(), DispatchDevice::Flex(_)) {
        let (z, b) = (z.into_dispatch(), bias.into_dispatch());
        Tensor::from_dispatch(match unit {
            Activation::Softplus => <Dispatch as FusedUnits>::bias_log_sigmoid(z, b),
            Activation::Relu => <Dispatch as FusedUnits>::bias_relu(z, b),
        })
    } else {
        composed(z, bias, unit)
    }
}

/// Burn's composition of the same function: the fallback, and the reference in tests.
pub fn composed(z: Tensor<2>, bias: Tensor<1>, unit: Activation) -> Tensor<2> {
    let s = z + bias.unsqueeze_dim(0);
    match unit {
        Activation::Softplus => activation::log_sigmoid(s),
        Activation::Relu => activation::relu(s),
    }
}

/// The fused units as backend operations. The default bodies are the generic
/// composition; flex overrides them with the fused kernels.
#[backend_extension(Flex, Autodiff)]
pub trait FusedUnits: Backend {
    /// `log σ(z + b)`.
    fn bias_log_sigmoid(z: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::log_sigmoid(add_bias::<Self>(z, bias))
    }

    /// `max(z + b, 0)`.
    fn bias_relu(z: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::relu(add_bias::<Self>(z, bias))
    }

    /// From the output `y = log σ(s)` and its gradient `g`: `∂/∂s = g σ(−s)` and its
    /// column sums (the bias gradient).
    fn log_sigmoid_grads(
        output: FloatTensor<Self>,
        grad: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let sigma = Self::float_neg(Self::float_sub_scalar(Self::float_exp(output), 1.0.into()));
        column_sums::<Self>(Self::float_mul(grad, sigma))
    }

    /// From the output `y = max(s, 0)` and its gradient `g`: `∂/∂s = g [y > 0]` and its
    /// column sums.
    fn relu_grads(
        output: FloatTensor<Self>,
        grad: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        column_sums::<Self>(Self::relu_backward(output, grad))
    }
}

fn add_bias<B: Backend>(z: FloatTensor<B>, bias: FloatTensor<B>) -> FloatTensor<B> {
    let shape = z.shape();
    let row = B::float_reshape(bias, Shape::new([1, shape[1]]));
    B::float_add(z, B::float_expand(row, shape))
}

fn column_sums<B: Backend>(dz: FloatTensor<B>) -> (FloatTensor<B>, FloatTensor<B>) {
    let h = dz.shape()[1];
    let db = B::float_reshape(B::float_sum_dim(dz.clone(), 0), Shape::new([h]));
    (dz, db)
}

// ---------------------------------------------------------------------------------
// Autodiff: the backward pass of the fused operations.
// ---------------------------------------------------------------------------------

mod autodiff {
    use burn::backend::Autodiff;
    use burn::backend::Backend;
    use burn::backend::autodiff::checkpoint::base::Checkpointer;
    use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
    use burn::backend::autodiff::grads::Gradients;
    use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
    use burn::backend::tensor::FloatTensor;

    use super::FusedUnits;

    /// Which unit a node differentiates.
    #[derive(Debug, Clone, Copy)]
    enum Unit {
        LogSigmoid,
        Relu,
    }

    #[derive(Debug)]
    struct BiasUnit(Unit);

    impl<B: Backend + FusedUnits> Backward<B, 2> for BiasUnit {
        /// The output `y`, from which both units' derivatives follow.
        type State = FloatTensor<B>;

        fn backward(
            self,
            ops: Ops<Self::State, 2>,
            grads: &mut Gradients,
            _checkpointer: &mut Checkpointer,
        ) {
            let grad = grads.consume::<B>(&ops.node);
            let (dz, db) = match self.0 {
                Unit::LogSigmoid => B::log_sigmoid_grads(ops.state, grad),
                Unit::Relu => B::relu_grads(ops.state, grad),
            };
            let [z, b] = ops.parents;
            if let Some(z) = z {
                grads.register::<B>(z.id, dz);
            }
            if let Some(b) = b {
                grads.register::<B>(b.id, db);
            }
        }
    }

    fn forward<B: Backend + FusedUnits, C: CheckpointStrategy>(
        z: FloatTensor<Autodiff<B, C>>,
        bias: FloatTensor<Autodiff<B, C>>,
        unit: Unit,
    ) -> FloatTensor<Autodiff<B, C>> {
        let apply = |z, b| match unit {
            Unit::LogSigmoid => B::bias_log_sigmoid(z, b),
            Unit::Relu => B::bias_relu(z, b),
        };
        match BiasUnit(unit)
            .prepare::<C>([z.node(), bias.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let y = apply(z.into_primitive(), bias.into_primitive());
                prep.finish(y.clone(), y)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(apply(z.into_primitive(), bias.into_primitive()))
            }
        }
    }

    impl<B: Backend + FusedUnits, C: CheckpointStrategy> FusedUnits for Autodiff<B, C> {
        fn bias_log_sigmoid(z: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
            forward::<B, C>(z, bias, Unit::LogSigmoid)
        }

        fn bias_relu(z: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
            forward::<B, C>(z, bias, Unit::Relu)
        }
    }
}

// ---------------------------------------------------------------------------------
// Flex: the fused kernels.
// ---------------------------------------------------------------------------------

/// Rows per parallel block: large enough to amortize the task, small enough to stay in
/// the L2 cache (256 × 50 floats = 50 KB).
const BLOCK_ROWS: usize = 256;

impl FusedUnits for Flex {
    fn bias_log_sigmoid(z: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        forward_kernel(z, bias, simd::log_sigmoid_in_place, log_sigmoid_f64)
    }

    fn bias_relu(z: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        forward_kernel(z, bias, simd::relu_in_place, relu_f64)
    }

    fn log_sigmoid_grads(
        output: FloatTensor<Self>,
        grad: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        backward_kernel(
            output,
            grad,
            simd::log_sigmoid_grad_in_place,
            |y, g| -g * y.exp_m1(),
            ZeroRows::Skip,
        )
    }

    fn relu_grads(
        output: FloatTensor<Self>,
        grad: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        backward_kernel(
            output,
            grad,
            simd::relu_grad_in_place,
            relu_grad_f64,
            ZeroRows::SkipPositive,
        )
    }
}

/// `log σ(s)` in f64.
pub(crate) fn log_sigmoid_f64(s: f64) -> f64 {
    if s >= 0.0 {
        -(-s).exp().ln_1p()
    } else {
        s - s.exp().ln_1p()
    }
}

/// `max(s, 0)` in f64, NaN kept.
pub(crate) fn relu_f64(s: f64) -> f64 {
    if s.is_nan() || s > 0.0 { s } else { 0.0 }
}

/// `g [y > 0]` for `y = max(s, 0)`, NaN kept.
pub(crate) fn relu_grad_f64(y: f64, g: f64) -> f64 {
    if y.is_nan() || y > 0.0 { g } else { 0.0 }
}

/// The tensor's elements in a contiguous buffer this tensor alone owns: itself when it
/// already is one, else a copy.
pub(in crate::policy) fn owned_contiguous(t: FlexTensor) -> FlexTensor {
    let n = t.layout().num_elements();
    let whole = t.is_contiguous()
        && t.layout().start_offset() == 0
        && t.bytes().len() == n * t.dtype().size();
    if whole && t.is_unique() {
        t
    } else {
        FlexTensor::from_data(t.into_data())
    }
}

fn values_f64(t: &FlexTensor) -> Vec<f64> {
    t.to_contiguous()
        .into_data()
        .convert::<f64>()
        .try_into_vec()
        .expect("f64 data")
}

/// `s = z + b`, then the unit in place, block by block.
fn forward_kernel(
    z: FlexTensor,
    bias: FlexTensor,
    unit_f32: fn(&mut [f32]),
    unit_f64: fn(f64) -> f64,
) -> FlexTensor {
    use rayon::prelude::*;
    let shape = z.shape();
    assert_eq!(shape.num_dims(), 2, "the fused units take [rows, h]");
    let h = shape[1];
    assert_eq!(bias.shape().num_elements(), h, "one bias per unit");
    match z.dtype() {
        DType::F32 => {
            let b: Vec<f32> = bias
                .to_contiguous()
                .into_data()
                .convert::<f32>()
                .try_into_vec()
                .expect("f32");
            let mut s = owned_contiguous(z);
            s.storage_mut::<f32>()
                .par_chunks_mut(BLOCK_ROWS * h.max(1))
                .for_each(|block| {
                    for row in block.chunks_exact_mut(h) {
                        for (v, b) in row.iter_mut().zip(&b) {
                            *v += b;
                        }
                    }
                    unit_f32(block);
                });
            s
        }
        DType::F64 => {
            let b = values_f64(&bias);
            let v: Vec<f64> = values_f64(&z)
                .iter()
                .enumerate()
                .map(|(k, z)| unit_f64(z + b[k % h]))
                .collect();
            FlexTensor::from_data(TensorData::new(v, shape))
        }
        dtype => panic!("fused units: unsupported dtype {dtype:?}"),
    }
}

/// What the backward pass does with the rows of `g` that are exactly zero (most of Φ's:
/// see [`super::matmul`]).
#[derive(Clone, Copy, PartialEq)]
enum ZeroRows {
    /// Leaves them as they are: `dz = g` there, to the bit, where `a'(y)` is positive
    /// and finite for every output (softplus: `σ(−s) > 0`). They add nothing to the
    /// column sums, which start from +0.
    Skip,
    /// Leaves the rows of +0 alone, and computes those with a −0 (ReLU: `g [y > 0]` is
    /// +0 for `g = +0` whatever `y`, but writes +0 over a −0 where `y ≤ 0`). The data
    /// gradients of [`super::matmul`] write their zero rows as +0.
    SkipPositive,
    /// Computes them like any other row: the reference in tests.
    #[cfg(test)]
    Compute,
}

/// `dz = g a'(y)` in place of `g`, and the column sums of `dz`, block by block.
fn backward_kernel(
    output: FlexTensor,
    grad: FlexTensor,
    unit_f32: fn(&[f32], &mut [f32]),
    unit_f64: fn(f64, f64) -> f64,
    zero_rows: ZeroRows,
) -> (FlexTensor, FlexTensor) {
    use rayon::prelude::*;
    let shape = output.shape();
    let h = shape[1];
    assert_eq!(grad.shape(), shape, "output and gradient shapes differ");
    match output.dtype() {
        DType::F32 => {
            let y = output.to_contiguous();
            let y: &[f32] = y.as_slice().expect("contiguous");
            let mut dz = owned_contiguous(grad);
            let width = BLOCK_ROWS * h.max(1);
            // Per-block partial sums, added in block order: the same bits whatever the
            // threads.
            let partials: Vec<Vec<f64>> = dz
                .storage_mut::<f32>()
                .par_chunks_mut(width)
                .zip(y.par_chunks(width))
                .map(|(g, y)| {
                    let mut sums = vec![0f64; h];
                    for rows in row_runs(g, h, zero_rows) {
                        let (g, y) = (&mut g[rows.clone()], &y[rows]);
                        unit_f32(y, g);
                        for row in g.chunks_exact(h) {
                            for (s, v) in sums.iter_mut().zip(row) {
                                *s += *v as f64;
                            }
                        }
                    }
                    sums
                })
                .collect();
            let mut db = vec![0f64; h];
            for p in &partials {
                db.iter_mut().zip(p).for_each(|(a, b)| *a += b);
            }
            let db: Vec<f32> = db.into_iter().map(|v| v as f32).collect();
            (dz, FlexTensor::from_data(TensorData::new(db, [h])))
        }
        DType::F64 => {
            let dz: Vec<f64> = values_f64(&output)
                .iter()
                .zip(values_f64(&grad))
                .map(|(&y, g)| unit_f64(y, g))
                .collect();
            let mut db = vec![0f64; h];
            for row in dz.chunks_exact(h) {
                db.iter_mut().zip(row).for_each(|(s, v)| *s += v);
            }
            (
                FlexTensor::from_data(TensorData::new(dz, shape)),
                FlexTensor::from_data(TensorData::new(db, [h])),
            )
        }
        dtype => panic!("fused units: unsupported dtype {dtype:?}"),
    }
}

/// The element ranges of `g`'s runs of consecutive rows (`h` wide) to compute: all of
/// `g` at once, or the runs between the rows that [`ZeroRows`] skips.
fn row_runs(g: &[f32], h: usize, zero_rows: ZeroRows) -> Vec<std::ops::Range<usize>> {
    use super::matmul::zero_rows::{is_positive_zero, is_zero};
    let skips: fn(&[f32]) -> bool = match zero_rows {
        _ if h == 0 => return std::iter::once(0..g.len()).collect(),
        #[cfg(test)]
        ZeroRows::Compute => return std::iter::once(0..g.len()).collect(),
        ZeroRows::Skip => is_zero,
        ZeroRows::SkipPositive => is_positive_zero,
    };
    let mut runs: Vec<std::ops::Range<usize>> = Vec::new();
    for (r, row) in g.chunks_exact(h).enumerate() {
        if skips(row) {
            continue;
        }
        match runs.last_mut() {
            Some(run) if run.end == r * h => run.end += h,
            _ => runs.push(r * h..(r + 1) * h),
        }
    }
    runs
}

/// `exp`, `log1p` and `expm1` for f32 without branches, so that loops over them
/// vectorize, compiled for AVX-512 and AVX2 (both with FMA: the polynomials use
/// `mul_add`) and the baseline (where `mul_add` is a libm call: slow, same values), chosen
/// at run time. No denormal is ever produced.
///
/// The loops are bound by the length of each element's chain of dependent operations
/// (the reorder window holds two or three 8-lane vectors of it), not by the arithmetic,
/// so the polynomials are evaluated by Estrin's scheme (powers of the argument, then
/// pairs of terms in parallel) rather than Horner's, and `log1p` is one polynomial on
/// [0, 1] without a range reduction or a division: the `log1p` alone halved the softplus
/// loop's time per element (`experiments/bench/README.md`, issue 27).
pub(crate) mod simd {
    /// 1.5 · 2²³: adding it to a float in [−2²², 2²²] rounds it to an integer.
    pub(super) const ROUND: f32 = 12_582_912.0;

    /// `exp(x)` for `x ≤ 0`, clamped below at −87 so the result stays a normal float.
    #[inline(always)]
    pub fn exp_nonpositive(x: f32) -> f32 {
        let (rounded, e) = exp_reduced(x);
        // 2ⁿ: `rounded` is ROUND + n with n in [−126, 0], one unit per ulp, so its bits
        // hold n. `n as i32` gives the same integer, but a cast saturates, which LLVM
        // does lane by lane: about 15% of deep 50's Φ went to those scalar lanes.
        let n = rounded.to_bits() as i32 - ROUND.to_bits() as i32;
        e * f32::from_bits(((n + 127) << 23) as u32)
    }

    /// `exp(x) = 2ⁿ e^r` for `x ≤ 0` (clamped at −87): `(ROUND + n, e^r)`, with Cephes'
    /// polynomial for `e^r` on |r| ≤ ln 2 / 2 (about 1 ulp).
    #[inline(always)]
    pub(super) fn exp_reduced(x: f32) -> (f32, f32) {
        let x = x.max(-87.0);
        let rounded = x * std::f32::consts::LOG2_E + ROUND;
        let n = rounded - ROUND;
        let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
        // e^r = 1 + r + r² q(r), q = 1/2 + r/6 + … by Estrin: (a + b r²) + c r⁴.
        let r2 = r * r;
        let a = 1.666_666_5e-1_f32.mul_add(r, 0.5);
        let b = 8.333_452e-3_f32.mul_add(r, 4.166_579_6e-2);
        let c = 1.987_569_1e-4_f32.mul_add(r, 1.398_199_9e-3);
        let q = c.mul_add(r2, b).mul_add(r2, a);
        (rounded, q.mul_add(r2, r + 1.0))
    }

    /// `log(1 + t)` for `t` in [0, 1]: `t P(t)`, `P` of degree 9 fitted to
    /// `log(1 + t) / t` (least squares in the relative error at Chebyshev nodes;
    /// 1.3 · 10⁻⁷ at most), so tiny `t` gives `t` and 0 gives 0.
    #[inline(always)]
    pub fn ln_1p_unit(t: f32) -> f32 {
        const P: [f32; 10] = [
            1.0,
            -0.499_998_9,
            0.333_296_66,
            -0.249_511_67,
            0.196_610_18,
            -0.152_632_74,
            0.105_329_506,
            -0.056_269_526,
            0.019_487_686,
            -0.003_163_999_4,
        ];
        let t2 = t * t;
        let t4 = t2 * t2;
        let t8 = t4 * t4;
        let low = P[3].mul_add(t, P[2]).mul_add(t2, P[1].mul_add(t, P[0]));
        let high = P[7].mul_add(t, P[6]).mul_add(t2, P[5].mul_add(t, P[4]));
        let p = P[9].mul_add(t, P[8]).mul_add(t8, high.mul_add(t4, low));
        t * p
    }

    /// `log σ(s) = min(s, 0) − log(1 + exp(−|s|))`.
    #[inline(always)]
    pub fn log_sigmoid(s: f32) -> f32 {
        let y = s.min(0.0) - ln_1p_unit(exp_nonpositive(-s.abs()));
        if s.is_nan() { s } else { y }
    }

    /// `expm1(y)` for `y ≤ 0`: a Taylor polynomial near 0, `exp(y) − 1` beyond.
    #[inline(always)]
    pub fn exp_m1_nonpositive(y: f32) -> f32 {
        // expm1(y) = y + y² p(y), p = Σ yᵏ/(k + 2)! for k ≤ 6, by Estrin.
        let y2 = y * y;
        let y4 = y2 * y2;
        let a0 = (1.0 / 6.0_f32).mul_add(y, 0.5);
        let a1 = (1.0 / 120.0_f32).mul_add(y, 1.0 / 24.0);
        let a2 = (1.0 / 5040.0_f32).mul_add(y, 1.0 / 720.0);
        let p = (1.0 / 40_320.0_f32)
            .mul_add(y2, a2)
            .mul_add(y4, a1.mul_add(y2, a0));
        let near = p.mul_add(y2, y);
        if y > -0.346_573_6 {
            near
        } else {
            exp_nonpositive(y) - 1.0
        }
    }

    macro_rules! dispatched {
        ($(#[$doc:meta])* $name:ident ($($arg:ident : $ty:ty),*) $body:block) => {
            $(#[$doc])*
            pub fn $name($($arg: $ty),*) {
                #[inline(always)]
                fn generic($($arg: $ty),*) $body
                #[cfg(target_arch = "x86_64")]
                {
                    #[target_feature(enable = "avx512f,fma")]
                    fn avx512($($arg: $ty),*) { generic($($arg),*) }
                    #[target_feature(enable = "avx2,fma")]
                    fn avx2($($arg: $ty),*) { generic($($arg),*) }
                    use crate::policy::simd::Path;
                    match crate::policy::simd::path() {
                        // SAFETY: `enter` checked avx512f, avx2 and fma, all `avx512`
                        // is compiled for.
                        Path::Avx512 => return Path::Avx512.enter(|| unsafe { avx512($($arg),*) }),
                        // SAFETY: `enter` checked avx2 and fma, all `avx2` is compiled
                        // for.
                        Path::Avx2 => return Path::Avx2.enter(|| unsafe { avx2($($arg),*) }),
                        Path::Portable => {}
                    }
                }
                generic($($arg),*)
            }
        };
    }

    dispatched!(
        /// `s ← log σ(s)`.
        log_sigmoid_in_place(s: &mut [f32]) {
            for v in s {
                *v = log_sigmoid(*v);
            }
        }
    );

    dispatched!(
        /// `s ← max(s, 0)`, NaN kept.
        relu_in_place(s: &mut [f32]) {
            for v in s {
                *v = if v.is_nan() || *v > 0.0 { *v } else { 0.0 };
            }
        }
    );

    dispatched!(
        /// `g ← g σ(−s) = −g expm1(y)` for `y = log σ(s)`.
        log_sigmoid_grad_in_place(y: &[f32], g: &mut [f32]) {
            for (g, &y) in g.iter_mut().zip(y) {
                *g *= -exp_m1_nonpositive(y);
            }
        }
    );

    dispatched!(
        /// `g ← g [y > 0]` for `y = max(s, 0)`, NaN kept.
        relu_grad_in_place(y: &[f32], g: &mut [f32]) {
            for (g, &y) in g.iter_mut().zip(y) {
                *g = if y.is_nan() || y > 0.0 { *g } else { 0.0 };
            }
        }
    );
}

#[cfg(test)]
mod tests {
    use burn::tensor::{DType, Device, Tensor, TensorData};

    use burn_flex::FlexTensor;

    use super::{bias_activation, composed, simd};
    use crate::policy::Activation;

    const ROWS: usize = 700;
    const H: usize = 23;

    /// `exp_nonpositive` as first written, its 2ⁿ from a (saturating) cast of `n`.
    fn exp_nonpositive_by_cast(x: f32) -> f32 {
        let (rounded, e) = simd::exp_reduced(x);
        let n = rounded - simd::ROUND;
        e * f32::from_bits(((n as i32 + 127) << 23) as u32)
    }

    #[test]
    fn every_simd_path_this_cpu_supports_gives_the_portable_units_bits() {
        use crate::policy::simd::{Path, forced};
        // Arguments across the branches: large of both signs, near 0, the clamp.
        let xs: Vec<f32> = (0..4099)
            .map(|k| (k as f32 - 2049.0) * 0.071 + if k % 7 == 0 { 1e-6 } else { 0.0 })
            .chain([-100.0, 100.0, -0.0, 0.0, -87.5, 30.0])
            .collect();
        let run = |path: Path| {
            forced(path, || {
                let (mut a, mut b) = (xs.clone(), xs.clone());
                simd::log_sigmoid_in_place(&mut a);
                simd::relu_in_place(&mut b);
                let (mut ga, mut gb) = (vec![0.37f32; xs.len()], vec![-1.25f32; xs.len()]);
                simd::log_sigmoid_grad_in_place(&a, &mut ga);
                simd::relu_grad_in_place(&b, &mut gb);
                [a, b, ga, gb].map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>())
            })
        };
        let portable = run(Path::Portable);
        let mut checked = 0;
        for path in Path::ALL.into_iter().filter(|p| p.supported()) {
            assert_eq!(run(path), portable, "{path:?}");
            checked += 1;
        }
        assert!(checked >= 1);
    }

    #[test]
    fn exp_takes_its_power_of_two_from_the_rounding_constants_bits_exactly_as_a_cast() {
        // Every 97th float from −0 to −10⁴ (12 M of them), the clamp and the odd ones.
        let swept = (0x8000_0000u32..=(-1e4f32).to_bits())
            .step_by(97)
            .map(f32::from_bits);
        let odd = [
            0.0,
            -0.0,
            -87.0,
            -87.000_01,
            -86.999_99,
            -1e-45,
            -1e-38,
            f32::NAN,
        ];
        for x in swept.chain(odd) {
            let (got, want) = (simd::exp_nonpositive(x), exp_nonpositive_by_cast(x));
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "exp({x:e}): {got:e} against {want:e}"
            );
        }
    }

    /// Inputs spread over the range where both branches and both limits of the units
    /// matter, and a gradient to pull back.
    fn inputs(dtype: DType, device: &Device) -> (Tensor<2>, Tensor<1>, Tensor<2>) {
        let v = |n: usize, scale: f64, seed: usize| -> Vec<f64> {
            (0..n)
                .map(|k| scale * crate::policy::tests::noise(seed * 7919 + k))
                .collect()
        };
        let t2 = |v: Vec<f64>| {
            Tensor::<2>::from_data(TensorData::new(v, [ROWS, H]), (device, dtype)).require_grad()
        };
        let z = t2(v(ROWS * H, 25.0, 1));
        let b = Tensor::<1>::from_data(TensorData::new(v(H, 3.0, 2), [H]), (device, dtype))
            .require_grad();
        let g = Tensor::<2>::from_data(
            TensorData::new(v(ROWS * H, 1.0, 3), [ROWS, H]),
            (device, dtype),
        );
        (z, b, g)
    }

    /// `Σ g ⊙ f(z, b)`, its value and its gradients with respect to `z` and `b`.
    fn pulled_back(
        f: fn(Tensor<2>, Tensor<1>, Activation) -> Tensor<2>,
        unit: Activation,
        dtype: DType,
        device: &Device,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (z, b, g) = inputs(dtype, device);
        let y = f(z.clone(), b.clone(), unit);
        let grads = (y.clone() * g).sum().backward();
        let vec = |t: Tensor<2>| t.into_data().convert::<f64>().try_to_vec::<f64>().unwrap();
        let dz = z.grad(&grads).unwrap();
        let db = b.grad(&grads).unwrap().unsqueeze_dim::<2>(0);
        (vec(y), vec(dz), vec(db))
    }

    /// `|a − b| ≤ rel · max(|a|, |b|, floor_k)`.
    fn assert_close(a: &[f64], b: &[f64], rel: f64, floor: &[f64], what: &str) {
        assert_eq!(a.len(), b.len());
        for (k, (x, y)) in a.iter().zip(b).enumerate() {
            let scale = x.abs().max(y.abs()).max(floor[k]).max(1e-6);
            assert!((x - y).abs() <= rel * scale, "{what}[{k}]: {x} vs {y}");
        }
    }

    #[test]
    fn the_fused_units_equal_burns_composition_in_f32() {
        let device = Device::flex().autodiff();
        for unit in [Activation::Softplus, Activation::Relu] {
            let fused = pulled_back(bias_activation, unit, DType::F32, &device);
            let reference = pulled_back(composed, unit, DType::F32, &device);
            let none = vec![0.0; ROWS * H];
            assert_close(&fused.0, &reference.0, 1e-5, &none, "output");
            assert_close(&fused.1, &reference.1, 1e-5, &none, "∂/∂z");
            // A bias gradient is a sum of 700 terms of both signs: its rounding error is
            // relative to the sum of their magnitudes.
            let magnitudes: Vec<f64> = (0..H)
                .map(|j| (0..ROWS).map(|r| reference.1[r * H + j].abs()).sum())
                .collect();
            assert_close(&fused.2, &reference.2, 1e-5, &magnitudes, "∂/∂b");
        }
    }

    /// The fused backward pass against central differences of the fused forward pass,
    /// in f64, at a few entries of `z` and every bias.
    #[test]
    fn the_fused_gradient_matches_central_differences_in_f64() {
        let device = Device::flex().autodiff();
        for unit in [Activation::Softplus, Activation::Relu] {
            let (_, dz, db) = pulled_back(bias_activation, unit, DType::F64, &device);
            let (z, b, g) = inputs(DType::F64, &device);
            let value = |z: Tensor<2>, b: Tensor<1>| -> f64 {
                (bias_activation(z.detach(), b.detach(), unit) * g.clone())
                    .sum()
                    .into_scalar::<f64>()
            };
            let eps = 1e-6;
            for k in (0..ROWS * H).step_by(997) {
                let (r, c) = (k / H, k % H);
                let bump = |sign: f64| {
                    let mut d = vec![0f64; ROWS * H];
                    d[k] = sign * eps;
                    z.clone()
                        + Tensor::<2>::from_data(
                            TensorData::new(d, [ROWS, H]),
                            (&device, DType::F64),
                        )
                };
                let fd = (value(bump(1.0), b.clone()) - value(bump(-1.0), b.clone())) / (2.0 * eps);
                assert!(
                    (fd - dz[k]).abs() < 1e-6 * fd.abs().max(1.0),
                    "∂/∂z[{r},{c}]: {fd} vs {}",
                    dz[k]
                );
            }
            for j in 0..H {
                let bump = |sign: f64| {
                    let mut d = vec![0f64; H];
                    d[j] = sign * eps;
                    b.clone()
                        + Tensor::<1>::from_data(TensorData::new(d, [H]), (&device, DType::F64))
                };
                let fd = (value(z.clone(), bump(1.0)) - value(z.clone(), bump(-1.0))) / (2.0 * eps);
                assert!(
                    (fd - db[j]).abs() < 1e-6 * fd.abs().max(1.0),
                    "∂/∂b[{j}]: {fd} vs {}",
                    db[j]
                );
            }
        }
    }

    /// The f32 approximations against f64 libm, over the whole range the units see.
    #[test]
    fn the_vectorizable_functions_match_libm() {
        let mut worst = [0f64; 3];
        for i in 0..=200_000 {
            // Exactly representable in f32, so the errors are the functions' own.
            let s = (-60.0 + 120.0 * i as f64 / 200_000.0) as f32 as f64;
            let exact = if s >= 0.0 {
                -(-s).exp().ln_1p()
            } else {
                s - s.exp().ln_1p()
            };
            let got = simd::log_sigmoid(s as f32) as f64;
            worst[0] = worst[0].max((got - exact).abs() / exact.abs().max(1e-30));
            let y = exact as f32;
            let expm1 = (y as f64).exp_m1();
            let got = simd::exp_m1_nonpositive(y) as f64;
            worst[1] = worst[1].max((got - expm1).abs() / expm1.abs().max(1e-30));
            if s <= 0.0 {
                let e = s.max(-87.0).exp();
                let got = simd::exp_nonpositive(s as f32) as f64;
                worst[2] = worst[2].max((got - e).abs() / e);
            }
        }
        // f32 rounding of the argument alone is up to 6e-8 relative; allow a few ulp.
        assert!(worst.iter().all(|&w| w < 1e-6), "relative errors {worst:?}");
    }

    /// [`ZeroRows::Skip`]'s premise: `σ(−s) = −expm1(y)` is positive and finite for every
    /// output `y = log σ(s)`, so that `dz = 0 · σ(−s)` is `g`'s zero with its sign.
    #[test]
    fn the_softplus_derivative_is_positive_for_every_output() {
        let swept = (0..=u32::MAX).step_by(4099).map(f32::from_bits);
        let odd = [0.0, -0.0, 87.0, 88.0, 1e30, f32::MAX, f32::INFINITY, -1e30];
        for s in swept.chain(odd).filter(|s| !s.is_nan()) {
            let y = simd::log_sigmoid(s);
            let d = -simd::exp_m1_nonpositive(y);
            assert!(
                y < 0.0 && d > 0.0 && d.is_finite(),
                "s = {s:e}: y = {y:e}, σ(−s) = {d:e}"
            );
        }
    }

    /// The bits of `∂/∂z` and `∂/∂b` from the backward kernel over `[rows, h]` outputs `y`
    /// and gradient `g`.
    fn backward_bits(
        y: &[f32],
        g: &[f32],
        h: usize,
        unit_f32: fn(&[f32], &mut [f32]),
        unit_f64: fn(f64, f64) -> f64,
        zero_rows: super::ZeroRows,
    ) -> (Vec<u32>, Vec<u32>) {
        use burn::tensor::TensorData;
        let t = |v: &[f32]| FlexTensor::from_data(TensorData::new(v.to_vec(), [v.len() / h, h]));
        let (dz, db) = super::backward_kernel(t(y), t(g), unit_f32, unit_f64, zero_rows);
        let bits = |t: FlexTensor| -> Vec<u32> {
            let v: Vec<f32> = t.into_data().convert::<f32>().try_into_vec().unwrap();
            v.iter().map(|x| x.to_bits()).collect()
        };
        (bits(dz), bits(db))
    }

    /// The backward kernel over a gradient most of whose rows are zero (of both signs),
    /// those rows skipped, against the same kernel computing every row: the same bits.
    #[test]
    fn the_softplus_backward_pass_skips_zero_rows_without_changing_a_bit() {
        let (rows, h) = (2000, 50);
        let value = |k: usize, scale: f64| scale * crate::policy::tests::noise(k);
        let y: Vec<f32> = (0..rows * h)
            .map(|k| simd::log_sigmoid(value(k, 25.0) as f32))
            .collect();
        let g: Vec<f32> = (0..rows * h)
            .map(|k| match (k / h) % 7 {
                0 | 3 => value(k + 1_000_003, 1.0) as f32,
                1 => -0.0,
                _ => 0.0,
            })
            .collect();
        let run = |zero_rows| {
            backward_bits(
                &y,
                &g,
                h,
                simd::log_sigmoid_grad_in_place,
                |y, g| -g * y.exp_m1(),
                zero_rows,
            )
        };
        // Only rows 0 and 3 of every 7 are computed.
        let computed_rows: usize = super::row_runs(&g, h, super::ZeroRows::Skip)
            .iter()
            .map(|r| r.len() / h)
            .sum();
        assert_eq!(
            computed_rows,
            (0..rows).filter(|r| r % 7 == 0 || r % 7 == 3).count()
        );
        let (skipped, computed) = (run(super::ZeroRows::Skip), run(super::ZeroRows::Compute));
        assert!(skipped.0 == computed.0, "∂/∂z differs");
        assert!(skipped.1 == computed.1, "∂/∂b differs");
        assert!(computed.1.iter().all(|b| f32::from_bits(*b) != 0.0));
    }

    /// The same for ReLU, whose +0 rows alone are skipped: rows of values, of +0, of
    /// −0 and of both, against outputs of every sign, zeros and NaNs.
    #[test]
    fn the_relu_backward_pass_skips_positive_zero_rows_without_changing_a_bit() {
        let (rows, h) = (2000, 50);
        let value = |k: usize, scale: f64| scale * crate::policy::tests::noise(k);
        let y: Vec<f32> = (0..rows * h)
            .map(|k| match k % 11 {
                0 => f32::NAN,
                1 => 0.0,
                _ => (value(k, 3.0) as f32).max(0.0),
            })
            .collect();
        let g: Vec<f32> = (0..rows * h)
            .map(|k| match (k / h) % 7 {
                0 | 3 => value(k + 1_000_003, 1.0) as f32,
                1 => -0.0,
                2 if k % 2 == 0 => -0.0,
                _ => 0.0,
            })
            .collect();
        let run = |zero_rows| {
            backward_bits(
                &y,
                &g,
                h,
                simd::relu_grad_in_place,
                super::relu_grad_f64,
                zero_rows,
            )
        };
        // Rows 4, 5 and 6 of every 7 (+0 only) are skipped.
        let computed_rows: usize = super::row_runs(&g, h, super::ZeroRows::SkipPositive)
            .iter()
            .map(|r| r.len() / h)
            .sum();
        assert_eq!(computed_rows, (0..rows).filter(|r| r % 7 < 4).count());
        let skipped = run(super::ZeroRows::SkipPositive);
        let computed = run(super::ZeroRows::Compute);
        assert!(skipped.0 == computed.0, "∂/∂z differs");
        assert!(skipped.1 == computed.1, "∂/∂b differs");
        // The −0 rows came out +0 where y ≤ 0 and −0 where y > 0: both kinds were there.
        let row1 = &computed.0[h..2 * h];
        assert!(row1.contains(&0) && row1.contains(&(-0.0f32).to_bits()));
    }

    #[test]
    fn no_result_is_denormal() {
        for s in [-200.0f32, -88.0, -87.0, 87.0, 88.0, 200.0, 1e30, -1e30] {
            let y = simd::log_sigmoid(s);
            assert!(y == 0.0 || y.is_normal(), "log σ({s}) = {y}");
            let e = simd::exp_nonpositive(-s.abs());
            assert!(e.is_normal(), "exp(−|{s}|) = {e}");
        }
        assert!(simd::log_sigmoid(f32::NAN).is_nan());
    }
}
