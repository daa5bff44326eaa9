//! The layers' matrix products `x W`, as one Burn operation that allocates its result
//! once.
//!
//! burn-flex 0.22.1 creates every matmul result with `FlexTensor::empty`, which fills a
//! `Vec<u8>` with zeros and then copies it into a 16-byte-aligned buffer (the byte
//! vector reports alignment 1, so `Bytes::from_bytes_vec` always realigns): a fill, a
//! copy and a page-faulting second buffer for every product, about a fifth of Φ's time
//! (`perf` on `bench gps`). Here, on flex, gemm writes straight into an uninitialized
//! `Vec<T>`, forward and backward (`dx = g Wᵀ`, `dW = xᵀ g`, transposes as strides,
//! only for the inputs that need a gradient). On the other backends (ndarray, wgpu)
//! the same function is Burn's `matmul`.

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, DispatchDevice, Flex, backend_extension};
use burn::tensor::{Bytes, DType, Shape, Tensor};
use burn_flex::{FlexTensor, Layout};

/// `x W` for `x` `[m, k]` and `W` `[k, n]`, on any backend.
pub fn matmul(x: Tensor<2>, w: Tensor<2>) -> Tensor<2> {
    if matches!(x.device().inner().as_dispatch(), DispatchDevice::Flex(_)) {
        Tensor::from_dispatch(<Dispatch as LayerMatmul>::layer_matmul(
            x.into_dispatch(),
            w.into_dispatch(),
        ))
    } else {
        x.matmul(w)
    }
}

/// The product as a backend operation; the default body is the backend's own matmul,
/// flex overrides it.
#[backend_extension(Flex, Autodiff)]
pub trait LayerMatmul: Backend {
    /// `lhs rhs` for 2-D operands, either possibly a strided view (a transpose).
    fn layer_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::float_matmul(lhs, rhs)
    }
}

mod autodiff {
    use burn::backend::autodiff::checkpoint::base::Checkpointer;
    use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
    use burn::backend::autodiff::grads::Gradients;
    use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Autodiff, Backend};

    use super::LayerMatmul;

    #[derive(Debug)]
    struct Product;

    impl<B: Backend + LayerMatmul> Backward<B, 2> for Product {
        /// `x` when `W` needs a gradient, `W` when `x` does.
        type State = (Option<FloatTensor<B>>, Option<FloatTensor<B>>);

        fn backward(
            self,
            ops: Ops<Self::State, 2>,
            grads: &mut Gradients,
            _checkpointer: &mut Checkpointer,
        ) {
            let grad = grads.consume::<B>(&ops.node);
            let (x, w) = ops.state;
            let [x_node, w_node] = ops.parents;
            if let (Some(node), Some(w)) = (x_node, w) {
                let dx = B::layer_matmul(grad.clone(), B::float_transpose(w));
                grads.register::<B>(node.id, dx);
            }
            if let (Some(node), Some(x)) = (w_node, x) {
                let dw = B::layer_matmul(B::float_transpose(x), grad);
                grads.register::<B>(node.id, dw);
            }
        }
    }

    impl<B: Backend + LayerMatmul, C: CheckpointStrategy> LayerMatmul for Autodiff<B, C> {
        fn layer_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self> {
            let (lhs_tracked, rhs_tracked) = (lhs.is_tracked(), rhs.is_tracked());
            match Product
                .prepare::<C>([lhs.node(), rhs.node()])
                .compute_bound()
                .stateful()
            {
                OpsKind::Tracked(prep) => {
                    let (x, w) = (lhs.into_primitive(), rhs.into_primitive());
                    let state = (
                        rhs_tracked.then(|| x.clone()),
                        lhs_tracked.then(|| w.clone()),
                    );
                    prep.finish(state, B::layer_matmul(x, w))
                }
                OpsKind::UnTracked(prep) => {
                    prep.finish(B::layer_matmul(lhs.into_primitive(), rhs.into_primitive()))
                }
            }
        }
    }
}

/// Products with more multiply-adds than this use gemm's threads (burn-flex's threshold).
const PARALLEL_THRESHOLD: usize = 192 * 192 * 192;

impl LayerMatmul for Flex {
    fn layer_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self> {
        assert_eq!(lhs.dtype(), rhs.dtype(), "matmul: dtype mismatch");
        match lhs.dtype() {
            DType::F32 => product::<f32>(&lhs, &rhs),
            DType::F64 => product::<f64>(&lhs, &rhs),
            dtype => panic!("layer matmul: unsupported dtype {dtype:?}"),
        }
    }
}

