//! The recurrent layer's weight gradient `dU = Σ_t h_{t-1}ᵀ dz_t` over the samples still
//! alive at each step, in the same bits as gemm's product over all of them: the backward
//! kernel under [`crate::policy::recurrent`]'s loop through time, which skips the dead
//! samples (those whose importance weights underflowed).

use super::gemm;

/// `dU += sᵀ dz` (`s`, `dz` `[rows, H]`) as gemm computes it, over the rows `live` keeps:
/// a dead row's `dz` is +0 and would leave each block's chain as it is (`fma(a, ±0, c) =
/// c` for a chain from +0, which is never −0). Returns false, leaving `dU` alone, where
/// this is not gemm's order: no FMA, `H` up to 16 (gemm's small kernel), or above 64.
pub(crate) fn live_rows<T: num_traits::Float>(
    du: &mut [T],
    s: &[T],
    dz: &[T],
    h: usize,
    rows: usize,
    live: &dyn Fn(usize) -> bool,
) -> bool {
    if h * h <= gemm::SMALL_PRODUCT || h > gemm::SMALL_SIDE || rows < 3 {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        let path = super::simd::path();
        if path.has_avx2_fma() {
            #[target_feature(enable = "avx2,fma")]
            fn with_fma<T: num_traits::Float>(
                du: &mut [T],
                s: &[T],
                dz: &[T],
                h: usize,
                rows: usize,
                live: &dyn Fn(usize) -> bool,
            ) {
                blocks(du, s, dz, h, rows, live)
            }
            path.enter(|| {
                // SAFETY: `enter` checked avx2 and fma (the AVX-512 path includes both),
                // all `with_fma` is compiled for; its slices carry their own bounds.
                unsafe { with_fma(du, s, dz, h, rows, live) }
            });
            return true;
        }
    }
    false
}

/// [`live_rows`]'s blocks, inlined into its FMA build.
#[inline(always)]
fn blocks<T: num_traits::Float>(
    du: &mut [T],
    s: &[T],
    dz: &[T],
    h: usize,
    rows: usize,
    live: &dyn Fn(usize) -> bool,
) {
    let mut acc = vec![T::zero(); h * h];
    for start in (0..rows).step_by(gemm::BLOCK) {
        acc.fill(T::zero());
        for r in (start..rows.min(start + gemm::BLOCK)).filter(|&r| live(r)) {
            let g = &dz[r * h..(r + 1) * h];
            for (a, acc_row) in s[r * h..(r + 1) * h].iter().zip(acc.chunks_exact_mut(h)) {
                acc_row
                    .iter_mut()
                    .zip(g)
                    .for_each(|(c, g)| *c = a.mul_add(*g, *c));
            }
        }
        du.iter_mut().zip(&acc).for_each(|(d, a)| *d = *d + *a);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_simd_path_this_cpu_supports_gives_the_portable_blocks_bits() {
        use super::super::simd::{Path, forced};
        use crate::policy::tests::noise;
        fn check<T: num_traits::Float>(h: usize, rows: usize) {
            let v = |k: usize| T::from(noise(k)).unwrap();
            let s: Vec<T> = (0..rows * h).map(|k| v(k + 17)).collect();
            let dz: Vec<T> = (0..rows * h).map(|k| v(k + 1_000_003)).collect();
            let live = |r: usize| r % 5 != 3;
            // The blocks' loop compiled without target features: the portable kernel.
            let mut want = vec![T::zero(); h * h];
            super::blocks(&mut want, &s, &dz, h, rows, &live);
            assert!(!forced(Path::Portable, || {
                super::live_rows(&mut vec![T::zero(); h * h], &s, &dz, h, rows, &live)
            }));
            for path in Path::ALL
                .into_iter()
                .filter(|p| p.supported() && p.has_avx2_fma())
            {
                let mut got = vec![T::zero(); h * h];
                assert!(forced(path, || {
                    super::live_rows(&mut got, &s, &dz, h, rows, &live)
                }));
                let bits = |x: &[T]| {
                    x.iter()
                        .map(|a| num_traits::ToPrimitive::to_f64(a).unwrap().to_bits())
                        .collect::<Vec<_>>()
                };
                assert_eq!(bits(&got), bits(&want), "{path:?}, h {h}");
            }
        }
        check::<f32>(20, 300);
        check::<f64>(20, 300);
        check::<f32>(50, 90);
    }
}
