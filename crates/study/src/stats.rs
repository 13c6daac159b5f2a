//! Small-sample statistics for the report: mean, sample standard deviation and the 95%
//! Student-t confidence interval of a mean.
//!
//! Runs have few seeds (2–5) and few candidates per generation (3–10), so the interval uses
//! the t quantile for the actual degrees of freedom, not the normal 1.96.

/// Two-sided 95% Student-t quantiles `t_{0.975, df}` for df = 1..=30 (standard tables).
const T975: [f64; 30] = [
    12.706_204, 4.302_653, 3.182_446, 2.776_445, 2.570_582, 2.446_912, 2.364_624, 2.306_004,
    2.262_157, 2.228_139, 2.200_985, 2.178_813, 2.160_369, 2.144_787, 2.131_450, 2.119_905,
    2.109_816, 2.100_922, 2.093_024, 2.085_963, 2.079_614, 2.073_873, 2.068_658, 2.063_899,
    2.059_539, 2.055_529, 2.051_831, 2.048_407, 2.045_230, 2.042_272,
];

/// The standard normal 0.975 quantile.
const Z975: f64 = 1.959_963_984_540_054;

/// The 0.975 quantile of Student's t with `df` degrees of freedom (the half-width factor of a
/// two-sided 95% interval). Tabulated for df ≤ 30; above that the Cornish–Fisher expansion
/// around the normal quantile (error < 1e-4 for df > 30). `None` for df = 0.
pub fn t_quantile_975(df: usize) -> Option<f64> {
    match df {
        0 => None,
        1..=30 => Some(T975[df - 1]),
        _ => {
            let z = Z975;
            let n = df as f64;
            let g1 = (z.powi(3) + z) / 4.0;
            let g2 = (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / 96.0;
            let g3 = (3.0 * z.powi(7) + 19.0 * z.powi(5) + 17.0 * z.powi(3) - 15.0 * z) / 384.0;
            Some(z + g1 / n + g2 / (n * n) + g3 / (n * n * n))
        }
    }
}

/// Arithmetic mean; `None` for an empty slice.
pub fn mean(xs: &[f64]) -> Option<f64> {
    if xs.is_empty() {
        None
    } else {
        Some(xs.iter().sum::<f64>() / xs.len() as f64)
    }
}

/// Sample standard deviation (n − 1 in the denominator); `None` for fewer than two values.
pub fn sample_std(xs: &[f64]) -> Option<f64> {
    if xs.len() < 2 {
        return None;
    }
    let m = mean(xs)?;
    let ss: f64 = xs.iter().map(|x| (x - m) * (x - m)).sum();
    Some((ss / (xs.len() - 1) as f64).sqrt())
}

/// A mean with its two-sided 95% t-interval, over `n` values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeanCi {
    /// The mean of the values.
    pub mean: f64,
    /// Lower end of the 95% interval; equal to `mean` when `n < 2` (no interval).
    pub low: f64,
    /// Upper end of the 95% interval; equal to `mean` when `n < 2`.
    pub high: f64,
    /// How many values the mean is over.
    pub n: usize,
}

impl MeanCi {
    /// Half the interval's width (0 when there is no interval).
    pub fn half_width(&self) -> f64 {
        (self.high - self.low) / 2.0
    }

    /// Whether an interval exists (at least two values).
    pub fn has_interval(&self) -> bool {
        self.n >= 2
    }
}

/// Mean and 95% t-interval of the finite values in `xs` (NaN and infinities are left out, so a
/// diverged seed does not poison the statistics); `None` when no finite value remains.
pub fn mean_ci95(xs: &[f64]) -> Option<MeanCi> {
    let finite: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let m = mean(&finite)?;
    let n = finite.len();
    let half = match (sample_std(&finite), t_quantile_975(n.saturating_sub(1))) {
        (Some(s), Some(t)) => t * s / (n as f64).sqrt(),
        _ => 0.0,
    };
    Some(MeanCi {
        mean: m,
        low: m - half,
        high: m + half,
        n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn mean_and_std_known_values() {
        let xs = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0];
        assert_eq!(mean(&xs), Some(5.0));
        // Population std is 2; the sample std is sqrt(32/7).
        assert!(close(
            sample_std(&xs).unwrap(),
            (32.0f64 / 7.0).sqrt(),
            1e-12
        ));
        assert_eq!(mean(&[]), None);
        assert_eq!(sample_std(&[1.0]), None);
    }

    #[test]
    fn t_quantiles_match_tables() {
        // Reference values from standard t tables (two-sided 95%).
        let known = [
            (1, 12.706),
            (2, 4.303),
            (4, 2.776),
            (9, 2.262),
            (29, 2.045),
            (40, 2.021),
            (60, 2.000),
            (120, 1.980),
            (1000, 1.962),
        ];
        for (df, t) in known {
            let got = t_quantile_975(df).unwrap();
            assert!(close(got, t, 6e-4), "df {df}: got {got}, table {t}");
        }
        assert_eq!(t_quantile_975(0), None);
        // Monotone decreasing towards the normal quantile across the table/formula seam.
        for df in 1..200 {
            assert!(t_quantile_975(df).unwrap() > t_quantile_975(df + 1).unwrap());
        }
    }

    #[test]
    fn ci_known_values() {
        // Two values 1 and 3: mean 2, s = sqrt(2), half width = 12.706 * sqrt(2)/sqrt(2).
        let ci = mean_ci95(&[1.0, 3.0]).unwrap();
        assert!(close(ci.mean, 2.0, 1e-12));
        assert!(close(ci.half_width(), 12.706_204, 1e-6));
        // Five values 1..=5: mean 3, s = sqrt(2.5), half = 2.776445 * sqrt(2.5)/sqrt(5).
        let ci = mean_ci95(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        assert!(close(ci.half_width(), 2.776_445 * (0.5f64).sqrt(), 1e-9));
        assert!(close(ci.low, 3.0 - ci.half_width(), 1e-12));
        // One value: no interval.
        let one = mean_ci95(&[7.0]).unwrap();
        assert!(!one.has_interval());
        assert_eq!((one.low, one.high), (7.0, 7.0));
        // NaN is left out rather than propagated.
        let ci = mean_ci95(&[f64::NAN, 1.0, 3.0]).unwrap();
        assert_eq!(ci.n, 2);
        assert!(close(ci.mean, 2.0, 1e-12));
        assert!(mean_ci95(&[f64::NAN]).is_none());
    }
}
