//! Small-sample statistics for the report: mean, sample standard deviation, the 95%
//! Student-t confidence interval of a mean, the 95% Welch interval of a difference of two
//! means, and how many seeds would make such an interval narrow enough to decide.
//!
//! Runs have few seeds (2–5) and few candidates per generation (3–10), so the intervals use
//! the t quantile for the actual degrees of freedom, not the normal 1.96; Welch's degrees of
//! freedom are not whole numbers, so the quantile is computed for any real df
//! ([`t_quantile_975_real`]) by inverting Student's t distribution function (a regularised
//! incomplete beta function).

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
        _ => Some(cornish_fisher_975(df as f64)),
    }
}

/// The Cornish–Fisher expansion of the t 0.975 quantile around the normal one, to 1/df³.
fn cornish_fisher_975(df: f64) -> f64 {
    let z = Z975;
    let g1 = (z.powi(3) + z) / 4.0;
    let g2 = (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / 96.0;
    let g3 = (3.0 * z.powi(7) + 19.0 * z.powi(5) + 17.0 * z.powi(3) - 15.0 * z) / 384.0;
    z + g1 / df + g2 / (df * df) + g3 / (df * df * df)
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

/// ln Γ(x) for x > 0 (Lanczos approximation, g = 7, 9 terms; relative error about 1e-15).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 − x) = π / sin(πx).
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let t = x + G + 0.5;
    let sum = C[1..]
        .iter()
        .enumerate()
        .fold(C[0], |acc, (i, c)| acc + c / (x + i as f64 + 1.0));
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + sum.ln()
}

/// Below this a Lentz denominator counts as zero and is replaced by it.
const TINY: f64 = 1e-300;

/// One step of the modified Lentz recurrence with partial numerator `aa`: the new (c, d),
/// each denominator kept away from zero.
fn lentz_step(aa: f64, c: f64, d: f64) -> (f64, f64) {
    let away_from_zero = |v: f64| if v.abs() < TINY { TINY } else { v };
    let c = away_from_zero(1.0 + aa / c);
    let d = 1.0 / away_from_zero(1.0 + aa * d);
    (c, d)
}

/// The continued fraction of the incomplete beta function (modified Lentz's method).
fn beta_continued_fraction(a: f64, b: f64, x: f64) -> f64 {
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=300 {
        let m = f64::from(m);
        let m2 = 2.0 * m;
        // Even step.
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        (c, d) = lentz_step(aa, c, d);
        h *= d * c;
        // Odd step.
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        (c, d) = lentz_step(aa, c, d);
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// The regularised incomplete beta function I_x(a, b), for a, b > 0 and x in [0, 1].
fn incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_continued_fraction(a, b, x) / a
    } else {
        1.0 - front * beta_continued_fraction(b, a, 1.0 - x) / b
    }
}

/// The 0.975 quantile of Student's t for any real `df` > 0 (Welch's degrees of freedom are
/// rarely whole). It solves P(|T| ≥ t) = I_{df/(df+t²)}(df/2, 1/2) = 0.05 for t by bisection
/// on x = df/(df + t²) (the left side grows with x), to about 1e-12; above df = 10⁴ it uses
/// the Cornish–Fisher expansion of [`t_quantile_975`]; the normal quantile for an infinite
/// df. `None` for df ≤ 0 or NaN.
pub fn t_quantile_975_real(df: f64) -> Option<f64> {
    if df.is_nan() || df <= 0.0 {
        return None;
    }
    if df > 1e4 {
        return Some(cornish_fisher_975(df));
    }
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if incomplete_beta(df / 2.0, 0.5, mid) < 0.05 {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-17 {
            break;
        }
    }
    let x = 0.5 * (lo + hi);
    Some((df * (1.0 - x) / x).sqrt())
}

/// The difference of two means, A − B, with its two-sided 95% Welch interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiffCi {
    /// mean(A) − mean(B).
    pub diff: f64,
    /// Lower end of the 95% interval.
    pub low: f64,
    /// Upper end of the 95% interval.
    pub high: f64,
    /// The Welch–Satterthwaite degrees of freedom (n_a + n_b − 2 when both spreads are 0).
    pub df: f64,
    /// The standard error of the difference, √(s_a²/n_a + s_b²/n_b).
    pub se: f64,
    /// Values of A used.
    pub n_a: usize,
    /// Values of B used.
    pub n_b: usize,
}

