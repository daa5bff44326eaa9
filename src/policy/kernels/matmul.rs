//! The layers' matrix products `x W`, as one Burn operation that allocates its result
//! once.
//!
//! burn-flex 0.22.1 creates every matmul result with `FlexTensor::empty`, which fills a
//! `Vec<u8>` with zeros and then copies it into a 16-byte-aligned buffer (the byte
//! vector reports alignment 1, so `Bytes::from_bytes_vec` always realigns): a fill, a
//! copy and a page-faulting second buffer for every product, about a fifth of Φ's time
//! (`perf` on `bench gps`). Here, on flex, gemm writes straight into an uninitialized
//! `Vec<T>`, forward and backward (`dx = g Wᵀ`, `dW = xᵀ g`, transposes as strides,
//! only for the inputs that need a gradient), except the weight gradients over many rows,
//! which `weight_gradient` (below) computes without gemm's packing. On the other backends
//! (ndarray, wgpu) the same function is Burn's `matmul`.
//!
//! The backward products skip the incoming gradient's rows that are exactly zero
//! (`zero_rows`, below). In Φ those are most rows: a time step whose importance weight
//! and every later one underflowed to zero gets no gradient at all (the share is measured
//! in `experiments/bench/README.md`, "zero rows"). A zero row adds exactly nothing to
//! `xᵀ g`'s chains and gives a zero row of `g Wᵀ`, so skipping it changes no bit.

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, DispatchDevice, Flex, backend_extension};
use burn::tensor::{Bytes, DType, Shape, Tensor};
use burn_flex::{FlexTensor, Layout};

use super::gemm::{self, View};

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

    /// A product of the backward pass, `g Wᵀ` or `xᵀ g` with `g` the incoming gradient:
    /// the same values as [`Self::layer_matmul`], which flex finds without `g`'s zero
    /// rows.
    fn gradient_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::layer_matmul(lhs, rhs)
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
                let dx = B::gradient_matmul(grad.clone(), B::float_transpose(w));
                grads.register::<B>(node.id, dx);
            }
            if let (Some(node), Some(x)) = (w_node, x) {
                let dw = B::gradient_matmul(B::float_transpose(x), grad);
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

impl LayerMatmul for Flex {
    fn layer_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self> {
        assert_eq!(lhs.dtype(), rhs.dtype(), "matmul: dtype mismatch");
        match lhs.dtype() {
            DType::F32 => product::<f32>(&lhs, &rhs),
            DType::F64 => product::<f64>(&lhs, &rhs),
            dtype => panic!("layer matmul: unsupported dtype {dtype:?}"),
        }
    }

    fn gradient_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self> {
        zero_rows::weight_gradient(&lhs, &rhs)
            .or_else(|| zero_rows::data_gradient(&lhs, &rhs))
            .unwrap_or_else(|| Self::layer_matmul(lhs, rhs))
    }
}

/// `lhs rhs` into a fresh contiguous buffer, written once by gemm.
fn product<T>(lhs: &FlexTensor, rhs: &FlexTensor) -> FlexTensor
where
    T: burn::tensor::Element + bytemuck::Pod + num_traits::Zero + num_traits::One + 'static,
{
    if let Some(WeightGradient { x, g, k, m, n }) = WeightGradient::of(lhs, rhs)
        && let Some(dw) = weight_gradient::x_transposed_g(x, g, k, m, n)
    {
        return contiguous_f32(dw, m, n);
    }
    let (m, k, lhs_rs, lhs_cs) = lhs
        .layout()
        .as_2d_strides()
        .expect("layer matmul takes 2-D operands");
    let (k_rhs, n, rhs_rs, rhs_cs) = rhs
        .layout()
        .as_2d_strides()
        .expect("layer matmul takes 2-D operands");
    assert_eq!(k, k_rhs, "matmul: inner dimensions differ ({k} vs {k_rhs})");
    let mut out: Vec<T> = Vec::with_capacity(m * n);
    gemm::product_into_uninit(
        &mut out,
        View::of(lhs, (m, k), (lhs_rs, lhs_cs)),
        View::of(rhs, (k, n), (rhs_rs, rhs_cs)),
    );
    FlexTensor::new(
        Bytes::from_elems(out),
        Layout::contiguous(Shape::new([m, n])),
        lhs.dtype(),
    )
}

/// A weight gradient `xᵀ g` that [`weight_gradient`] computes: `x` `[k, m]` and `g`
/// `[k, n]`, both f32 and row-major, `k` the rows.
struct WeightGradient<'a> {
    x: &'a [f32],
    g: &'a [f32],
    k: usize,
    m: usize,
    n: usize,
}

