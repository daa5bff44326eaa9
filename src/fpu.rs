//! Floating-point environment. Importance weights and long products of small numbers
//! produce denormal floats, which cost some CPUs dozens of cycles per operation;
//! flushing them to zero (FTZ/DAZ) removes that cost where a few ulps near zero do not
//! matter. Benchmarks measure both ways.

/// Sets flush-to-zero and denormals-are-zero for the calling thread (x86-64 only;
/// elsewhere it does nothing and returns false).
pub fn flush_denormals() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        const FTZ: u32 = 1 << 15;
        const DAZ: u32 = 1 << 6;
        #[allow(deprecated)]
        // SAFETY: reading and writing MXCSR only changes this thread's rounding of
        // subnormal results; every value stays a valid float.
        unsafe {
            use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
            _mm_setcsr(_mm_getcsr() | FTZ | DAZ);
        }
        true
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The calling thread's floating-point control word (MXCSR), to restore later with
/// [`restore`] (x86-64 only; elsewhere none).
pub fn control() -> Option<u32> {
    #[cfg(target_arch = "x86_64")]
    {
        #[allow(deprecated)]
        // SAFETY: reading MXCSR has no effect.
        Some(unsafe { std::arch::x86_64::_mm_getcsr() })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        None
    }
}

/// Sets the calling thread's control word back to one [`control`] read.
pub fn restore(word: Option<u32>) {
    #[cfg(target_arch = "x86_64")]
    if let Some(word) = word {
        #[allow(deprecated)]
        // SAFETY: `word` is a control word this CPU gave; writing it back only changes
        // this thread's rounding and denormal handling.
        unsafe {
            std::arch::x86_64::_mm_setcsr(word)
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = word;
}

#[cfg(test)]
mod tests {
    #[test]
    fn flushing_turns_subnormal_results_into_zero() {
        // Run on a fresh thread so other tests keep the default environment.
        std::thread::spawn(|| {
            let tiny = std::hint::black_box(f64::MIN_POSITIVE);
            assert!((tiny / 4.0) > 0.0, "subnormals exist by default");
            if super::flush_denormals() {
                assert_eq!(std::hint::black_box(tiny) / 4.0, 0.0);
            }
        })
        .join()
        .unwrap();
    }
}
