//! The recurrent layer's 700 steps, `h_t = a(x_t W + h_{t-1} U + b)` from a learned
//! `h_0`, as one Burn operation.
//!
//! Unrolled in Burn, every step is a handful of autodiff nodes on `[n, H]` tensors far
//! below the sizes where the work outweighs the bookkeeping (recurrent 20: 1800 × 20),
//! and the input projection stays per step, since the backward pass of a slice writes a
//! gradient the size of its source. Here `x W` is one matrix product over all steps
//! (its weight gradient one more), and on flex the recurrence is one loop in each
//! direction: a product with `U`, the bias and the unit in place per step forward;
//! backward, through time, `dz_t = (g_t + dz_{t+1} Uᵀ) a'(h_t)`, with `dU`, `db` and
//! `dh_0` summed once at the end. On the other backends (ndarray, wgpu) the same layer is
//! Burn's unrolled composition.

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, DispatchDevice, Flex, TensorMetadata, backend_extension};
use burn::tensor::{Bytes, DType, Shape, Tensor};
use burn_flex::{FlexTensor, Layout};

use super::kernels::gemm::{self, View};
use super::kernels::recurrent_weight_gradient;
use super::matmul::matmul;
use super::{Activation, units};

/// The states `h_1..h_T` (`[T, n, H]`) of the inputs `x` (`[T, n, F]`) with `W`
/// (`[F, H]`), `U` (`[H, H]`), `b` (`[H]`) and `h_0` (`[H]`), on any backend.
pub fn recurrent_states(
    x: Tensor<3>,
    w: Tensor<2>,
    u: Tensor<2>,
    bias: Tensor<1>,
    h0: Tensor<1>,
    unit: Activation,
) -> Tensor<3> {
    if matches!(x.device().inner().as_dispatch(), DispatchDevice::Flex(_)) {
        let [t_len, n, f] = x.dims();
        let h = w.dims()[1];
        let xw = matmul(x.reshape([t_len * n, f]), w).reshape([t_len, n, h]);
        let (xw, u, b, h0) = (
            xw.into_dispatch(),
            u.into_dispatch(),
            bias.into_dispatch(),
            h0.into_dispatch(),
        );
        Tensor::from_dispatch(match unit {
            Activation::Softplus => {
                <Dispatch as FusedRecurrence>::recurrence_log_sigmoid(xw, u, b, h0)
            }
            Activation::Relu => <Dispatch as FusedRecurrence>::recurrence_relu(xw, u, b, h0),
        })
    } else {
        unrolled(x, w, u, bias, h0, unit)
    }
}

/// Burn's unrolled composition of the same layer: the fallback, and the reference in
/// tests. It slices the inputs (data, no gradient) rather than `x W`: the backward pass
/// of a slice writes a gradient the size of its source, which over T slices of a
/// tracked tensor would cost O(T²).
pub fn unrolled(
    x: Tensor<3>,
    w: Tensor<2>,
    u: Tensor<2>,
    bias: Tensor<1>,
    h0: Tensor<1>,
    unit: Activation,
) -> Tensor<3> {
    let [t_len, n, f] = x.dims();
    let h = w.dims()[1];
    let mut state = h0.reshape([1, h]).expand([n, h]);
    let mut states = Vec::with_capacity(t_len);
    for t in 0..t_len {
        let x_t = x.clone().narrow(0, t, 1).reshape([n, f]);
        let z = matmul(x_t, w.clone()) + matmul(state, u.clone());
        state = units::bias_activation(z, bias.clone(), unit);
        states.push(state.clone());
    }
    Tensor::stack(states, 0)
}

/// The recurrence as backend operations, flex only (the other backends take
/// [`unrolled`]).
#[backend_extension(Flex, Autodiff)]
pub trait FusedRecurrence: Backend {
    /// The states with `log σ` units.
    fn recurrence_log_sigmoid(
        xw: FloatTensor<Self>,
        u: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        h0: FloatTensor<Self>,
    ) -> FloatTensor<Self>;

