//! Standard test functions (minimum 0) used by the tests, the examples and the benchmark.

/// Sphere Σ x_i²; optimum 0 at the origin.
pub fn sphere(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum()
}

/// Ellipsoid Σ condition^{i/(n−1)} x_i²: axis scales spread log-uniformly so that the Hessian
/// has condition number `condition`; optimum 0 at the origin.
pub fn ellipsoid(x: &[f64], condition: f64) -> f64 {
    let n = x.len();
    if n == 1 {
        return x[0] * x[0];
    }
    x.iter()
        .enumerate()
        .map(|(i, v)| condition.powf(i as f64 / (n - 1) as f64) * v * v)
        .sum()
}

/// Rosenbrock Σ 100 (x_{i+1} − x_i²)² + (1 − x_i)²; optimum 0 at (1, …, 1).
pub fn rosenbrock(x: &[f64]) -> f64 {
    x.windows(2)
        .map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2))
        .sum()
}

/// Rastrigin 10 n + Σ x_i² − 10 cos(2π x_i): highly multimodal; optimum 0 at the origin.
pub fn rastrigin(x: &[f64]) -> f64 {
    10.0 * x.len() as f64
        + x.iter()
            .map(|v| v * v - 10.0 * (2.0 * std::f64::consts::PI * v).cos())
            .sum::<f64>()
}
