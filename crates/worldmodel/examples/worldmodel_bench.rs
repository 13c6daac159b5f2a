//! Throughput of V, M and C on synthetic data, printed as JSON.
//!
//! `cargo run -p worldmodel --release --example worldmodel_bench -- [device] [threads]`
//! (device `cpu` by default; threads default to rayon's choice).

use worldmodel::{BenchConfig, bench_models, parse_device};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let device = parse_device(args.first().map(String::as_str).unwrap_or("cpu"))?;
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(t) = args.get(1) {
        pool = pool.num_threads(t.parse()?);
    }
    let report = pool
        .build()?
        .install(|| bench_models(&BenchConfig::default(), &device))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