    /// The states with ReLU units.
    fn recurrence_relu(
        xw: FloatTensor<Self>,
        u: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        h0: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

/// The backward passes of [`FusedRecurrence`], on the backend that runs them (the
/// autodiff wrapper calls them on its inner backend).
pub trait RecurrenceGrads: Backend {
    /// From the states of [`FusedRecurrence::recurrence_log_sigmoid`] and their gradient: the
    /// gradients of `x W`, `U`, `b` and `h_0`.
    fn recurrence_log_sigmoid_grads(
        states: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        u: FloatTensor<Self>,
        h0: FloatTensor<Self>,
    ) -> Grads<Self>;

    /// The same for [`FusedRecurrence::recurrence_relu`].
    fn recurrence_relu_grads(
        states: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        u: FloatTensor<Self>,
        h0: FloatTensor<Self>,
    ) -> Grads<Self>;
}

/// The gradients of `x W`, `U`, `b` and `h_0`.
pub type Grads<B> = (
    FloatTensor<B>,
    FloatTensor<B>,
    FloatTensor<B>,
    FloatTensor<B>,
);

mod autodiff {
    use burn::backend::autodiff::checkpoint::base::Checkpointer;
    use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
    use burn::backend::autodiff::grads::Gradients;
    use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Autodiff, Backend};

    use super::{FusedRecurrence, RecurrenceGrads};

    #[derive(Debug, Clone, Copy)]
    enum Unit {
        LogSigmoid,
        Relu,
    }

    #[derive(Debug)]
    struct Recurrence(Unit);

    impl<B: Backend + FusedRecurrence + RecurrenceGrads> Backward<B, 4> for Recurrence {
        /// The states, `U` and `h_0`.
        type State = (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>);

        fn backward(
            self,
            ops: Ops<Self::State, 4>,
            grads: &mut Gradients,
            _checkpointer: &mut Checkpointer,
        ) {
            let grad = grads.consume::<B>(&ops.node);
            let (states, u, h0) = ops.state;
            let (dxw, du, db, dh0) = match self.0 {
                Unit::LogSigmoid => B::recurrence_log_sigmoid_grads(states, grad, u, h0),
                Unit::Relu => B::recurrence_relu_grads(states, grad, u, h0),
            };
            let [xw, u, b, h0] = ops.parents;
            for (parent, g) in [(xw, dxw), (u, du), (b, db), (h0, dh0)] {
                if let Some(p) = parent {
                    grads.register::<B>(p.id, g);
                }
            }
        }
    }

    fn forward<B: Backend + FusedRecurrence + RecurrenceGrads, C: CheckpointStrategy>(
        [xw, u, b, h0]: [FloatTensor<Autodiff<B, C>>; 4],
        unit: Unit,
    ) -> FloatTensor<Autodiff<B, C>> {
        let apply = |xw, u, b, h0| match unit {
            Unit::LogSigmoid => B::recurrence_log_sigmoid(xw, u, b, h0),
            Unit::Relu => B::recurrence_relu(xw, u, b, h0),
        };
        match Recurrence(unit)
            .prepare::<C>([xw.node(), u.node(), b.node(), h0.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (u, h0) = (u.into_primitive(), h0.into_primitive());
                let states = apply(
                    xw.into_primitive(),
                    u.clone(),
                    b.into_primitive(),
                    h0.clone(),
                );
                prep.finish((states.clone(), u, h0), states)
            }
            OpsKind::UnTracked(prep) => prep.finish(apply(
                xw.into_primitive(),
                u.into_primitive(),
                b.into_primitive(),
                h0.into_primitive(),
            )),
        }
    }

    impl<B: Backend + FusedRecurrence + RecurrenceGrads, C: CheckpointStrategy> FusedRecurrence
        for Autodiff<B, C>
    {
        fn recurrence_log_sigmoid(
            xw: FloatTensor<Self>,
            u: FloatTensor<Self>,
            bias: FloatTensor<Self>,
            h0: FloatTensor<Self>,
        ) -> FloatTensor<Self> {
            forward::<B, C>([xw, u, bias, h0], Unit::LogSigmoid)
        }

        fn recurrence_relu(
            xw: FloatTensor<Self>,
            u: FloatTensor<Self>,
            bias: FloatTensor<Self>,
            h0: FloatTensor<Self>,
        ) -> FloatTensor<Self> {
            forward::<B, C>([xw, u, bias, h0], Unit::Relu)
        }
    }
}

// ---------------------------------------------------------------------------------
// Flex: the two loops.
// ---------------------------------------------------------------------------------

/// The element types the loops run in, with their units.
trait Scalar:
    burn::tensor::Element + bytemuck::Pod + num_traits::Float + std::iter::Sum + 'static
{
    fn log_sigmoid_in_place(s: &mut [Self]);
    fn relu_in_place(s: &mut [Self]);
    /// `g ← g a'(s)` from the output `y = a(s)`.
    fn log_sigmoid_grad_in_place(y: &[Self], g: &mut [Self]);
    fn relu_grad_in_place(y: &[Self], g: &mut [Self]);
    fn to_f64(self) -> f64;
    fn from_f64(v: f64) -> Self;
    /// Or-folds the bits, which vectorizes where a search for the first nonzero would not.
    fn zeros_in(row: &[Self]) -> Zeros;
}

/// [`Scalar::zeros_in`] from the or of a row's bits.
fn zeros_of_bits(any: u64, sign: u64) -> Zeros {
    if any == 0 {
        Zeros::Positive
    } else if any == sign {
        Zeros::Signed
    } else {
        Zeros::No
    }
}

impl Scalar for f32 {
    fn log_sigmoid_in_place(s: &mut [f32]) {
        units::simd::log_sigmoid_in_place(s)
    }
    fn relu_in_place(s: &mut [f32]) {
        units::simd::relu_in_place(s)
    }
    fn log_sigmoid_grad_in_place(y: &[f32], g: &mut [f32]) {
        units::simd::log_sigmoid_grad_in_place(y, g)
    }
    fn relu_grad_in_place(y: &[f32], g: &mut [f32]) {
        units::simd::relu_grad_in_place(y, g)
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn from_f64(v: f64) -> f32 {
        v as f32
    }
    fn zeros_in(row: &[f32]) -> Zeros {
        let any = row.iter().fold(0u32, |any, v| any | v.to_bits());
        zeros_of_bits(any as u64, 1 << 31)
    }
}

impl Scalar for f64 {
    fn log_sigmoid_in_place(s: &mut [f64]) {
        for v in s {
            *v = units::log_sigmoid_f64(*v);
        }
    }
    fn relu_in_place(s: &mut [f64]) {
        for v in s {
            *v = units::relu_f64(*v);
        }
    }
    fn log_sigmoid_grad_in_place(y: &[f64], g: &mut [f64]) {
        for (g, &y) in g.iter_mut().zip(y) {
            *g *= -y.exp_m1();
        }
    }
    fn relu_grad_in_place(y: &[f64], g: &mut [f64]) {
        for (g, &y) in g.iter_mut().zip(y) {
            *g = units::relu_grad_f64(y, *g);
        }
    }
    fn to_f64(self) -> f64 {
        self
    }
    fn from_f64(v: f64) -> f64 {
        v
    }
    fn zeros_in(row: &[f64]) -> Zeros {
        zeros_of_bits(row.iter().fold(0u64, |any, v| any | v.to_bits()), 1 << 63)
    }
}

#[derive(Clone, Copy)]
enum FlexUnit {
    LogSigmoid,
    Relu,
}

/// Runs `$body` with `$t` the element type of `$dtype` (f32 or f64).
macro_rules! by_dtype {
    ($dtype:expr, $t:ident => $body:expr) => {
        match $dtype {
            DType::F32 => {
                type $t = f32;
                $body
            }
            DType::F64 => {
                type $t = f64;
                $body
            }
            dtype => panic!("fused recurrence: unsupported dtype {dtype:?}"),
        }
    };
}

impl FusedRecurrence for Flex {
    fn recurrence_log_sigmoid(
        xw: FloatTensor<Self>,
        u: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        h0: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        by_dtype!(xw.dtype(), T => forward_loop::<T>(xw, &u, &bias, &h0, FlexUnit::LogSigmoid))
    }

