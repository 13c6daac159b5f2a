//! `worldmodel`: V (convolutional VAE), M (MDN-RNN) and C (controllers), on burn with a
//! hand-written CPU backend.
//!
//! The three parts of Ha & Schmidhuber's World Models, trained separately, one directory or
//! file per role:
//! - [`vae`]: V, a convolutional VAE on 64 × 64 × 3 images ([`Vae`], [`train_vae`]), and its
//!   encoder for rollouts ([`VaeEncoder`]);
//! - [`mdrnn`]: M, an LSTM with a mixture-density head over the next state ([`Mdrnn`],
//!   [`train_mdrnn`]), plus a plain-Rust single-step copy for rollouts ([`MdrnnCell`]);
//! - [`controller`]: C, a linear and a small CNN controller in plain Rust, with their
//!   parameters as one flat vector for CMA-ES;
//! - [`data`]: what V and M are fed: the image layout ([`IMAGE_SIZE`], [`IMAGE_LEN`]), the
//!   holdout split, M's episodes and the [`Standardizer`] of keypoint states;
//! - [`dynamics`]: a learned cloth model, a mesh graph network over the particles
//!   ([`dynamics::GraphDynamics`], [`dynamics::train_dynamics`]), on the host backend;
//! - [`train`]: the one training loop of V and M (resume, per-epoch seeding, the plateau
//!   schedule and early stopping, best and last checkpoints, [`EpochProgress`]);
//! - `host`: the CPU backend: matrix products, V's (transposed) convolution and dense layers
//!   on channels-last host buffers, forward and backward, and the reordering of burn's
//!   weights into them.
//!
//! What runs where: the burn modules hold the weights (seeded initialisation, checkpoints)
//! and run on GPUs. On burn's CPU backend (the default) V and M bypass burn's tensors: V's
//! training step and held-out loss (`vae/train_step.rs`) and its encoder (`vae/encoder.rs`)
//! run the host layers; M's training step and held-out loss (`mdrnn/train_step.rs`) and its
//! rollout step (`mdrnn/cell.rs`) share one LSTM cell (`mdrnn/lstm.rs`) and one head layout
//! and mixture density (`mdrnn/head.rs`). Tests hold each host pass to burn's autodiff of
//! the module ([`Vae::forward`], [`Mdrnn::forward`]).
//!
//! Training uses [`adam::HostAdam`] (Adam fused into one host pass per parameter, about
//! twice as fast as burn's tensor-op Adam on the CPU) and writes resumable checkpoints
//! ([`checkpoint`]: safetensors + JSON sidecar).
//!
//! Tensors run on a burn 0.22 [`Device`] chosen at run time from a string ([`parse_device`]):
//! `cpu` (burn's pure-Rust Flex backend, the default build), `wgpu` / `wgpu:N` (feature
//! `wgpu`: Vulkan, Metal or DX12 GPUs), `cubecl-cpu` (feature `cubecl-cpu`) and `cuda:N`
//! (feature `cuda`). All randomness comes from explicit seeds
//! through `ChaCha8Rng`; weights are initialised on the host so they never depend on a
//! backend's global random state.

pub mod adam;
pub mod bench;
pub mod checkpoint;
pub mod controller;
pub mod data;
mod device;
pub mod dynamics;
mod error;
mod host;
mod init;
pub mod mdrnn;
pub mod train;
pub mod vae;

pub use bench::{BenchConfig, BenchReport, bench_models};
pub use burn::tensor::Device;
pub use checkpoint::CheckpointInfo;
pub use controller::{CnnController, CnnControllerConfig, LinearController};
pub use data::{
    CHANNELS, IMAGE_LEN, IMAGE_SIZE, SequenceEpisode, Standardizer, gather_images, holdout_split,
    images_to_tensor,
};
pub use device::{parse_device, training_device, wgpu_adapters};
pub use error::WmError;
/// Action dimension of the ClothFold task: (dx, dy, dz, pick) for each of the env's pickers.
pub use foldenv::ACTION_DIM;
pub use mdrnn::{
    LstmState, Mdrnn, MdrnnArch, MdrnnCell, MdrnnConfig, MdrnnMetrics, Mixture, OpenLoopError,
    gmm_nll, load_mdrnn, sample_next, save_mdrnn, train_mdrnn,
};
pub use train::EpochProgress;
pub use vae::{
    HostEncoder, ImageSource, Vae, VaeConfig, VaeEncoder, VaeMetrics, load_vae, save_vae,
    train_vae, train_vae_streaming,
};

/// Result type of this crate.
pub type Result<T> = std::result::Result<T, WmError>;

/// A test's scratch directory, `name-<pid>` under the system's temporary directory, removed
/// if an earlier run left it.
#[cfg(test)]
pub(crate) fn fresh_test_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Runs `f` in a rayon pool of `threads` threads (tests that results do not depend on it).
#[cfg(test)]
pub(crate) fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
        .install(f)
}
