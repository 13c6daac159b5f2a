//! Host-side, seeded weight initialisation.
//!
//! burn's initialisers draw from the backend's global random state, which other threads (and
//! other tests) share. Every parameter here is drawn from a `ChaCha8Rng` on the host instead,
//! so a seed gives the same weights whatever the backend or thread count.

use burn::module::Param;
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// `n` values uniform in `[-bound, bound)`.
pub(crate) fn uniform(rng: &mut ChaCha8Rng, n: usize, bound: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-bound..bound)).collect()
}

/// A trainable parameter from host values.
pub(crate) fn param<const D: usize>(
    values: Vec<f32>,
    shape: [usize; D],
    device: &Device,
) -> Param<Tensor<D>> {
    Param::from_data(TensorData::new(values, shape), device)
}

/// PyTorch's default initialisation of a layer: weights and biases uniform in
/// `±1/sqrt(fan_in)`.
pub(crate) fn torch_uniform<const D: usize>(
    rng: &mut ChaCha8Rng,
    shape: [usize; D],
    fan_in: usize,
    device: &Device,
) -> Param<Tensor<D>> {
    let n = shape.iter().product();
    let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
    param(uniform(rng, n, bound), shape, device)
}

/// A dense layer `din → dout` with PyTorch's default initialisation drawn from `rng`.
pub(crate) fn linear(rng: &mut ChaCha8Rng, din: usize, dout: usize, device: &Device) -> Linear {
    let mut l = LinearConfig::new(din, dout)
        .with_initializer(Initializer::Zeros)
        .init(device);
    l.weight = torch_uniform(rng, [din, dout], din, device);
    l.bias = Some(torch_uniform(rng, [dout], din, device));
    l
}
