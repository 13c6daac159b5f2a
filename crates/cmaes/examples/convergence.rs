//! Evaluations to reach f < 1e-8 against pycma 4.6 with default options.
//!
//! `cargo run -p cmaes --release --example convergence [-- OPTIONS]`
//!
//! For every problem: seeds 1–10, x0 = 3·1, σ0 = 2, default λ = 4 + ⌊3 ln n⌋, no elitism (as
//! in pycma), everything else at its default. It prints the median number of evaluations to
//! f < 1e-8 (a run that never gets there counts as worse than every run that does), the
//! number of such failures, pycma 4.6's median for the same setting and the ratio. IPOP
//! Rastrigin uses [`cmaes::ipop`] (9 restarts, λ doubled each time), like pycma's
//! `cma.fmin(..., restarts=9, incpopsize=2)`.
//!
//! Options:
//! - `--seeds N`: seeds 1..=N (default 10; the pycma figures are for 10).
//! - `--only NAME`: only the problems whose name contains NAME (e.g. `ellipsoid`).
//! - `--no-ipop30`: skip IPOP Rastrigin in 30-D (the slowest entry).
//! - `--config JSON`: a partial `CmaesConfig` merged over the defaults above, e.g.
//!   `--config '{"active": false}'`.
//! - `--runs`: also print every run's evaluation count.
//! - `--sep1000`: also time the separable model on the 1 000-D ellipsoid (x0 = 1, σ0 = 0.5).

use cmaes::functions::{rastrigin, rosenbrock, sphere};
use cmaes::{CmaesConfig, CovarianceMode, Direction, IpopConfig, StopConfig, ipop, minimize};

/// Medians of pycma 4.6 (default options, x0 = 3·1, σ0 = 2, seeds 1–10) to f < 1e-8.
const PYCMA: [(&str, usize, f64); 8] = [
    ("sphere", 10, 1_445.0),
    ("sphere", 30, 4_116.0),
    ("ellipsoid", 10, 4_275.0),
    ("ellipsoid", 30, 27_391.0),
    ("rosenbrock", 10, 5_405.0),
    ("rosenbrock", 30, 35_749.0),
    ("ipop-rastrigin", 10, 75_035.0),
    ("ipop-rastrigin", 30, 821_128.0),
];

struct Options {
    seeds: u64,
    only: Option<String>,
    ipop30: bool,
    overrides: serde_json::Value,
    runs: bool,
    sep1000: bool,
}

fn parse_options() -> Options {
    let mut options = Options {
        seeds: 10,
        only: None,
        ipop30: true,
        overrides: serde_json::json!({}),
        runs: false,
        sep1000: false,
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |what: &str| args.next().unwrap_or_else(|| panic!("{arg} needs {what}"));
        match arg.as_str() {
            "--seeds" => options.seeds = value("a number").parse().expect("--seeds N"),
            "--only" => options.only = Some(value("a name")),
            "--no-ipop30" => options.ipop30 = false,
            "--config" => {
                options.overrides = serde_json::from_str(&value("JSON")).expect("--config JSON")
            }
            "--runs" => options.runs = true,
            "--sep1000" => options.sep1000 = true,
            other => panic!("unknown option {other}"),
        }
    }
    options
}

/// The benchmark configuration: flat defaults except the fixed protocol, then the overrides.
fn config(seed: u64, overrides: &serde_json::Value) -> CmaesConfig {
    let base = CmaesConfig {
        sigma0: 2.0,
        elitism: false,
        mode: CovarianceMode::Full,
        direction: Direction::Minimize,
        seed,
        stop: StopConfig {
            target_fitness: Some(1e-8),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut json = serde_json::to_value(base).expect("config serialises");
    if let (Some(target), Some(source)) = (json.as_object_mut(), overrides.as_object()) {
        for (key, value) in source {
            target.insert(key.clone(), value.clone());
        }
    }
    let mut config: CmaesConfig = serde_json::from_value(json).expect("valid --config");
    config.seed = seed;
    config
}

/// Ellipsoid Σ 1e6^{i/(n−1)} x_i² (pycma's `felli`) with precomputed axis weights.
fn ellipsoid(n: usize) -> impl Fn(&[f64]) -> f64 {
    let scales: Vec<f64> = (0..n)
        .map(|i| 1e6f64.powf(i as f64 / (n - 1) as f64))
        .collect();
    move |x| x.iter().zip(&scales).map(|(v, s)| s * v * v).sum()
}

/// Median of the evaluation counts, failures (`None`) ranking above every success.
fn median(runs: &[Option<u64>]) -> Option<f64> {
    let mut sorted: Vec<f64> = runs
        .iter()
        .map(|r| r.map_or(f64::INFINITY, |e| e as f64))
        .collect();
    sorted.sort_by(f64::total_cmp);
    let k = sorted.len();
    let m = if k % 2 == 1 {
        sorted[k / 2]
    } else {
        0.5 * (sorted[k / 2 - 1] + sorted[k / 2])
    };
    m.is_finite().then_some(m)
}

fn main() {
    let options = parse_options();
    let wanted = |name: &str| options.only.as_ref().is_none_or(|o| name.contains(o));
    println!(
        "x0 = 3·1, σ0 = 2, default λ, no elitism, seeds 1–{}, overrides {}",
        options.seeds, options.overrides
    );
    println!(
        "{:<15} {:>3} {:>10} {:>6} {:>10} {:>7}",
        "function", "n", "ours", "fails", "pycma 4.6", "ratio"
    );
    for (name, n, reference) in PYCMA {
        if !wanted(name) || (name == "ipop-rastrigin" && n == 30 && !options.ipop30) {
            continue;
        }
        let start = std::time::Instant::now();
        let runs: Vec<Option<u64>> = (1..=options.seeds)
            .map(|seed| {
                let config = config(seed, &options.overrides);
                let x0 = vec![3.0; n];
                let out = match name {
                    "sphere" => minimize(sphere, &x0, config, 1_000_000),
                    "ellipsoid" => minimize(ellipsoid(n), &x0, config, 1_000_000),
                    "rosenbrock" => minimize(rosenbrock, &x0, config, 1_000_000),
                    "ipop-rastrigin" => {
                        ipop(rastrigin, &x0, config, &IpopConfig::default(), 5_000_000)
                    }
                    _ => unreachable!(),
                }
                .expect("runs");
                (out.best_f < 1e-8).then_some(out.evaluations)
            })
            .collect();
        let fails = runs.iter().filter(|r| r.is_none()).count();
        let ours = median(&runs);
        let shown = ours.map_or("—".to_string(), |m| format!("{m:.0}"));
        let ratio = ours.map_or("—".to_string(), |m| format!("{:.3}", m / reference));
        println!(
            "{name:<15} {n:>3} {shown:>10} {fails:>6} {reference:>10.0} {ratio:>7}   ({:.1} s)",
            start.elapsed().as_secs_f64()
        );
        if options.runs {
            println!("    runs: {runs:?}");
        }
    }
    if options.sep1000 {
        let n = 1000;
        let config = CmaesConfig {
            sigma0: 0.5,
            mode: CovarianceMode::Separable,
            ..config(0, &options.overrides)
        };
        let start = std::time::Instant::now();
        let out = minimize(ellipsoid(n), &vec![1.0; n], config, 10_000_000).expect("runs");
        println!(
            "separable ellipsoid n={n} (x0 = 1, σ0 = 0.5, seed 0): {} evaluations, f {:e}, \
             {:?} ({:.1} s)",
            out.evaluations,
            out.best_f,
            out.stop,
            start.elapsed().as_secs_f64()
        );
    }
}