impl<'a> WeightGradient<'a> {
    fn of(lhs: &'a FlexTensor, rhs: &'a FlexTensor) -> Option<Self> {
        let (m, k, lhs_rs, lhs_cs) = lhs.layout().as_2d_strides()?;
        let (_, n, rhs_rs, rhs_cs) = rhs.layout().as_2d_strides()?;
        let shaped = lhs_rs == 1
            && lhs_cs == m as isize
            && rhs_cs == 1
            && rhs_rs == n as isize
            && k >= WEIGHT_GRADIENT_MIN_ROWS
            && m.max(n) <= WEIGHT_GRADIENT_MAX_SIDE;
        if !shaped || lhs.dtype() != DType::F32 || rhs.dtype() != DType::F32 {
            return None;
        }
        let x = &lhs.storage::<f32>()[lhs.layout().start_offset()..][..k * m];
        let g = &rhs.storage::<f32>()[rhs.layout().start_offset()..][..k * n];
        Some(Self { x, g, k, m, n })
    }
}

fn contiguous_f32(values: Vec<f32>, rows: usize, cols: usize) -> FlexTensor {
    FlexTensor::new(
        Bytes::from_elems(values),
        Layout::contiguous(Shape::new([rows, cols])),
        DType::F32,
    )
}

/// The backward products without the incoming gradient's zero rows, in f32: the same
/// bits as the products over every row.
///
/// - `xᵀ g`: each element is one FMA chain over the rows, from +0, so a row whose `g`
///   is zero adds an exact ±0 and leaves the chain as it was (a chain from +0 never
///   holds −0). Its rows are gathered without those and go to the same kernel.
/// - `g Wᵀ`: gemm computes each element of a row alone, one FMA chain over `k` from +0
///   (its general kernel; `k` is a layer's width, within one of gemm's depth blocks), so
///   a zero row of `g` gives a row of +0 and the others their own bits, whatever rows
///   surround them. The kept rows go to gemm packed, and the zero rows are written as
///   +0. Fewer than [`MIN_KEPT_ROWS`] kept rows would reach gemm's small-size paths,
///   which sum in another order: those products run whole.
///
/// Both hold only while no operand holds an infinity or NaN (`0 · ∞` is NaN); a NaN
/// in `g` makes its row one that is kept.
pub(crate) mod zero_rows {
    use burn_flex::FlexTensor;

    /// Fewer zero rows than one in this many are not worth the gathering.
    const MIN_ZERO_SHARE: usize = 8;
    /// The fewest kept rows the data gradient sends to gemm.
    pub(super) const MIN_KEPT_ROWS: usize = 64;

    /// `xᵀ g` over the rows where `g` is not zero, if enough of them are.
    pub(super) fn weight_gradient(lhs: &FlexTensor, rhs: &FlexTensor) -> Option<FlexTensor> {
        let super::WeightGradient { x, g, k, m, n } = super::WeightGradient::of(lhs, rhs)?;
        let kept = kept_rows(g, k, n)?;
        let (xk, gk) = (gather(x, m, &kept), gather(g, n, &kept));
        let dw = super::weight_gradient::x_transposed_g(&xk, &gk, kept.len(), m, n)?;
        Some(super::contiguous_f32(dw, m, n))
    }

