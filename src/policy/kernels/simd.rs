//! Which SIMD path the policy's unsafe kernels take ([`super::units`]' hidden units,
//! [`super::matmul`]'s weight gradients, [`crate::policy::recurrent`]'s through-time weight
//! gradient), and the one check of the CPU's features that every dispatch makes.
//!
//! Each path names every feature its kernels are compiled with (`#[target_feature]`):
//! calling a kernel on a CPU without one of them is undefined behaviour, so a kernel is
//! entered only through [`Path::enter`], which checks them all. The paths give the same
//! bits: the kernels are elementwise or one fused multiply-add chain per element, and
//! `mul_add` is exactly rounded with or without the FMA instruction.

use std::cell::Cell;
use std::sync::OnceLock;

/// A set of CPU features the kernels are compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Path {
    /// `avx512f`, `avx2` and `fma` (AVX-512 implies AVX2 in the compiler's feature model,
    /// so a kernel compiled for `avx512f` may use AVX2 instructions too).
    Avx512,
    /// `avx2` and `fma`.
    Avx2,
    /// No target feature: the code any x86-64 (or other) CPU runs.
    Portable,
}

impl Path {
    /// Every path, fastest first.
    pub const ALL: [Path; 3] = [Path::Avx512, Path::Avx2, Path::Portable];

    /// Whether this CPU has every feature the path's kernels are compiled for.
    pub fn supported(self) -> bool {
        match self {
            Path::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Path::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Path::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Whether the path has FMA (and AVX2): what the recurrent layer's own kernel needs.
    pub fn has_avx2_fma(self) -> bool {
        matches!(self, Path::Avx512 | Path::Avx2)
    }

    /// Runs `kernel` after checking that the CPU has every feature of this path; panics,
    /// never entering it, if it does not. The kernel's `unsafe` call of a function
    /// compiled for the path's features is sound by this check alone (its SAFETY comment
    /// says so); any other precondition is the caller's.
    #[inline]
    pub fn enter<R>(self, kernel: impl FnOnce() -> R) -> R {
        assert!(
            self.supported(),
            "a {self:?} kernel on a CPU without its features"
        );
        kernel()
    }
}

fn fastest() -> Path {
    static FASTEST: OnceLock<Path> = OnceLock::new();
    *FASTEST.get_or_init(|| {
        Path::ALL
            .into_iter()
            .find(|p| p.supported())
            .unwrap_or(Path::Portable)
    })
}

thread_local! {
    static FORCED: Cell<Option<Path>> = const { Cell::new(None) };
}

/// The path this thread's kernels take: the fastest this CPU supports, unless
/// [`forced`].
pub fn path() -> Path {
    FORCED.with(Cell::get).unwrap_or_else(fastest)
}

/// Runs `f` with this thread's kernels on `path` (the tests compare each path with the
/// portable one), then restores the thread's choice. A path the CPU does not support
/// is still refused by [`Path::enter`].
pub fn forced<R>(path: Path, f: impl FnOnce() -> R) -> R {
    let before = FORCED.with(|c| c.replace(Some(path)));
    struct Restore(Option<Path>);
    impl Drop for Restore {
        fn drop(&mut self) {
            FORCED.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(before);
    f()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_without_its_features_is_refused_before_its_kernel_runs() {
        let mut entered = false;
        for p in Path::ALL {
            if p.supported() {
                p.enter(|| entered = true);
                assert!(entered);
                entered = false;
            } else {
                let refused = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    p.enter(|| entered = true)
                }));
                assert!(refused.is_err(), "{p:?}");
                assert!(!entered, "{p:?} entered without its features");
            }
        }
        // The fastest path is supported, and forcing is undone afterwards.
        assert!(path().supported());
        let before = path();
        forced(Path::Portable, || assert_eq!(path(), Path::Portable));
        assert_eq!(path(), before);
    }
}