    fn recurrence_relu(
        xw: FloatTensor<Self>,
        u: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        h0: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        by_dtype!(xw.dtype(), T => forward_loop::<T>(xw, &u, &bias, &h0, FlexUnit::Relu))
    }
}

impl RecurrenceGrads for Flex {
    fn recurrence_log_sigmoid_grads(
        states: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        u: FloatTensor<Self>,
        h0: FloatTensor<Self>,
    ) -> Grads<Self> {
        by_dtype!(states.dtype(), T => backward_loop::<T>(&states, grad, &u, &h0, FlexUnit::LogSigmoid))
    }

    fn recurrence_relu_grads(
        states: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        u: FloatTensor<Self>,
        h0: FloatTensor<Self>,
    ) -> Grads<Self> {
        by_dtype!(states.dtype(), T => backward_loop::<T>(&states, grad, &u, &h0, FlexUnit::Relu))
    }
}

/// The tensor's elements, contiguous.
fn values<T: Scalar>(t: &FlexTensor) -> std::borrow::Cow<'_, [T]> {
    match t.as_slice::<T>() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(
            t.to_contiguous()
                .as_slice::<T>()
                .expect("contiguous")
                .to_vec(),
        ),
    }
}

fn tensor<T: Scalar>(v: Vec<T>, shape: Shape) -> FlexTensor {
    FlexTensor::new(Bytes::from_elems(v), Layout::contiguous(shape), T::dtype())
}

