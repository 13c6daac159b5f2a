//! `worldmodel`: V (convolutional VAE), M (MDN-RNN) and C (controllers), on burn.
//!
//! The three parts of Ha & Schmidhuber's World Models, trained separately:
//! - [`vae`]: V, a convolutional VAE on 64 × 64 × 3 images ([`Vae`], [`train_vae`]);
//! - [`mdrnn`]: M, an LSTM with a mixture-density head over the next state ([`Mdrnn`],
//!   [`train_mdrnn`]), plus a plain-Rust single-step copy for rollouts ([`MdrnnCell`]);
//! - [`controller`]: C, a linear and a small CNN controller in plain Rust, with their
//!   parameters as one flat vector for CMA-ES.
//!
//! Training uses [`adam::HostAdam`] (Adam fused into one host pass per parameter, about
//! twice as fast as burn's tensor-op Adam on the CPU) and writes resumable checkpoints
//! ([`checkpoint`]: safetensors + JSON sidecar).
//!
//! Tensors run on a burn 0.22 [`Device`] chosen at run time from a string ([`parse_device`]):
//! `cpu` (burn's pure-Rust Flex backend, the default build), `cubecl-cpu` (feature
//! `cubecl-cpu`) and `cuda:N` (feature `cuda`). All randomness comes from explicit seeds
//! through `ChaCha8Rng`; weights are initialised on the host so they never depend on a
//! backend's global random state.

pub mod adam;
pub mod bench;
pub mod checkpoint;
pub mod controller;
mod device;
mod error;
mod init;
pub mod mdrnn;
pub mod vae;

pub use bench::{BenchConfig, BenchReport, bench_models};
pub use burn::tensor::Device;
pub use checkpoint::CheckpointInfo;
pub use controller::{CnnController, CnnControllerConfig, LinearController};
pub use device::{parse_device, training_device};
pub use error::WmError;
pub use mdrnn::{
    LstmState, Mdrnn, MdrnnArch, MdrnnCell, MdrnnConfig, MdrnnMetrics, Mixture, SequenceEpisode,
    Standardizer, gmm_nll, load_mdrnn, sample_next, save_mdrnn, train_mdrnn,
};
pub use vae::{Vae, VaeConfig, VaeMetrics, images_to_tensor, load_vae, save_vae, train_vae};

/// Result type of this crate.
pub type Result<T> = std::result::Result<T, WmError>;

/// Action dimension of the ClothFold task: (dx, dy, dz, pick) for each of two pickers.
pub const ACTION_DIM: usize = 8;

/// Progress of a training run, passed to the caller's callback after every epoch.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EpochProgress {
    /// Epoch just finished, counted from 1.
    pub epoch: usize,
    /// Maximum number of epochs of the run.
    pub max_epochs: usize,
    /// Mean training loss of the epoch (per image for V, per sequence step for M).
    pub train_loss: f64,
    /// Held-out loss after the epoch, same unit as `train_loss`.
    pub test_loss: f64,
    /// Learning rate used in the epoch.
    pub learning_rate: f64,
    /// Wall-clock seconds the epoch took.
    pub epoch_s: f64,
}
