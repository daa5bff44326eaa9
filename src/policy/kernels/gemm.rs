//! The one door to the gemm crate that the kernels share: strided views whose bounds are
//! checked here, before the one `unsafe` call, and the facts about gemm's summation
//! order that the bit-exact kernels beside it rely on.

/// gemm takes another kernel, which rounds otherwise, for a product of at most this many
/// elements (gemm-common's "horizontal" kernel), for one row or one column (its gemv),
/// and for an inner dimension of at most 2; above [`BLOCK`] its blocks of the inner
/// dimension depend on the row count. Between these bounds every row of `a Uᵀ` gets the
/// same bits whatever the other rows: the recurrent layer's test
/// `the_skipping_loop_is_the_dense_loop_bit_for_bit` holds this to the gemm in
/// `Cargo.lock`.
pub(crate) const SMALL_PRODUCT: usize = 256;

/// gemm sums the inner dimension of a product no larger than this on a side in blocks of
/// [`BLOCK`] rows, each from +0 by one chain of FMAs, added to the result in turn.
pub(crate) const SMALL_SIDE: usize = 64;
pub(crate) const BLOCK: usize = 512;

/// Products with more multiply-adds than this use gemm's threads (burn-flex's threshold).
pub(crate) const PARALLEL_THRESHOLD: usize = 192 * 192 * 192;

/// A `[rows, cols]` matrix inside `data`: element `(i, j)` at
/// `start + i·row_stride + j·col_stride`.
#[derive(Clone, Copy)]
pub(crate) struct View<'a, T> {
    pub data: &'a [T],
    pub start: usize,
    pub rows: usize,
    pub cols: usize,
    pub row_stride: isize,
    pub col_stride: isize,
}

impl<'a, T> View<'a, T> {
    /// `data` read as a row-major `[rows, cols]` matrix.
    pub fn row_major(data: &'a [T], rows: usize, cols: usize) -> Self {
        Self {
            data,
            start: 0,
            rows,
            cols,
            row_stride: cols as isize,
            col_stride: 1,
        }
    }

    /// The `[rows, cols]` transpose of `data` read as a row-major `[cols, rows]` matrix.
    pub fn transposed(data: &'a [T], rows: usize, cols: usize) -> Self {
        Self {
            data,
            start: 0,
            rows,
            cols,
            row_stride: 1,
            col_stride: rows as isize,
        }
    }

    /// Panics unless every element the view names lies inside `data`.
    fn check_bounds(&self) {
        if self.rows == 0 || self.cols == 0 {
            return;
        }
        let reach = |n: usize, stride: isize| (n as isize - 1) * stride;
        let (r, c) = (
            reach(self.rows, self.row_stride),
            reach(self.cols, self.col_stride),
        );
        let low = self.start as isize + r.min(0) + c.min(0);
        let high = self.start as isize + r.max(0) + c.max(0);
        assert!(
            low >= 0 && (high as usize) < self.data.len(),
            "a {}×{} view with strides ({}, {}) from {} runs outside its {} elements",
            self.rows,
            self.cols,
            self.row_stride,
            self.col_stride,
            self.start,
            self.data.len()
        );
    }

    /// A flex tensor's storage, seen through its layout's start and the given strides.
    pub fn of(
        tensor: &'a burn_flex::FlexTensor,
        (rows, cols): (usize, usize),
        (row_stride, col_stride): (isize, isize),
    ) -> Self
    where
        T: burn::tensor::Element + bytemuck::Pod,
    {
        Self {
            data: tensor.storage(),
            start: tensor.layout().start_offset(),
            rows,
            cols,
            row_stride,
            col_stride,
        }
    }

    fn ptr(&self) -> *const T {
        self.data[self.start..].as_ptr()
    }
}

/// The scalars gemm multiplies.
pub(crate) trait Element:
    bytemuck::Pod + num_traits::Zero + num_traits::One + 'static
{
}
impl<T: bytemuck::Pod + num_traits::Zero + num_traits::One + 'static> Element for T {}

/// `c (+)= a b` into row-major `c` `[a.rows, b.cols]`, on this thread.
pub(crate) fn product_into<T: Element>(c: &mut [T], accumulate: bool, a: View<T>, b: View<T>) {
    let (m, k, n) = dimensions(&a, &b);
    assert!(c.len() >= m * n, "room for the product");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(T::zero());
        }
        return;
    }
    // SAFETY: `dimensions` checked both views in bounds; `c` holds m × n elements.
    unsafe { call(c.as_mut_ptr(), accumulate, &a, &b, gemm::Parallelism::None) }
}