/// `lhs rhs` into a fresh contiguous buffer, written once by gemm.
fn product<T>(lhs: &FlexTensor, rhs: &FlexTensor) -> FlexTensor
where
    T: burn::tensor::Element + bytemuck::Pod + num_traits::Zero + num_traits::One + 'static,
{
    let (m, k, lhs_rs, lhs_cs) = lhs
        .layout()
        .as_2d_strides()
        .expect("layer matmul takes 2-D operands");
    let (k_rhs, n, rhs_rs, rhs_cs) = rhs
        .layout()
        .as_2d_strides()
        .expect("layer matmul takes 2-D operands");
    assert_eq!(k, k_rhs, "matmul: inner dimensions differ ({k} vs {k_rhs})");
    let lhs_data: &[T] = lhs.storage();
    let rhs_data: &[T] = rhs.storage();
    let mut out: Vec<T> = Vec::with_capacity(m * n);
    let parallelism = if m.saturating_mul(n).saturating_mul(k) >= PARALLEL_THRESHOLD {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    if k == 0 {
        out.resize(m * n, T::zero());
    } else if m * n > 0 {
        // SAFETY: the operands' layouts describe valid strided views of their storage
        // (flex keeps them in bounds); `out` has room for m × n elements, which gemm
        // writes (read_dst = false: it never reads them) before `set_len`.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                out.as_mut_ptr(),
                1,
                n as isize,
                false,
                lhs_data.as_ptr().add(lhs.layout().start_offset()),
                lhs_cs,
                lhs_rs,
                rhs_data.as_ptr().add(rhs.layout().start_offset()),
                rhs_cs,
                rhs_rs,
                T::zero(),
                T::one(),
                false,
                false,
                false,
                parallelism,
            );
            out.set_len(m * n);
        }
    }
    FlexTensor::new(
        Bytes::from_elems(out),
        Layout::contiguous(Shape::new([m, n])),
        lhs.dtype(),
    )
}

#[cfg(test)]
mod tests {
    use burn::tensor::{DType, Device, Tensor, TensorData};

    use super::matmul;

    /// A deterministic `[rows, cols]` matrix with entries of both signs.
    fn matrix(rows: usize, cols: usize, seed: u64, dtype: DType, device: &Device) -> Tensor<2> {
        let v: Vec<f64> = (0..rows * cols)
            .map(|i| (((i as u64 * 2_654_435_761 + seed * 97) % 1000) as f64 / 500.0) - 1.0)
            .collect();
        Tensor::<2>::from_data(TensorData::new(v, [rows, cols]), (device, dtype))
    }

    fn values(t: Tensor<2>) -> Vec<f64> {
        t.into_data().convert::<f64>().try_to_vec::<f64>().unwrap()
    }

    /// The product by the definition, in f64.
    fn by_definition(a: &[f64], b: &[f64], m: usize, k: usize, n: usize) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|l| a[i * k + l] * b[l * n + j]).sum();
            }
        }
        c
    }

    #[test]
    fn the_product_and_its_gradients_equal_the_definition_in_f64() {
        // A layer's shape; one at which gemm splits the work over threads (≥ 192³);
        // and an empty inner dimension, whose product is zero.
        for (m, k, n) in [(300, 17, 9), (256, 256, 256), (5, 0, 4)] {
            product_and_gradients_by_definition(m, k, n);
        }
    }

    fn product_and_gradients_by_definition(m: usize, k: usize, n: usize) {
        let device = Device::flex().autodiff();
        let x = matrix(m, k, 1, DType::F64, &device).require_grad();
        let w = matrix(k, n, 2, DType::F64, &device).require_grad();
        let g = matrix(m, n, 3, DType::F64, &device);
        let (xv, wv, gv) = (values(x.clone()), values(w.clone()), values(g.clone()));
        let y = matmul(x.clone(), w.clone());
        let grads = (y.clone() * g).sum().backward();
        let close = |a: &[f64], b: &[f64], what: &str| {
            assert_eq!(a.len(), b.len(), "{what}: length");
            for (i, (p, q)) in a.iter().zip(b).enumerate() {
                assert!(
                    (p - q).abs() <= 1e-12 * (1.0 + q.abs()),
                    "{what}[{i}]: {p} vs {q}"
                );
            }
        };
        close(&values(y), &by_definition(&xv, &wv, m, k, n), "x W");
        // dx = g Wᵀ, dW = xᵀ g, by the definition on explicit transposes.
        let transpose = |a: &[f64], r: usize, c: usize| -> Vec<f64> {
            (0..c * r).map(|i| a[(i % r) * c + i / r]).collect()
        };
        let dx = values(x.grad(&grads).unwrap());
        let dw = values(w.grad(&grads).unwrap());
        close(
            &dx,
            &by_definition(&gv, &transpose(&wv, k, n), m, n, k),
            "dx",
        );
        close(
            &dw,
            &by_definition(&transpose(&xv, m, k), &gv, k, m, n),
            "dW",
        );
    }

    #[test]
    fn the_product_equals_burns_matmul_in_f32_on_strided_operands() {
        let device = Device::flex();
        let a = matrix(40, 700, 4, DType::F32, &device);
        let b = matrix(40, 13, 5, DType::F32, &device);
        // aᵀ b with aᵀ a strided view, as the weight gradient uses it.
        let ours = values(matmul(a.clone().transpose(), b.clone()));
        let burns = values(a.transpose().matmul(b));
        for (i, (p, q)) in ours.iter().zip(&burns).enumerate() {
            assert!((p - q).abs() <= 1e-5 * (1.0 + q.abs()), "[{i}]: {p} vs {q}");
        }
    }
}
