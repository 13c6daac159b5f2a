//! Time per generation (ask + tell, objective excluded) for full and separable covariance.
//!
//! `cargo run -p cmaes --release --example cmaes_bench [n ...]` (default n = 100 1000 2680; the
//! study's controllers have 2 312 and 2 680 parameters). For each n, mode and λ (the default
//! 4 + ⌊3 ln n⌋ and the study's 3) it runs enough generations to include at least one lazy
//! eigendecomposition and prints the median generation (no decomposition), the slowest
//! (with one) and the mean over the run (the amortised cost).

use std::time::Instant;

use cmaes::functions::sphere;
use cmaes::{Cmaes, CmaesConfig, CovarianceMode, Direction};

fn main() {
    let dims: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let dims = if dims.is_empty() {
        vec![100, 1000, 2680]
    } else {
        dims
    };
    println!(
        "{:>5} {:>10} {:>4} {:>6} {:>12} {:>12} {:>12}",
        "n", "mode", "λ", "gens", "median ms", "max ms", "mean ms"
    );
    for &n in &dims {
        for mode in [CovarianceMode::Separable, CovarianceMode::Full] {
            for popsize in [None, Some(3)] {
                bench(n, mode, popsize);
            }
        }
    }
}

fn bench(n: usize, mode: CovarianceMode, popsize: Option<usize>) {
    let config = CmaesConfig {
        mode,
        popsize,
        direction: Direction::Minimize,
        ..Default::default()
    };
    let Ok(mut es) = Cmaes::new(&vec![1.0; n], config) else {
        return;
    };
    // Enough generations for one eigendecomposition in full mode (gap λ/((c1+cμ) n 10)
    // evaluations), capped so that a run stays short.
    let generations = match mode {
        CovarianceMode::Full => eigen_gap_generations(&es).clamp(10, 200),
        _ => 50,
    };
    let mut times_ms = Vec::with_capacity(generations);
    for _ in 0..generations {
        let start = Instant::now();
        let candidates = es.ask();
        let ask = start.elapsed();
        let fitness: Vec<f64> = candidates.iter().map(|x| sphere(x)).collect();
        let start = Instant::now();
        es.tell(&candidates, &fitness).expect("own candidates");
        times_ms.push((ask + start.elapsed()).as_secs_f64() * 1e3);
    }
    let mean = times_ms.iter().sum::<f64>() / times_ms.len() as f64;
    let mut sorted = times_ms.clone();
    sorted.sort_by(f64::total_cmp);
    println!(
        "{n:>5} {:>10} {:>4} {generations:>6} {:>12.3} {:>12.3} {:>12.3}",
        format!("{mode:?}"),
        es.popsize(),
        sorted[sorted.len() / 2],
        sorted[sorted.len() - 1],
        mean
    );
}

/// Generations between two eigendecompositions, plus one, from the tutorial's formula.
fn eigen_gap_generations(es: &Cmaes) -> usize {
    let n = es.dim() as f64;
    let lambda = es.popsize() as f64;
    let mu = es.popsize() / 2;
    let raw: Vec<f64> = (1..=mu)
        .map(|i| ((lambda + 1.0) / 2.0).ln() - (i as f64).ln())
        .collect();
    let sum: f64 = raw.iter().sum();
    let mu_eff = sum * sum / raw.iter().map(|w| w * w).sum::<f64>();
    let c1 = 2.0 / ((n + 1.3).powi(2) + mu_eff);
    let cmu = (1.0 - c1).min(2.0 * (mu_eff - 2.0 + 1.0 / mu_eff) / ((n + 2.0).powi(2) + mu_eff));
    let gap_evals = lambda / ((c1 + cmu) * n * 10.0);
    (gap_evals / lambda).ceil() as usize + 2
}
