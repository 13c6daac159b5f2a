//! MDN-RNN training throughput at the default shape (32-d latent, 256 hidden, 5 Gaussians,
//! batch 16, 32 steps), for profiling: `perf record ./target/release/examples/profile_mdrnn`.
//!
//! `cargo run -p worldmodel --release --example profile_mdrnn -- [batches]`

use worldmodel::{BenchConfig, Device, bench_models};

fn main() {
    let batches: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let config = BenchConfig {
        vae_train_batches: 0,
        vae_batch_size: 1,
        vae_encode_images: 1,
        mdrnn_train_batches: batches,
        lstm_steps: 1,
        controller_steps: 1,
        cnn_controller_steps: 1,
        ..BenchConfig::default()
    };
    match bench_models(&config, &Device::flex()) {
        Ok(r) => println!("mdrnn training: {:.0} sequences/s", r.mdrnn_train_seq_per_s),
        Err(e) => eprintln!("{e}"),
    }
}