/// `h_t = a(x_t W + b + h_{t-1} U)` for t = 1..T.
fn forward_loop<T: Scalar>(
    xw: FlexTensor,
    u: &FlexTensor,
    bias: &FlexTensor,
    h0: &FlexTensor,
    unit: FlexUnit,
) -> FlexTensor {
    let shape = xw.shape();
    assert_eq!(shape.num_dims(), 3, "the recurrence takes x W as [T, n, H]");
    let (t_len, n, h) = (shape[0], shape[1], shape[2]);
    let (u, b, h0) = (values::<T>(u), values::<T>(bias), values::<T>(h0));
    assert!(
        u.len() == h * h && b.len() == h && h0.len() == h,
        "shapes of U, b, h_0"
    );
    let step = n * h;
    // The states in place of x W (in its own buffer when no one else holds it).
    let mut states = super::units::owned_contiguous(xw);
    let out: &mut [T] = states.storage_mut::<T>();
    let initial: Vec<T> = (0..n).flat_map(|_| h0.iter().copied()).collect();
    for t in 0..t_len {
        // z = x_t W + b, then + h_{t-1} U, then the unit, all in step t's rows.
        let (done, rest) = out.split_at_mut(t * step);
        let current = &mut rest[..step];
        for row in current.chunks_exact_mut(h) {
            row.iter_mut().zip(b.iter()).for_each(|(v, b)| *v = *v + *b);
        }
        let previous = if t == 0 {
            &initial[..]
        } else {
            &done[(t - 1) * step..]
        };
        gemm::product_into(
            current,
            true,
            View::row_major(previous, n, h),
            View::row_major(&u, h, h),
        );
        match unit {
            FlexUnit::LogSigmoid => T::log_sigmoid_in_place(current),
            FlexUnit::Relu => T::relu_in_place(current),
        }
    }
    states
}

/// Backpropagation through time from the states `h_1..h_T` and their gradient.
fn backward_loop<T: Scalar>(
    states: &FlexTensor,
    grad: FlexTensor,
    u: &FlexTensor,
    h0: &FlexTensor,
    unit: FlexUnit,
) -> Grads<Flex> {
    let shape = states.shape();
    assert_eq!(grad.shape(), shape, "states and gradient shapes differ");
    let (t_len, n, h) = (shape[0], shape[1], shape[2]);
    let (s, u, h0) = (values::<T>(states), values::<T>(u), values::<T>(h0));
    let step = n * h;
    // dz_t in place of g_t (in its own buffer when no one else holds it).
    let mut dz_tensor = super::units::owned_contiguous(grad);
    let dz: &mut [T] = dz_tensor.storage_mut::<T>();
    let (carry, live) = through_time(dz, &s, &u, (t_len, n, h), unit);
    // Column sums in f64, in row order, over the rows that can be other than +0 (a sum
    // from +0 is never −0, so adding +0 leaves it as it is): the same bits whatever the
    // threads, and whatever rows are skipped.
    let column_sums = |rows: &[T], steps: std::ops::Range<usize>| -> Vec<f64> {
        let mut sums = vec![0f64; h];
        for t in steps {
            for (i, &live) in live.iter().enumerate() {
                if t < live {
                    sums.iter_mut()
                        .zip(&rows[(t * n + i) * h..][..h])
                        .for_each(|(a, v)| *a += Scalar::to_f64(*v));
                }
            }
        }
        sums
    };
    let to_t =
        |sums: Vec<f64>| -> Vec<T> { sums.into_iter().map(<T as Scalar>::from_f64).collect() };
    let db = to_t(column_sums(dz, 0..t_len));
    let dh0 = to_t(carry.chunks_exact(h).fold(vec![0f64; h], |mut sums, row| {
        sums.iter_mut()
            .zip(row)
            .for_each(|(a, v)| *a += Scalar::to_f64(*v));
        sums
    }));
    // dU = Σ_t h_{t-1}ᵀ dz_t: h_0 against dz_1's column sums, then one product over
    // the other steps.
    let first = column_sums(dz, 0..1.min(t_len));
    let mut du: Vec<T> = h0
        .iter()
        .flat_map(|&a| {
            first
                .iter()
                .map(move |&g| <T as Scalar>::from_f64(Scalar::to_f64(a) * g))
        })
        .collect();
    if t_len > 1 {
        let rows = (t_len - 1) * n;
        let (s, dz) = (&s[..rows * h], &dz[step..]);
        // Row r of these is step r / n + 2's, sample r % n's.
        let live_row = |r: usize| r / n + 1 < live[r % n];
        if !recurrent_weight_gradient::live_rows(&mut du, s, dz, h, rows, &live_row) {
            gemm::product_into(
                &mut du,
                true,
                View::transposed(s, h, rows),
                View::row_major(dz, rows, h),
            );
        }
    }
    (
        dz_tensor,
        tensor(du, Shape::new([h, h])),
        tensor(db, Shape::new([h])),
        tensor(dh0, Shape::new([h])),
    )
}

