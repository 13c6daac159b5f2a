//! Writes a synthetic run (all seven variants, two seeds, held-out evaluations) and its report,
//! to develop and look at the report without running the study.
//!
//! `cargo run -p report --release --example synthetic_report -- [RUN_DIR] [SEED] [N_SEEDS]`
//! (defaults: `target/synthetic-run`, seed 0, 2 seeds). Open `RUN_DIR/report/index.html`.

use std::path::PathBuf;

// Also used by the tests; the example needs only part of it.
#[allow(dead_code)]
#[path = "../tests/common/synthetic.rs"]
mod synthetic;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().unwrap_or_else(|| "target/synthetic-run".into()));
    let seed: u64 = match args.next() {
        Some(s) => s.parse()?,
        None => 0,
    };
    let n_seeds: u64 = match args.next() {
        Some(s) => s.parse()?,
        None => 2,
    };
    let spec = synthetic::SyntheticSpec {
        seeds: (0..n_seeds).collect(),
        ..Default::default()
    };
    synthetic::write_synthetic_run_with(&dir, seed, &spec)?;
    let out = report::write_report(&dir)?;
    println!("report: {}", out.index_html.display());
    println!("        {}", out.report_md.display());
    println!("        {}", out.summary_json.display());
    for f in &out.figures {
        println!("figure: {}", f.png.display());
    }
    for f in &out.findings {
        println!("finding: {} -> {}", f.title, f.verdict.label());
    }
    for n in &out.notes {
        println!("note: {n}");
    }
    Ok(())
}
