//! A mean over seeds (or over paired differences) with its 95% interval, as every table
//! of the grid's report, comparison and diagnosis shows it.

use serde::Serialize;

/// A mean over seeds and its 95% interval (Student's t; the mean alone for one seed),
/// clamped to [0, 1] for success rates.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Interval {
    pub mean: f64,
    pub low: f64,
    pub high: f64,
}

impl Interval {
    pub fn of(values: &[f64], clamp: bool) -> Self {
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        if n < 2 {
            return Self {
                mean,
                low: mean,
                high: mean,
            };
        }
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let half = t_975(n - 1) * (var / n as f64).sqrt();
        let (low, high) = (mean - half, mean + half);
        if clamp {
            Self {
                mean,
                low: low.max(0.0),
                high: high.min(1.0),
            }
        } else {
            Self { mean, low, high }
        }
    }

    /// `mean [low, high]` to `decimals` places (with its sign where `signed`), or the
    /// mean alone where it comes from one value, which gives no interval.
    pub fn show(&self, values: usize, decimals: usize, signed: bool) -> String {
        let f = |x: f64| {
            if signed {
                format!("{x:+.decimals$}")
            } else {
                format!("{x:.decimals$}")
            }
        };
        if values > 1 {
            format!("{} [{}, {}]", f(self.mean), f(self.low), f(self.high))
        } else {
            f(self.mean)
        }
    }
}

/// The 97.5% quantile of Student's t with `df` degrees of freedom (tabulated to 20;
/// beyond, 2.09, which errs wide for larger `df`).
fn t_975(df: usize) -> f64 {
    const T: [f64; 20] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    ];
    T.get(df.max(1) - 1).copied().unwrap_or(2.09)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Student's t 97.5% quantile computed another way: with T = √ν tan θ,
    /// P(0 ≤ T ≤ t) / P(T ≥ 0) = ∫₀^atan(t/√ν) cos^(ν−1) θ dθ over the same integral to
    /// π/2, which is 0.95 at the quantile: integrated by Simpson's rule, solved by
    /// bisection.
    fn students_t_975(df: usize) -> f64 {
        let integral = |nu: f64, upper: f64| {
            let n = 2000;
            let h = upper / n as f64;
            let f = |x: f64| x.cos().powf(nu - 1.0);
            let inner: f64 = (1..n)
                .map(|i| if i % 2 == 1 { 4.0 } else { 2.0 } * f(i as f64 * h))
                .sum();
            h / 3.0 * (f(0.0) + inner + f(upper))
        };
        let nu = df as f64;
        let total = integral(nu, std::f64::consts::FRAC_PI_2);
        let (mut lo, mut hi) = (0.0, 100.0);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if integral(nu, (mid / nu.sqrt()).atan()) / total < 0.95 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }

    #[test]
    fn the_tabulated_quantiles_are_students_t() {
        for df in 1..=20 {
            let exact = students_t_975(df);
            assert!(
                (t_975(df) - exact).abs() < 6e-4,
                "df {df}: {} vs {exact}",
                t_975(df)
            );
        }
    }

    #[test]
    fn beyond_the_table_the_quantile_errs_wide_and_by_little() {
        // 2.09 for every df > 20 (the grids' 36 pairs give 35): never narrower than
        // Student's t, which falls from 2.080 at 21 towards 1.960, and so never more
        // than 0.13 wider.
        for df in [21, 22, 25, 30, 35, 40, 60, 100, 200] {
            let exact = students_t_975(df);
            assert!(t_975(df) >= exact, "df {df}: {} < {exact}", t_975(df));
            assert!(
                t_975(df) - exact < 0.13,
                "df {df}: {} vs {exact}",
                t_975(df)
            );
        }
        assert!((students_t_975(35) - 2.030).abs() < 1e-3);
    }

    #[test]
    fn intervals_are_students_t_over_seeds() {
        // R: t.test(c(0.5, 0.6, 0.7))$conf.int is [0.3515862, 0.8484138].
        let i = Interval::of(&[0.5, 0.6, 0.7], true);
        assert!((i.mean - 0.6).abs() < 1e-12);
        assert!(
            (i.low - 0.351_586_2).abs() < 1e-4 && (i.high - 0.848_413_8).abs() < 1e-4,
            "{i:?}"
        );
        assert_eq!(
            Interval::of(&[0.9], true),
            Interval {
                mean: 0.9,
                low: 0.9,
                high: 0.9
            }
        );
        assert_eq!(Interval::of(&[0.9, 1.0], true).high, 1.0);
        // One value has no interval to show, though two equal ones have a zero-width one.
        assert_eq!(Interval::of(&[0.02], false).show(1, 3, true), "+0.020");
        assert_eq!(
            Interval::of(&[0.02, 0.02], false).show(2, 3, true),
            "+0.020 [+0.020, +0.020]"
        );
        assert_eq!(
            Interval::of(&[0.5, 0.6, 0.7], true).show(3, 2, false),
            "0.60 [0.35, 0.85]"
        );
    }
}
