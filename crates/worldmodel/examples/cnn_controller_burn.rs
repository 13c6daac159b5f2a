//! The CNN controller's forward pass at batch 1: plain Rust ([`CnnController`]) against the
//! same layers in burn on the Flex backend, to justify the plain-Rust implementation.
//!
//! `cargo run -p worldmodel --release --example cnn_controller_burn -- [steps]`

use burn::nn::LinearConfig;
use burn::nn::conv::Conv2dConfig;
use burn::nn::pool::MaxPool2dConfig;
use burn::tensor::Device;
use burn::tensor::activation::{relu, tanh};
use std::time::Instant;
use worldmodel::bench::synthetic_images;
use worldmodel::images_to_tensor;
use worldmodel::{CnnController, CnnControllerConfig};

fn main() {
    let steps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let device = Device::flex();
    let image = synthetic_images(1, 0);

    let rust = CnnController::random(CnnControllerConfig::default(), 0).expect("valid config");
    let t = Instant::now();
    for _ in 0..steps {
        std::hint::black_box(rust.act(&image).expect("64x64x3 image"));
    }
    let rust_us = t.elapsed().as_secs_f64() * 1e6 / steps as f64;

    let conv1 = Conv2dConfig::new([3, 8], [5, 5])
        .with_stride([2, 2])
        .init(&device);
    let conv2 = Conv2dConfig::new([8, 8], [3, 3]).init(&device);
    let pool = MaxPool2dConfig::new([2, 2]).with_strides([2, 2]).init();
    let linear = LinearConfig::new(288, 8).init(&device);
    let forward = || {
        let x = images_to_tensor(&image, None, &device);
        let x = pool.forward(relu(conv1.forward(x)));
        let x = pool.forward(relu(conv2.forward(x)));
        let y = tanh(linear.forward(x.reshape([1, 288])));
        y.into_data()
    };
    let _ = forward();
    let t = Instant::now();
    for _ in 0..steps {
        std::hint::black_box(forward());
    }
    let burn_us = t.elapsed().as_secs_f64() * 1e6 / steps as f64;
    println!(
        "cnn controller step at batch 1: plain Rust {rust_us:.1} us, burn Flex {burn_us:.1} us"
    );
}