/// Backpropagates through time in place of `dz` (`g_t` in, `dz_t` out, `[T, n, H]`),
/// from the last step back: `dz_t = (g_t + dz_{t+1} Uᵀ) a'(y_t)`. Returns `dz_1 Uᵀ`
/// (`[n, H]`, each sample's gradient of `h_0`) and each sample's live steps: its rows
/// `(t, i)` with `t ≥ live[i]` are +0.
///
/// A sample is dead from the step on which its gradient `g` is zero at this step and at
/// every later one, as where the importance weights underflowed (80–90% of the rows in a
/// training). The dense loop would write its rows as +0: the carried `+0 Uᵀ` is +0 (gemm
/// sums from +0), `±0 + +0 = +0` and `+0 a'(y) = +0`. So they are written +0 and take no
/// part in the step: its product runs on the live samples' rows packed together (at
/// least enough rows for gemm's general kernel, the rest zeros), and each live row gets
/// the bits it would get among all `n`. A NaN output would have made a dead row NaN,
/// where here it stays +0: such a Φ is NaN all the same.
fn through_time<T: Scalar>(
    dz: &mut [T],
    s: &[T],
    u: &[T],
    (t_len, n, h): (usize, usize, usize),
    unit: FlexUnit,
) -> (Vec<T>, Vec<usize>) {
    let step = n * h;
    let unit_grad = |y: &[T], g: &mut [T]| match unit {
        FlexUnit::LogSigmoid => T::log_sigmoid_grad_in_place(y, g),
        FlexUnit::Relu => T::relu_grad_in_place(y, g),
    };
    let min_rows = (gemm::SMALL_PRODUCT / h.max(1) + 1).max(2);
    let skips = h > 2 && h <= 512 && n > min_rows;
    // The live samples in the order they came alive, their carried gradient packed in
    // that order; once all are, the carry in sample order and the dense step.
    let mut order: Vec<usize> = Vec::with_capacity(n);
    let mut live = vec![if skips { 0 } else { t_len }; n];
    let mut dense = !skips;
    let mut carry = vec![T::zero(); if dense { step } else { 0 }];
    let mut packed: Vec<T> = Vec::new();
    for t in (0..t_len).rev() {
        let dz_t = &mut dz[t * step..(t + 1) * step];
        let y = &s[t * step..(t + 1) * step];
        if !dense {
            for i in 0..n {
                if live[i] > 0 {
                    continue;
                }
                let row = &mut dz_t[i * h..(i + 1) * h];
                match T::zeros_in(row) {
                    Zeros::Positive => {}
                    Zeros::Signed => row.fill(T::zero()),
                    Zeros::No => {
                        live[i] = t + 1;
                        order.push(i);
                        carry.extend(std::iter::repeat_n(T::zero(), h));
                    }
                }
            }
            if order.len() == n {
                carry = in_sample_order(&carry, &order, n, h);
                dense = true;
            }
        }
        if dense {
            dz_t.iter_mut().zip(&carry).for_each(|(g, c)| *g = *g + *c);
            unit_grad(y, dz_t);
            // dh_{t-1} = dz_t Uᵀ.
            gemm::product_into(
                &mut carry,
                false,
                View::row_major(dz_t, n, h),
                View::transposed(u, h, h),
            );
        } else if !order.is_empty() {
            let rows = order.len().max(min_rows);
            packed.resize(rows * h, T::zero());
            for (k, &i) in order.iter().enumerate() {
                let row = &mut dz_t[i * h..(i + 1) * h];
                row.iter_mut()
                    .zip(&carry[k * h..(k + 1) * h])
                    .for_each(|(g, c)| *g = *g + *c);
                unit_grad(&y[i * h..(i + 1) * h], row);
                packed[k * h..(k + 1) * h].copy_from_slice(row);
            }
            carry.resize(rows * h, T::zero());
            gemm::product_into(
                &mut carry,
                false,
                View::row_major(&packed, rows, h),
                View::transposed(u, h, h),
            );
            carry.truncate(order.len() * h);
        }
    }
    if !dense {
        carry = in_sample_order(&carry, &order, n, h);
    }
    (carry, live)
}

/// `[n, H]` rows in sample order from `packed`, whose row k is sample `order[k]`'s; the
/// samples not in `order` get +0.
fn in_sample_order<T: Scalar>(packed: &[T], order: &[usize], n: usize, h: usize) -> Vec<T> {
    let mut rows = vec![T::zero(); n * h];
    for (k, &i) in order.iter().enumerate() {
        rows[i * h..(i + 1) * h].copy_from_slice(&packed[k * h..(k + 1) * h]);
    }
    rows
}