    /// `g Wᵀ` (`g` `[m, k]` row-major f32) over the rows where `g` is not zero, if enough
    /// of them are; the other rows are +0.
    pub(super) fn data_gradient(lhs: &FlexTensor, rhs: &FlexTensor) -> Option<FlexTensor> {
        use super::super::gemm::View;
        use burn::tensor::DType;
        if lhs.dtype() != DType::F32 || rhs.dtype() != DType::F32 {
            return None;
        }
        let (m, k, lhs_rs, lhs_cs) = lhs.layout().as_2d_strides()?;
        let (k_rhs, n, rhs_rs, rhs_cs) = rhs.layout().as_2d_strides()?;
        if lhs_cs != 1 || lhs_rs != k as isize || k != k_rhs || k == 0 || n == 0 {
            return None;
        }
        let g = &lhs.storage::<f32>()[lhs.layout().start_offset()..][..m * k];
        let kept = kept_rows(g, m, k)?;
        if kept.len() < MIN_KEPT_ROWS {
            return None;
        }
        let packed = gather(g, k, &kept);
        let mut product = Vec::with_capacity(kept.len() * n);
        let w = View::of(rhs, (k, n), (rhs_rs, rhs_cs));
        super::gemm::product_into_uninit(&mut product, View::row_major(&packed, kept.len(), k), w);
        // Each element written once: a kept row's values, or +0.
        let mut out = Vec::with_capacity(m * n);
        let mut kept_values = kept.iter().zip(product.chunks_exact(n)).peekable();
        for r in 0..m {
            match kept_values.next_if(|(k, _)| **k == r) {
                Some((_, values)) => out.extend_from_slice(values),
                None => out.resize(out.len() + n, 0.0),
            }
        }
        Some(super::contiguous_f32(out, m, n))
    }

    /// The rows of `a` (`[rows, cols]` row-major) with an element other than ±0, when
    /// at least one row in [`MIN_ZERO_SHARE`] is zero.
    pub(super) fn kept_rows(a: &[f32], rows: usize, cols: usize) -> Option<Vec<usize>> {
        let kept: Vec<usize> = (0..rows)
            .filter(|&r| !is_zero(&a[r * cols..][..cols]))
            .collect();
        let zero = rows - kept.len();
        (zero > 0 && zero * MIN_ZERO_SHARE >= rows).then_some(kept)
    }

    /// Whether every element is ±0 (a NaN is not): the bits without the sign, or-ed
    /// together, which vectorizes where a search for the first nonzero would not.
    #[inline]
    pub(crate) fn is_zero(row: &[f32]) -> bool {
        row.iter().fold(0u32, |any, v| any | (v.to_bits() << 1)) == 0
    }

    /// Whether every element is +0.
    #[inline]
    pub(crate) fn is_positive_zero(row: &[f32]) -> bool {
        row.iter().fold(0u32, |any, v| any | v.to_bits()) == 0
    }

    /// The rows `kept` of `a` (`cols` wide), packed in order.
    fn gather(a: &[f32], cols: usize, kept: &[usize]) -> Vec<f32> {
        let mut out = Vec::with_capacity(kept.len() * cols);
        for &r in kept {
            out.extend_from_slice(&a[r * cols..][..cols]);
        }
        out
    }
}

/// Weight gradients with at least this many rows go to [`weight_gradient`], not gemm.
const WEIGHT_GRADIENT_MIN_ROWS: usize = 256;
/// …and result sides up to this (a layer's width).
const WEIGHT_GRADIENT_MAX_SIDE: usize = 512;

/// The weight gradient `dW = xᵀ g` in f32 without gemm's packing.
///
/// Its inner dimension is the batch's rows (tens of thousands) and its result a layer's
/// `[in, out]`: gemm packs both `[rows, 50]` operands for a 50 × 50 result, which costs
/// about what the arithmetic does (`bench products`: 40–50 GFLOP/s, against 60–70 for the
/// forward products). Here the rows stream through a block of 64 at a time (in L1),
/// every 6-row strip of `dW` on the block with its 6 × 48 (AVX-512) or 6 × 16 (AVX2)
/// accumulators in registers, straight from the row-major `x` and `g`. Each element of
/// `dW` is one chain of FMAs over the rows in order, from zero, however the work is
/// split: the same bits on any number of threads.
mod weight_gradient {
    /// Rows per block: a block of `x` and `g` (64 × 50 floats each) stays in L1.
    const BLOCK: usize = 64;
    /// Rows of `dW` per strip.
    const I: usize = 6;

