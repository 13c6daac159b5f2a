//! Evaluations to reach f < 1e-8 on the standard test functions, over many seeds.
//! `cargo run -p cmaes --release --example convergence [seeds]`

use cmaes::functions::{ellipsoid, rastrigin, rosenbrock, sphere};
use cmaes::{CmaesConfig, CovarianceMode, Direction, IpopConfig, StopConfig, ipop, minimize};

type Problem = (&'static str, fn(&[f64]) -> f64, usize, f64, f64);

fn main() {
    let seeds: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let problems: [Problem; 6] = [
        ("sphere", sphere, 10, 1.0, 0.5),
        ("ellipsoid1e6", |x| ellipsoid(x, 1e6), 10, 1.0, 0.5),
        ("rosenbrock", rosenbrock, 10, 0.0, 0.5),
        ("sphere", sphere, 30, 1.0, 0.5),
        ("ellipsoid1e6", |x| ellipsoid(x, 1e6), 30, 1.0, 0.5),
        ("rosenbrock", rosenbrock, 30, 0.0, 0.5),
    ];
    for (name, f, n, x0, sigma0) in problems.into_iter().take(if seeds > 5 { 6 } else { 0 }) {
        let mut evals = Vec::new();
        let mut failures = 0;
        for seed in 0..seeds {
            for elitism in [false, true] {
                let config = config(seed, sigma0, elitism, CovarianceMode::Full);
                let out = minimize(f, &vec![x0; n], config, 1_000_000).expect("runs");
                if out.best_f < 1e-8 {
                    evals.push((elitism, out.evaluations));
                } else {
                    failures += 1;
                }
            }
        }
        for elitism in [false, true] {
            let mut e: Vec<u64> = evals
                .iter()
                .filter(|v| v.0 == elitism)
                .map(|v| v.1)
                .collect();
            e.sort_unstable();
            if e.is_empty() {
                continue;
            }
            println!(
                "{name:>13} n={n:<3} elitism={elitism:<5} evals to 1e-8: min {} median {} max {} ({} fails total)",
                e[0],
                e[e.len() / 2],
                e[e.len() - 1],
                failures
            );
        }
    }
    for n in [10, 30] {
        let mut evals = Vec::new();
        for seed in 0..seeds.min(5) {
            let config = CmaesConfig {
                direction: Direction::Minimize,
                ..config(seed, 2.0, false, CovarianceMode::Full)
            };
            let out = ipop(
                rastrigin,
                &vec![2.5; n],
                config,
                &IpopConfig::default(),
                2_000_000,
            )
            .expect("runs");
            evals.push((out.evaluations, out.best_f, out.popsizes.len()));
        }
        println!("rastrigin n={n} IPOP: (evals, best, runs) {evals:?}");
    }
    let n = 1000;
    let config = config(0, 0.5, false, CovarianceMode::Separable);
    let scales: Vec<f64> = (0..n)
        .map(|i| 1e6f64.powf(i as f64 / (n - 1) as f64))
        .collect();
    let f = |x: &[f64]| x.iter().zip(&scales).map(|(v, s)| s * v * v).sum::<f64>();
    let start = std::time::Instant::now();
    let out = minimize(f, &vec![1.0; n], config, 10_000_000).expect("runs");
    println!("({:.1} s)", start.elapsed().as_secs_f64());
    println!(
        "sep ellipsoid1e6 n={n}: evals {} best {:e} stop {:?}",
        out.evaluations, out.best_f, out.stop
    );
}

fn config(seed: u64, sigma0: f64, elitism: bool, mode: CovarianceMode) -> CmaesConfig {
    CmaesConfig {
        sigma0,
        elitism,
        seed,
        mode,
        stop: StopConfig {
            target_fitness: Some(1e-8),
            ..Default::default()
        },
        ..Default::default()
    }
}