/// What zeros a row holds.
enum Zeros {
    /// Only +0.
    Positive,
    /// Only zeros, some −0.
    Signed,
    /// An element other than ±0 (NaN included).
    No,
}

#[cfg(test)]
mod tests {
    use burn::tensor::{DType, Device, Tensor, TensorData};

    use super::{recurrent_states, unrolled};
    use crate::policy::Activation;
    use crate::policy::tests::noise;

    const T: usize = 40;
    const N: usize = 7;
    const F: usize = 4;
    const H: usize = 5;

    /// The shapes of x, W, U, b and h_0, and the scales of their entries.
    const SHAPES: [(&[usize], f64); 5] = [
        (&[T, N, F], 1.0),
        (&[F, H], 1.0),
        (&[H, H], 0.6),
        (&[H], 0.5),
        (&[H], 1.0),
    ];

    fn inputs() -> Vec<Vec<f64>> {
        SHAPES
            .iter()
            .enumerate()
            .map(|(i, (shape, scale))| {
                let len: usize = shape.iter().product();
                (0..len).map(|k| scale * noise(i * 7919 + k)).collect()
            })
            .collect()
    }

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
        t.into_data().convert::<f64>().try_to_vec::<f64>().unwrap()
    }

    type Layer = fn(Tensor<3>, Tensor<2>, Tensor<2>, Tensor<1>, Tensor<1>, Activation) -> Tensor<3>;

    /// `Σ g ⊙ states` for `layer` at `v` (x, W, U, b, h_0): its value, the states and
    /// the gradients of the five inputs.
    fn pulled_back(
        layer: Layer,
        unit: Activation,
        v: &[Vec<f64>],
        dtype: DType,
    ) -> (f64, Vec<Vec<f64>>) {
        let device = Device::flex().autodiff();
        let make = |i: usize| TensorData::new(v[i].clone(), SHAPES[i].0.to_vec());
        let x = Tensor::<3>::from_data(make(0), (&device, dtype)).require_grad();
        let w = Tensor::<2>::from_data(make(1), (&device, dtype)).require_grad();
        let u = Tensor::<2>::from_data(make(2), (&device, dtype)).require_grad();
        let b = Tensor::<1>::from_data(make(3), (&device, dtype)).require_grad();
        let h0 = Tensor::<1>::from_data(make(4), (&device, dtype)).require_grad();
        let g: Vec<f64> = (0..T * N * H).map(|k| noise(99_991 + k)).collect();
        let g = Tensor::<3>::from_data(TensorData::new(g, [T, N, H]), (&device, dtype));
        let states = layer(x.clone(), w.clone(), u.clone(), b.clone(), h0.clone(), unit);
        let total = (states.clone() * g).sum();
        let value = total.clone().into_scalar::<f64>();
        let grads = total.backward();
        (
            value,
            vec![
                values(states),
                values(x.grad(&grads).unwrap()),
                values(w.grad(&grads).unwrap()),
                values(u.grad(&grads).unwrap()),
                values(b.grad(&grads).unwrap()),
                values(h0.grad(&grads).unwrap()),
            ],
        )
    }

    fn assert_close(a: &[Vec<f64>], b: &[Vec<f64>], rel: f64) {
        let names = ["states", "∂/∂x", "∂/∂W", "∂/∂U", "∂/∂b", "∂/∂h_0"];
        for ((x, y), name) in a.iter().zip(b).zip(names) {
            let scale = y.iter().map(|v| v.abs()).fold(0.0, f64::max).max(1e-12);
            for (k, (p, q)) in x.iter().zip(y).enumerate() {
                assert!((p - q).abs() <= rel * scale, "{name}[{k}]: {p} vs {q}");
            }
        }
    }

    #[test]
    fn the_fused_recurrence_equals_the_unrolled_one() {
        let v = inputs();
        for unit in [Activation::Softplus, Activation::Relu] {
            for (dtype, rel) in [(DType::F64, 1e-12), (DType::F32, 1e-5)] {
                let fused = pulled_back(recurrent_states, unit, &v, dtype).1;
                let reference = pulled_back(unrolled, unit, &v, dtype).1;
                assert_close(&fused, &reference, rel);
            }
        }
    }

    #[test]
    fn the_fused_states_are_the_recurrences_definition() {
        // h_t = a(x_t W + h_{t−1} U + b) from h_0, written out in f64 loops: softplus
        // units as log σ(z) = −ln(1 + e^(−z)), ReLU as max(0, z).
        let v = inputs();
        let (x, w, u, b, h0) = (&v[0], &v[1], &v[2], &v[3], &v[4]);
        for unit in [Activation::Softplus, Activation::Relu] {
            let fused = pulled_back(recurrent_states, unit, &v, DType::F64).1[0].clone();
            let a = |z: f64| match unit {
                Activation::Softplus => -(-z).exp().ln_1p(),
                Activation::Relu => z.max(0.0),
            };
            let mut h: Vec<Vec<f64>> = vec![h0.clone(); N];
            for t in 0..T {
                for (i, hi) in h.iter_mut().enumerate() {
                    let next: Vec<f64> = (0..H)
                        .map(|j| {
                            let xw: f64 =
                                (0..F).map(|f| x[(t * N + i) * F + f] * w[f * H + j]).sum();
                            let hu: f64 = (0..H).map(|l| hi[l] * u[l * H + j]).sum();
                            a(xw + hu + b[j])
                        })
                        .collect();
                    for (j, want) in next.iter().enumerate() {
                        let got = fused[(t * N + i) * H + j];
                        assert!(
                            (got - want).abs() <= 1e-12 * (1.0 + want.abs()),
                            "{unit:?} h[{t}][{i}][{j}]: {got} vs {want}"
                        );
                    }
                    *hi = next;
                }
            }
        }
    }

    #[test]
    fn the_fused_gradient_matches_central_differences_in_f64() {
        let (unit, eps) = (Activation::Softplus, 1e-6);
        let mut v = inputs();
        let grads = pulled_back(recurrent_states, unit, &v, DType::F64).1;
        // Every entry of W, U, b and h_0, and some of x.
        for which in 0..5 {
            let len = v[which].len();
            let picks: Vec<usize> = if which == 0 {
                vec![0, 3, 17, len - 1]
            } else {
                (0..len).collect()
            };
            for k in picks {
                let base = v[which][k];
                v[which][k] = base + eps;
                let up = pulled_back(recurrent_states, unit, &v, DType::F64).0;
                v[which][k] = base - eps;
                let down = pulled_back(recurrent_states, unit, &v, DType::F64).0;
                v[which][k] = base;
                let numeric = (up - down) / (2.0 * eps);
                let analytic = grads[which + 1][k];
                assert!(
                    (numeric - analytic).abs() <= 1e-6 * (1.0 + analytic.abs()),
                    "input {which}[{k}]: {analytic} vs central differences {numeric}"
                );
            }
        }
    }

    /// The loop as first written, every row of every step computed: the reference for
    /// the one that skips dead samples.
    fn dense_backward_loop<T: super::Scalar>(
        s: &[T],
        mut dz: Vec<T>,
        u: &[T],
        h0: &[T],
        (t_len, n, h): (usize, usize, usize),
        unit: super::FlexUnit,
    ) -> [Vec<T>; 4] {
        use super::{FlexUnit, Scalar};
        use crate::policy::kernels::gemm::{self, View};
        let step = n * h;
        let mut carry = vec![T::zero(); step];
        for t in (0..t_len).rev() {
            let dz_t = &mut dz[t * step..(t + 1) * step];
            dz_t.iter_mut().zip(&carry).for_each(|(g, c)| *g = *g + *c);
            let y = &s[t * step..(t + 1) * step];
            match unit {
                FlexUnit::LogSigmoid => T::log_sigmoid_grad_in_place(y, dz_t),
                FlexUnit::Relu => T::relu_grad_in_place(y, dz_t),
            }
            gemm::product_into(
                &mut carry,
                false,
                View::row_major(dz_t, n, h),
                View::transposed(u, h, h),
            );
        }
        let column_sums = |rows: &[T]| -> Vec<f64> {
            let mut sums = vec![0f64; h];
            for row in rows.chunks_exact(h) {
                sums.iter_mut()
                    .zip(row)
                    .for_each(|(a, v)| *a += Scalar::to_f64(*v));
            }
            sums
        };
        let to_t = |v: Vec<f64>| -> Vec<T> { v.into_iter().map(<T as Scalar>::from_f64).collect() };
        let (db, dh0) = (to_t(column_sums(&dz)), to_t(column_sums(&carry)));
        let first = column_sums(&dz[..step]);
        let mut du: Vec<T> = h0
            .iter()
            .flat_map(|&a| {
                first
                    .iter()
                    .map(move |&g| <T as Scalar>::from_f64(Scalar::to_f64(a) * Scalar::to_f64(g)))
            })
            .collect();
        let rows = (t_len - 1) * n;
        gemm::product_into(
            &mut du,
            true,
            View::transposed(&s[..rows * h], h, rows),
            View::row_major(&dz[step..], rows, h),
        );
        [dz, du, db, dh0]
    }

    /// Forward states of random inputs, and a gradient whose samples die (go to ±0 for
    /// good) at random steps, some at once, some never, with zero rows among live ones;
    /// through the skipping loop and the dense one, in f32 and f64, for both units.
    #[test]
    fn the_skipping_loop_is_the_dense_loop_bit_for_bit() {
        fn check<T: super::Scalar>(shape: (usize, usize, usize), all_live: bool) {
            use super::{FlexUnit, forward_loop, tensor, through_time, values};
            use crate::policy::kernels::{gemm, recurrent_weight_gradient};
            use burn::tensor::Shape;
            let (t_len, n, h) = shape;
            let len = t_len * n * h;
            let v = |k: usize, scale: f64| T::from_f64(scale * noise(k));
            let xw: Vec<T> = (0..len).map(|k| v(k, 2.0)).collect();
            let u: Vec<T> = (0..h * h)
                .map(|k| v(k + 7_000_001, 1.5 / (h as f64).sqrt()))
                .collect();
            let (b, h0): (Vec<T>, Vec<T>) = (
                (0..h).map(|k| v(k + 5_000_011, 0.5)).collect(),
                (0..h).map(|k| v(k + 3_000_017, 1.0)).collect(),
            );
            // Sample i dies at step `death(i)`: never, at once, or anywhere between.
            let death = |i: usize| match i % 9 {
                0 => t_len,
                4 if !all_live => 0,
                _ => ((noise(i + 11) * 0.5 + 0.5) * t_len as f64) as usize,
            };
            let g: Vec<T> = (0..len)
                .map(|k| {
                    let (t, i) = (k / (n * h), (k / h) % n);
                    match () {
                        _ if t >= death(i) || (t + i) % 13 == 0 => {
                            if k % 3 == 0 {
                                -T::zero()
                            } else {
                                T::zero()
                            }
                        }
                        _ => v(k + 1_000_003, 1.0),
                    }
                })
                .collect();
            for unit in [FlexUnit::LogSigmoid, FlexUnit::Relu] {
                let (t3, t1, t2) = (
                    |v: &[T]| tensor(v.to_vec(), Shape::new([t_len, n, h])),
                    |v: &[T]| tensor(v.to_vec(), Shape::new([h])),
                    |v: &[T]| tensor(v.to_vec(), Shape::new([h, h])),
                );
                let states = forward_loop::<T>(t3(&xw), &t2(&u), &t1(&b), &t1(&h0), unit);
                let s = values::<T>(&states).to_vec();
                let want = dense_backward_loop(&s, g.clone(), &u, &h0, shape, unit);
                let (dz, du, db, dh0) =
                    super::backward_loop::<T>(&states, t3(&g), &t2(&u), &t1(&h0), unit);
                let got = [dz, du, db, dh0].map(|t| values::<T>(&t).to_vec());
                for (name, (got, want)) in
                    ["dz", "dU", "db", "dh_0"].iter().zip(got.iter().zip(&want))
                {
                    let bits = |v: &[T]| {
                        v.iter()
                            .map(|x| Scalar::to_f64(*x).to_bits())
                            .collect::<Vec<_>>()
                    };
                    assert!(
                        bits(got) == bits(want),
                        "{name} differs for {shape:?}, all live {all_live}"
                    );
                }
                // Which loop ran: dead samples skipped where there are enough rows.
                let (_, live) = through_time(&mut g.clone(), &s, &u, shape, unit);
                let skipped = live.iter().any(|&l| l < t_len);
                assert_eq!(
                    skipped,
                    n > (gemm::SMALL_PRODUCT / h + 1).max(2),
                    "{shape:?}"
                );
                // …and the weight gradient its own blocks, where gemm's order is known.
                let fma = crate::policy::simd::path().has_avx2_fma();
                let mut du = vec![T::zero(); h * h];
                let took =
                    recurrent_weight_gradient::live_rows::<T>(&mut du, &s, &g, h, n, &|_| true);
                let known = h * h > gemm::SMALL_PRODUCT && h <= gemm::SMALL_SIDE;
                assert_eq!(took, fma && known, "{shape:?}");
            }
        }
        use super::Scalar;
        for (shape, all_live) in [
            ((50, 90, 20), false),
            ((50, 90, 20), true),
            ((30, 40, 20), false),
            ((20, 300, 50), false),
            ((12, 7, 5), false),
        ] {
            check::<f32>(shape, all_live);
            check::<f64>(shape, all_live);
        }
    }
}