    /// `xᵀ g` for `x` `[k, m]` and `g` `[k, n]` row-major, or `None` where the CPU has no
    /// FMA (gemm's product is used there).
    pub(super) fn x_transposed_g(
        x: &[f32],
        g: &[f32],
        k: usize,
        m: usize,
        n: usize,
    ) -> Option<Vec<f32>> {
        if n < 8 && m > n {
            // A narrow `g` (the output layer's 6 columns): lanes along `x`'s columns, as
            // `(gᵀ x)ᵀ`; `g x` and `x g` round alike, so the bits are the same.
            let t = x_transposed_g(g, x, k, n, m)?;
            let mut out = vec![0f32; m * n];
            for (j, row) in t.chunks_exact(m).enumerate() {
                for (i, v) in row.iter().enumerate() {
                    out[i * n + j] = *v;
                }
            }
            return Some(out);
        }
        let strips_of: Strips = kernel()?;
        let m_pad = m.div_ceil(I) * I;
        let n_pad = n.div_ceil(8) * 8;
        let mut acc = vec![0f32; m_pad * n_pad];
        let strip_len = I * n_pad;
        if k * m * n >= super::gemm::PARALLEL_THRESHOLD
            && m_pad > I
            && rayon::current_num_threads() > 1
        {
            let half = (m_pad / I).div_ceil(2);
            let (a, b) = acc.split_at_mut(half * strip_len);
            rayon::join(
                || strips_of(x, g, k, m, n, 0, a),
                || strips_of(x, g, k, m, n, half, b),
            );
        } else {
            strips_of(x, g, k, m, n, 0, &mut acc);
        }
        let mut out = Vec::with_capacity(m * n);
        for row in acc.chunks_exact(n_pad).take(m) {
            out.extend_from_slice(&row[..n]);
        }
        Some(out)
    }

    /// The strips' loop: `(x, g, k, m, n, first strip, its strips of dW)`.
    type Strips = fn(&[f32], &[f32], usize, usize, usize, usize, &mut [f32]);