impl DiffCi {
    /// Half the interval's width.
    pub fn half_width(&self) -> f64 {
        (self.high - self.low) / 2.0
    }
}

fn finite(xs: &[f64]) -> Vec<f64> {
    xs.iter().copied().filter(|x| x.is_finite()).collect()
}

/// mean(a) − mean(b) with its 95% Welch interval: d ± t_{0.975, ν} · se, where
/// se² = s_a²/n_a + s_b²/n_b and ν = se⁴ / ((s_a²/n_a)²/(n_a − 1) + (s_b²/n_b)²/(n_b − 1))
/// (Welch–Satterthwaite). Non-finite values are left out, as in [`mean_ci95`]. `None` when
/// either side has fewer than two finite values (no spread, so no interval).
pub fn welch_diff_ci95(a: &[f64], b: &[f64]) -> Option<DiffCi> {
    let (a, b) = (finite(a), finite(b));
    let (na, nb) = (a.len(), b.len());
    if na < 2 || nb < 2 {
        return None;
    }
    let (sa, sb) = (sample_std(&a)?, sample_std(&b)?);
    let (va, vb) = (sa * sa / na as f64, sb * sb / nb as f64);
    let se = (va + vb).sqrt();
    let df = if va + vb > 0.0 {
        (va + vb).powi(2) / (va * va / (na - 1) as f64 + vb * vb / (nb - 1) as f64)
    } else {
        (na + nb - 2) as f64
    };
    let diff = mean(&a)? - mean(&b)?;
    let half = t_quantile_975_real(df)? * se;
    Some(DiffCi {
        diff,
        low: diff - half,
        high: diff + half,
        df,
        se,
        n_a: na,
        n_b: nb,
    })
}