/// `a b` into `out`, empty with room for `[a.rows, b.cols]`, which gemm writes once
/// (nothing is zeroed first); on gemm's threads for a large product.
pub(crate) fn product_into_uninit<T: Element>(out: &mut Vec<T>, a: View<T>, b: View<T>) {
    let (m, k, n) = dimensions(&a, &b);
    assert!(
        out.is_empty() && out.capacity() >= m * n,
        "room for the product"
    );
    let parallelism = if m.saturating_mul(n).saturating_mul(k) >= PARALLEL_THRESHOLD {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    if k == 0 {
        out.resize(m * n, T::zero());
    } else if m * n > 0 {
        // SAFETY: `dimensions` checked both views in bounds; `out` has room for m × n
        // elements, which gemm writes (it never reads them: no accumulation) before
        // `set_len`.
        unsafe {
            call(out.as_mut_ptr(), false, &a, &b, parallelism);
            out.set_len(m * n);
        }
    }
}

/// `(m, k, n)` of `a b`, after checking that the inner dimensions agree and that both
/// views lie inside their data.
fn dimensions<T>(a: &View<T>, b: &View<T>) -> (usize, usize, usize) {
    assert_eq!(
        a.cols, b.rows,
        "matmul: inner dimensions differ ({} vs {})",
        a.cols, b.rows
    );
    a.check_bounds();
    b.check_bounds();
    (a.rows, a.cols, b.cols)
}

/// # Safety
/// Both views in bounds (`dimensions`), `k > 0`, and `c` valid for `m × n` writes (and
/// reads when `accumulate`).
unsafe fn call<T: Element>(
    c: *mut T,
    accumulate: bool,
    a: &View<T>,
    b: &View<T>,
    parallelism: gemm::Parallelism,
) {
    // SAFETY: the caller's promise; gemm reads `a` and `b` only through their strides.
    unsafe {
        gemm::gemm(
            a.rows,
            b.cols,
            a.cols,
            c,
            1,
            b.cols as isize,
            accumulate,
            a.ptr(),
            a.col_stride,
            a.row_stride,
            b.ptr(),
            b.col_stride,
            b.row_stride,
            if accumulate { T::one() } else { T::zero() },
            T::one(),
            false,
            false,
            false,
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::{View, product_into, product_into_uninit};

    fn by_definition(a: &View<f64>, b: &View<f64>) -> Vec<f64> {
        let at = |v: &View<f64>, i: usize, j: usize| {
            v.data[(v.start as isize + i as isize * v.row_stride + j as isize * v.col_stride)
                as usize]
        };
        let mut c = vec![0.0; a.rows * b.cols];
        for i in 0..a.rows {
            for j in 0..b.cols {
                c[i * b.cols + j] = (0..a.cols).map(|k| at(a, i, k) * at(b, k, j)).sum();
            }
        }
        c
    }

    #[test]
    fn strided_and_transposed_views_multiply_as_the_definition() {
        let data: Vec<f64> = (0..60).map(|k| (k as f64 * 0.37).sin()).collect();
        let a = View {
            data: &data,
            start: 3,
            rows: 4,
            cols: 5,
            row_stride: 7,
            col_stride: 1,
        };
        let b = View::transposed(&data[10..], 5, 6);
        let want = by_definition(&a, &b);
        let mut got = Vec::with_capacity(24);
        product_into_uninit(&mut got, a, b);
        let close = |x: &[f64], y: &[f64]| x.iter().zip(y).all(|(x, y)| (x - y).abs() < 1e-12);
        assert!(close(&got, &want));
        // Accumulating adds the product to what is there.
        let mut c = vec![1.0; 24];
        product_into(&mut c, true, a, b);
        let want_plus_one: Vec<f64> = want.iter().map(|v| v + 1.0).collect();
        assert!(close(&c, &want_plus_one));
        // Row-major operands, the layout the recurrent layer passes.
        let (a, b) = (
            View::row_major(&data, 6, 10),
            View::row_major(&data[5..], 10, 3),
        );
        let mut c = vec![0.0; 18];
        product_into(&mut c, false, a, b);
        assert!(close(&c, &by_definition(&a, &b)));
    }

    #[test]
    #[should_panic(expected = "runs outside")]
    fn a_view_past_its_data_is_refused_before_gemm_reads_it() {
        let data = vec![1.0f32; 20];
        let a = View::row_major(&data, 4, 6);
        let b = View::row_major(&data, 6, 2);
        product_into(&mut [0.0; 8], false, a, b);
    }
}