    /// The strips' loop compiled for this thread's SIMD path, if it has FMA.
    fn kernel() -> Option<Strips> {
        use super::super::simd::Path;
        #[cfg(target_arch = "x86_64")]
        match super::super::simd::path() {
            Path::Avx512 => {
                return Some(|x, g, k, m, n, first, part| {
                    Path::Avx512.enter(|| {
                        // SAFETY: `enter` checked avx512f, avx2 and fma, all `avx512`
                        // is compiled for; its slices carry their own bounds.
                        unsafe { avx512(x, g, k, m, n, first, part) }
                    })
                });
            }
            Path::Avx2 => {
                return Some(|x, g, k, m, n, first, part| {
                    Path::Avx2.enter(|| {
                        // SAFETY: `enter` checked avx2 and fma, all `avx2` is compiled
                        // for; its slices carry their own bounds.
                        unsafe { avx2(x, g, k, m, n, first, part) }
                    })
                });
            }
            Path::Portable => {}
        }
        None
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,fma")]
    fn avx512(x: &[f32], g: &[f32], k: usize, m: usize, n: usize, first: usize, part: &mut [f32]) {
        // 48 columns: 18 of the 32 zmm registers accumulate, where 16 columns would
        // leave the FMAs waiting on 6 chains (1.25× faster on an Ice Lake Xeon).
        strips::<48>(x, g, k, m, n, first, part)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn avx2(x: &[f32], g: &[f32], k: usize, m: usize, n: usize, first: usize, part: &mut [f32]) {
        // 16 columns: 12 of the 16 ymm registers accumulate.
        strips::<16>(x, g, k, m, n, first, part)
    }

    /// The strips of `part` (`[I, n_pad]` each), the first being strip `first` of `dW`:
    /// block by block of rows, every strip on the block while it is in L1, in tiles of
    /// `WIDE` columns, then 16, then 8 (the tiles' widths change no bits: each element is
    /// its own chain).
    ///
    /// A strip past `x`'s last column (or a tile past `g`'s) reads on into the next row:
    /// those lanes feed only `dW`'s padding, which is dropped. Only where such a read
    /// would run past the operand's end (the last rows) are the columns copied into a
    /// zero-padded block.
    #[inline(always)]
    fn strips<const WIDE: usize>(
        x: &[f32],
        g: &[f32],
        k: usize,
        m: usize,
        n: usize,
        first: usize,
        part: &mut [f32],
    ) {
        let n_pad = n.div_ceil(8) * 8;
        let n_full = n / 8 * 8;
        let mut x_pad = [0f32; BLOCK * I];
        let mut g_pad = [0f32; BLOCK * 8];
        for r0 in (0..k).step_by(BLOCK) {
            let rows = (k - r0).min(BLOCK);
            let last_row = (r0 + rows - 1) * n;
            // g's last (partial) 8 columns, the lanes past n zero where the rows end.
            let g_tail: (&[f32], usize) = if n_full == n || last_row + n_full + 8 <= g.len() {
                (&g[r0 * n + n_full..], n)
            } else {
                for (r, pad) in g_pad.chunks_exact_mut(8).take(rows).enumerate() {
                    let row = (r0 + r) * n;
                    pad[..n - n_full].copy_from_slice(&g[row + n_full..row + n]);
                }
                (&g_pad[..], 8)
            };
            let strips = part.len() / (I * n_pad);
            for (s, strip) in part.chunks_exact_mut(I * n_pad).enumerate() {
                prefetch_share(x, (r0 + BLOCK) * m, BLOCK * m, s, strips);
                prefetch_share(g, (r0 + BLOCK) * n, BLOCK * n, s, strips);
                let i0 = (first + s) * I;
                // This strip's columns of x, zero-padded past m where the rows end.
                let (xs, x_stride) = if i0 + I <= m || (r0 + rows - 1) * m + i0 + I <= x.len() {
                    (&x[r0 * m + i0..], m)
                } else {
                    for (r, pad) in x_pad.chunks_exact_mut(I).take(rows).enumerate() {
                        let row = (r0 + r) * m;
                        pad[..m - i0].copy_from_slice(&x[row + i0..row + m]);
                    }
                    (&x_pad[..], I)
                };
                let mut j0 = 0;
                while j0 + WIDE <= n_full {
                    tile::<WIDE>(xs, x_stride, &g[r0 * n + j0..], n, rows, strip, n_pad, j0);
                    j0 += WIDE;
                }
                while j0 + 16 <= n_full {
                    tile::<16>(xs, x_stride, &g[r0 * n + j0..], n, rows, strip, n_pad, j0);
                    j0 += 16;
                }
                if j0 < n_full {
                    tile::<8>(xs, x_stride, &g[r0 * n + j0..], n, rows, strip, n_pad, j0);
                    j0 += 8;
                }
                if j0 < n {
                    tile::<8>(xs, x_stride, g_tail.0, g_tail.1, rows, strip, n_pad, j0);
                }
            }
        }
    }

    /// Share `s` of `shares` of `data[start..start + len]` (the next block's rows) brought
    /// into the cache ahead of use, so that the first strip of the next block does not
    /// wait on memory. A prefetch changes no value.
    #[inline(always)]
    fn prefetch_share(data: &[f32], start: usize, len: usize, s: usize, shares: usize) {
        #[cfg(target_arch = "x86_64")]
        {
            const LINE: usize = 16;
            let end = (start + len).min(data.len());
            if start >= end {
                return;
            }
            let lines = (end - start).div_ceil(LINE);
            let (a, b) = (lines * s / shares, lines * (s + 1) / shares);
            for line in a..b {
                // SAFETY: the address lies in `data` (start + line × LINE < end); a
                // prefetch reads nothing architecturally.
                unsafe {
                    use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
                    _mm_prefetch::<_MM_HINT_T0>(data.as_ptr().add(start + line * LINE).cast());
                }
            }
        }
    }

    /// `strip[t][j0 + j] += Σ_r xs[r][t] gs[r][j]` over `rows` rows, one FMA chain per
    /// element in row order.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn tile<const J: usize>(
        xs: &[f32],
        x_stride: usize,
        gs: &[f32],
        g_stride: usize,
        rows: usize,
        strip: &mut [f32],
        n_pad: usize,
        j0: usize,
    ) {
        let mut acc = [[0f32; J]; I];
        for (t, a) in acc.iter_mut().enumerate() {
            a.copy_from_slice(&strip[t * n_pad + j0..][..J]);
        }
        assert!(
            rows == 0
                || ((rows - 1) * x_stride + I <= xs.len() && (rows - 1) * g_stride + J <= gs.len()),
            "the tile's rows lie in its operands"
        );
        for r in 0..rows {
            // SAFETY: row r's I (J) elements lie in xs (gs): asserted above.
            let (xr, gr) = unsafe {
                (
                    &*xs.as_ptr().add(r * x_stride).cast::<[f32; I]>(),
                    &*gs.as_ptr().add(r * g_stride).cast::<[f32; J]>(),
                )
            };
            for (a, &xv) in acc.iter_mut().zip(xr) {
                for (s, &gv) in a.iter_mut().zip(gr) {
                    *s = xv.mul_add(gv, *s);
                }
            }
        }
        for (t, a) in acc.iter().enumerate() {
            strip[t * n_pad + j0..][..J].copy_from_slice(a);
        }
    }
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

    /// `dW = xᵀ g` in f32 as the weight-gradient kernel defines it: one FMA chain per
    /// element over the rows in order, from zero (`mul_add` is the exactly rounded FMA,
    /// in hardware or libm).
    fn weight_gradient_by_definition(
        x: &[f32],
        g: &[f32],
        k: usize,
        m: usize,
        n: usize,
    ) -> Vec<f32> {
        let mut dw = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                dw[i * n + j] = (0..k).fold(0f32, |s, r| x[r * m + i].mul_add(g[r * n + j], s));
            }
        }
        dw
    }

    fn f32_values(t: Tensor<2>) -> Vec<f32> {
        t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
    }

    /// The weight gradient of `x W` (`[k, m] × [m, n]`) through the backward pass.
    fn weight_gradient_by_backward(k: usize, m: usize, n: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let device = Device::flex().autodiff();
        let x = matrix(k, m, 6, DType::F32, &device);
        let w = matrix(m, n, 7, DType::F32, &device).require_grad();
        let g = matrix(k, n, 8, DType::F32, &device);
        let (xv, gv) = (f32_values(x.clone()), f32_values(g.clone()));
        let grads = (matmul(x, w.clone()) * g).sum().backward();
        (f32_values(w.grad(&grads).unwrap()), xv, gv)
    }

    #[test]
    fn every_simd_path_this_cpu_supports_gives_the_portable_strips_bits() {
        use crate::policy::simd::{Path, forced};
        for (k, m, n) in [(300, 50, 50), (513, 7, 13), (777, 50, 6), (64, 1, 1)] {
            let x = f32_values(matrix(k, m, 6, DType::F32, &Device::flex()));
            let g = f32_values(matrix(k, n, 8, DType::F32, &Device::flex()));
            // One fused chain per element, in plain code: what every path must give.
            let want = weight_gradient_by_definition(&x, &g, k, m, n);
            assert_eq!(
                forced(Path::Portable, || super::weight_gradient::x_transposed_g(
                    &x, &g, k, m, n
                )),
                None,
                "the portable path leaves the product to gemm"
            );
            for path in Path::ALL
                .into_iter()
                .filter(|p| p.supported() && p.has_avx2_fma())
            {
                let got = forced(path, || {
                    super::weight_gradient::x_transposed_g(&x, &g, k, m, n)
                })
                .expect("an FMA path has its kernel");
                let bits = |v: &[f32]| v.iter().map(|a| a.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "{path:?} [{k}, {m}, {n}]");
            }
        }
    }

    #[test]
    fn weight_gradients_over_many_rows_are_one_fma_chain_per_element() {
        let fma = crate::policy::simd::path().has_avx2_fma();
        // Layers' shapes: hidden to hidden, input to hidden, hidden to the 6 outputs
        // (computed transposed), edges in both sides, a 1 × 1 result, and one large
        // enough to split over threads.
        for (k, m, n) in [
            (300, 50, 50),
            (1000, 30, 50),
            (777, 50, 6),
            (513, 7, 13),
            (256, 1, 1),
            (300, 100, 6),
            (400, 6, 100),
            (300, 40, 70),
            (300, 20, 130),
            (3100, 50, 50),
        ] {
            let (dw, x, g) = weight_gradient_by_backward(k, m, n);
            let want = weight_gradient_by_definition(&x, &g, k, m, n);
            for (i, (a, b)) in dw.iter().zip(&want).enumerate() {
                if fma {
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "[{k}, {m}, {n}] dW[{i}]: {a} vs {b}"
                    );
                } else {
                    // Without FMA gemm computes it, in its own order.
                    assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "[{i}]: {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn weight_gradients_are_the_same_bits_on_one_and_two_threads() {
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| weight_gradient_by_backward(3100, 50, 50).0)
        };
        let (one, two) = (on(1), on(2));
        assert!(
            one.iter()
                .zip(&two)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
    }

    /// `g` `[k, n]` with the rows `zero(r)` zero, of both signs.
    fn with_zero_rows(k: usize, n: usize, zero: impl Fn(usize) -> bool) -> Vec<f32> {
        let dense = f32_values(matrix(k, n, 9, DType::F32, &Device::flex()));
        let mut g = Vec::with_capacity(k * n);
        for (r, row) in dense.chunks_exact(n).enumerate() {
            let z = if r % 2 == 0 { 0.0 } else { -0.0 };
            g.extend(row.iter().map(|v| if zero(r) { z } else { *v }));
        }
        g
    }

    #[test]
    fn backward_products_without_the_gradients_zero_rows_are_the_dense_products_bit_for_bit() {
        let device = Device::flex();
        let autodiff = device.clone().autodiff();
        // (rows, in, out, which rows of g are zero, whether xᵀ g and g Wᵀ skip them):
        // layers' shapes with most rows zero as in Φ, kept rows around gemm's small-size
        // bound, all rows zero, none zero, and one large enough for the threads.
        type ZeroRow = fn(usize) -> bool;
        let cases: [(usize, usize, usize, ZeroRow, [bool; 2]); 9] = [
            (3000, 50, 50, |r| r % 5 != 0, [true, true]),
            (3000, 29, 50, |r| r % 7 != 3, [true, true]),
            (2000, 50, 6, |r| r > 300, [true, true]),
            (700, 50, 50, |r| r >= 63, [true, false]),
            (700, 50, 50, |r| r >= 64, [true, true]),
            (700, 50, 50, |r| !(100..165).contains(&r), [true, true]),
            (700, 20, 50, |_| true, [true, false]),
            (700, 50, 20, |_| false, [false, false]),
            (40_000, 50, 50, |r| r % 3 == 0, [true, true]),
        ];
        for (k, m, n, zero, skips) in cases {
            let x = matrix(k, m, 6, DType::F32, &device);
            let w = matrix(m, n, 7, DType::F32, &device);
            let g = Tensor::<2>::from_data(
                TensorData::new(with_zero_rows(k, n, zero), [k, n]),
                (&device, DType::F32),
            );
            let (xa, wa) = (
                Tensor::<2>::from_data(x.to_data(), &autodiff).require_grad(),
                Tensor::<2>::from_data(w.to_data(), &autodiff).require_grad(),
            );
            let ga = Tensor::<2>::from_data(g.to_data(), &autodiff);
            let grads = (matmul(xa.clone(), wa.clone()) * ga).sum().backward();
            let dw = f32_values(wa.grad(&grads).unwrap());
            let dx = f32_values(xa.grad(&grads).unwrap());
            // The products that skip, called directly: they must be the ones taken.
            let flex = |t: &Tensor<2>| burn_flex::FlexTensor::from_data(t.to_data());
            let (xt, wt, gf) = (flex(&x).transpose(0, 1), flex(&w).transpose(0, 1), flex(&g));
            let skipped = [
                super::zero_rows::weight_gradient(&xt, &gf).is_some(),
                super::zero_rows::data_gradient(&gf, &wt).is_some(),
            ];
            assert_eq!(skipped, skips, "[{k}, {m}, {n}]: which products skip");
            let dense_dw = f32_values(matmul(x.transpose(), g.clone()));
            let dense_dx = f32_values(matmul(g, w.transpose()));
            for (what, got, want) in [("dW", dw, dense_dw), ("dx", dx, dense_dx)] {
                assert_eq!(got.len(), want.len());
                for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "[{k}, {m}, {n}] {what}[{i}]: {a:e} vs {b:e}"
                    );
                }
            }
        }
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