/// The smallest number of seeds n per side (2 ≤ n ≤ `max_n`) at which the 95% Welch
/// interval of a difference of two means, each over n values with standard deviations
/// `sd_a` and `sd_b`, would be narrower than `gap`: t_{0.975, ν_n} · s_p · √(2/n) < gap, where
/// s_p = √((sd_a² + sd_b²)/2) is the pooled standard deviation of two samples of equal size and
/// ν_n = (n − 1)(sd_a² + sd_b²)² / (sd_a⁴ + sd_b⁴) their Welch–Satterthwaite degrees of freedom
/// (2n − 2 when the spreads are equal). With the spreads observed at n seeds each this gives
/// back the observed interval, so the answer is consistent with [`welch_diff_ci95`].
/// `Some(2)` when both spreads are 0 and `gap` is positive; `None` when `gap` ≤ 0, a value is
/// negative or not finite, or no n ≤ `max_n` suffices.
pub fn seeds_needed(gap: f64, sd_a: f64, sd_b: f64, max_n: usize) -> Option<usize> {
    let valid = |x: f64| x.is_finite() && x >= 0.0;
    if !(gap.is_finite() && gap > 0.0 && valid(sd_a) && valid(sd_b)) || max_n < 2 {
        return None;
    }
    let (va, vb) = (sd_a * sd_a, sd_b * sd_b);
    if va + vb == 0.0 {
        return Some(2);
    }
    let narrow_enough = |n: usize| {
        let df = (n - 1) as f64 * (va + vb).powi(2) / (va * va + vb * vb);
        t_quantile_975_real(df).is_some_and(|t| t * ((va + vb) / n as f64).sqrt() < gap)
    };
    if !narrow_enough(max_n) {
        return None;
    }
    // The half-width falls as n grows (both t and 1/√n do): bisect for the first n that fits.
    let (mut lo, mut hi) = (1, max_n);
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if narrow_enough(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(hi)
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

    /// P(|T| < t) for Student's t with `df` degrees of freedom, by Simpson's rule on
    /// ∫₀^{atan(t/√df)} cos^{df−1}θ dθ / ∫₀^{π/2} cos^{df−1}θ dθ (the substitution
    /// x = √df tan θ); independent of the incomplete beta function in the code.
    fn two_sided_mass(t: f64, df: f64) -> f64 {
        let simpson = |b: f64| {
            let n = 20_000;
            let h = b / n as f64;
            let f = |th: f64| th.cos().powf(df - 1.0);
            let mut s = f(0.0) + f(b);
            for i in 1..n {
                s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(i as f64 * h);
            }
            s * h / 3.0
        };
        simpson((t / df.sqrt()).atan()) / simpson(std::f64::consts::FRAC_PI_2)
    }

    #[test]
    fn real_df_quantile_matches_closed_forms_tables_and_integration() {
        // df = 1 (Cauchy): tan(0.475 π); df = 2: t = 0.95 √2 / √(1 − 0.95²).
        let cauchy = (0.475 * std::f64::consts::PI).tan();
        assert!(close(t_quantile_975_real(1.0).unwrap(), cauchy, 1e-9));
        let two = 0.95 * 2f64.sqrt() / (1.0 - 0.95f64 * 0.95).sqrt();
        assert!(close(t_quantile_975_real(2.0).unwrap(), two, 1e-9));
        // Whole df agree with the table.
        for df in 1..=30 {
            let got = t_quantile_975_real(df as f64).unwrap();
            assert!(close(got, T975[df - 1], 2e-6), "df {df}: {got}");
        }
        // Fractional df: the probability mass inside ±t, integrated numerically here, is 95%
        // (Simpson's rule is accurate for df ≥ 2; below, cos^{df−1} is singular at π/2).
        for df in [2.5, 3.7, 7.25, 24.988_529] {
            let t = t_quantile_975_real(df).unwrap();
            assert!(close(two_sided_mass(t, df), 0.95, 1e-7), "df {df}: t {t}");
        }
        // And against quantiles computed elsewhere (Python: the same integral over the exact
        // normaliser √π/2 · Γ(df/2)/Γ((df+1)/2), bisection), down to df = 1.3 (Welch's df is
        // never below 1).
        for (df, want) in [
            (1.3, 7.500_529_325_562_448),
            (1.898_876_404_494_382, 4.529_865_829_753_103),
            (2.5, 3.574_654_842_003_789),
            (3.7, 2.867_520_707_191_170_4),
            (7.25, 2.348_194_849_105_386_3),
        ] {
            let t = t_quantile_975_real(df).unwrap();
            assert!(close(t / want, 1.0, 1e-9), "df {df}: {t} vs {want}");
        }
        // Decreasing in df, continuous across the switch to the expansion.
        let mut prev = f64::INFINITY;
        for k in 1..400 {
            let t = t_quantile_975_real(0.5 * k as f64).unwrap();
            assert!(t < prev);
            prev = t;
        }
        let (below, above) = (
            t_quantile_975_real(1e4).unwrap(),
            t_quantile_975_real(1.0001e4).unwrap(),
        );
        assert!(close(below, above, 1e-6));
        assert!(close(
            t_quantile_975_real(f64::INFINITY).unwrap(),
            Z975,
            1e-12
        ));
        assert_eq!(t_quantile_975_real(0.0), None);
        assert_eq!(t_quantile_975_real(-1.0), None);
        assert_eq!(t_quantile_975_real(f64::NAN), None);
    }

    #[test]
    fn welch_matches_a_textbook_example() {
        // Welch's t-test, Wikipedia, example 1: t = −2.46, ν = 24.99 (two samples of 15).
        let a1 = [
            27.5, 21.0, 19.0, 23.6, 17.0, 17.9, 16.9, 20.1, 21.9, 22.6, 23.1, 19.6, 19.0, 21.7,
            21.4,
        ];
        let a2 = [
            27.1, 22.0, 20.8, 23.4, 23.4, 23.5, 25.8, 22.0, 24.8, 20.2, 21.9, 22.1, 22.9, 20.5,
            24.4,
        ];
        let d = welch_diff_ci95(&a1, &a2).unwrap();
        assert!(close(d.diff, -2.166_666_666_666_67, 1e-9));
        assert!(close(d.diff / d.se, -2.46, 5e-3), "t = {}", d.diff / d.se);
        assert!(close(d.df, 24.988_529_290_231, 1e-9), "df {}", d.df);
        // Interval computed independently (Simpson integration of the t density, bisection):
        // t_{0.975, 24.9885} = 2.059_586_5, so −2.1667 ± 2.0596 × 0.882_424_51.
        assert!(close(d.se, 0.882_424_510_013_755, 1e-12));
        assert!(close(d.low, -3.984_096_27, 1e-6), "{d:?}");
        assert!(close(d.high, -0.349_237_06, 1e-6), "{d:?}");
        assert_eq!((d.n_a, d.n_b), (15, 15));
    }

    #[test]
    fn welch_small_samples_and_degenerate_inputs() {
        // Three and two seeds; by hand: s_a² = 0.0016333, s_b² = 0.00245,
        // se = √(0.0016333/3 + 0.00245/2) = 0.042065, ν = 1.89888, t_{0.975, ν} = 4.52987.
        let d = welch_diff_ci95(&[0.61, 0.58, 0.66], &[0.40, 0.47]).unwrap();
        assert!(close(d.diff, 0.181_666_666_666_67, 1e-12));
        assert!(close(d.se, 0.042_064_764_880_413, 1e-12));
        assert!(close(d.df, 1.898_876_404_494_38, 1e-9));
        assert!(close(d.low, -0.008_881_074, 1e-6), "{d:?}");
        assert!(close(d.high, 0.372_214_407, 1e-6), "{d:?}");
        // Equal variances and sizes: ν = 2n − 2, the pooled t interval.
        let d = welch_diff_ci95(&[1.0, 2.0, 3.0], &[2.0, 3.0, 4.0]).unwrap();
        assert!(close(d.df, 4.0, 1e-12));
        assert!(close(d.half_width(), T975[3] * (2.0f64 / 3.0).sqrt(), 1e-6));
        // No spread at all: a zero-width interval at the difference.
        let d = welch_diff_ci95(&[1.0, 1.0], &[0.5, 0.5, 0.5]).unwrap();
        assert_eq!((d.low, d.diff, d.high), (0.5, 0.5, 0.5));
        // Too few values, NaN left out.
        assert!(welch_diff_ci95(&[1.0], &[1.0, 2.0]).is_none());
        assert!(welch_diff_ci95(&[1.0, f64::NAN], &[1.0, 2.0]).is_none());
        assert!(welch_diff_ci95(&[], &[]).is_none());
        let d = welch_diff_ci95(&[1.0, 3.0, f64::NAN], &[0.0, 2.0]).unwrap();
        assert_eq!(d.n_a, 2);
        assert!(close(d.diff, 1.0, 1e-12));
    }

    #[test]
    fn seeds_needed_follows_its_definition() {
        // Equal spreads 0.1, gap 0.1: df = 2n − 2 and s_p = 0.1. From the t table, n = 9 gives
        // t_16 · 0.1 · √(2/9) = 2.119905 · 0.047140 = 0.099933 < 0.1 and n = 8 gives
        // t_14 · 0.1 · 0.5 = 0.107239 ≥ 0.1. So 9.
        assert_eq!(seeds_needed(0.1, 0.1, 0.1, 1000), Some(9));
        // One spread 0.1, the other 0: df = n − 1, s_p · √(2/n) = 0.1/√n. n = 7 gives
        // t_6 · 0.1/√7 = 2.446912 · 0.037796 = 0.092484 < 0.1; n = 6 gives
        // t_5 · 0.1/√6 = 2.570582 · 0.040825 = 0.104944. So 7, either way round.
        assert_eq!(seeds_needed(0.1, 0.1, 0.0, 1000), Some(7));
        assert_eq!(seeds_needed(0.1, 0.0, 0.1, 1000), Some(7));
        // A four times smaller gap needs about sixteen times the seeds: check the definition.
        let n = seeds_needed(0.025, 0.1, 0.1, 1000).unwrap();
        let half = |n: usize| t_quantile_975(2 * n - 2).unwrap() * 0.1 * (2.0 / n as f64).sqrt();
        assert!(half(n) < 0.025 && half(n - 1) >= 0.025, "n = {n}");
        assert!((120..=130).contains(&n), "n = {n}");
        // At the observed size, the observed spreads give back the observed interval.
        let (a, b) = ([0.50, 0.70, 0.60, 0.65], [0.55, 0.65, 0.45, 0.30]);
        let d = welch_diff_ci95(&a, &b).unwrap();
        let (sa, sb) = (sample_std(&a).unwrap(), sample_std(&b).unwrap());
        let n = seeds_needed(d.diff.abs(), sa, sb, 1000).unwrap();
        assert!(d.low < 0.0 && n > 4, "{d:?}, n = {n}");
        assert_eq!(seeds_needed(0.1, 0.0, 0.0, 1000), Some(2));
        assert_eq!(seeds_needed(0.0, 0.1, 0.1, 1000), None);
        assert_eq!(seeds_needed(-0.1, 0.1, 0.1, 1000), None);
        assert_eq!(seeds_needed(1e-9, 1.0, 1.0, 1000), None);
        assert_eq!(seeds_needed(f64::NAN, 1.0, 1.0, 1000), None);
        assert_eq!(seeds_needed(0.1, -1.0, 1.0, 1000), None);
    }
}
