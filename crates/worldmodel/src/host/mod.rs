//! The CPU backend of V, M and the graph dynamics model: host buffers and hand-written passes that bypass burn's
//! tensors where the CPU backend's bookkeeping, not arithmetic, would dominate.
//!
//! burn stays for the modules themselves (initialisation, checkpoints) and for every other
//! device; on burn's CPU backend ([`on_host`]) V's and M's training steps, V's held-out loss
//! and V's encoder run on the pieces here:
//!
//! - `gemm.rs`: matrix products of strided views ([`matmul`]), dense layers ([`affine`])
//!   and the column sums of the bias gradients, deterministic for any thread count;
//! - `conv.rs`: V's layers on channels-last images: im2col ([`conv::gather`]) and its
//!   adjoint, the (transposed) convolution and the dense layer, forward and backward, and
//!   the reordering of burn's weights into these layouts and back;
//! - this file: the scalar functions both models share ([`sigmoid`], [`log_sum_exp`]).
//!
//! The models' own passes use them: `vae/encoder.rs` (V's encoder for rollouts),
//! `vae/train_step.rs` (V's training step and held-out loss), `mdrnn/train_step.rs` (M's
//! BPTT) and `mdrnn/cell.rs` (M's single step for rollouts); M's LSTM cell and mixture head
//! are in `mdrnn/lstm.rs` and `mdrnn/head.rs`; the graph network's layers, forward and
//! backward, in `dynamics/model.rs`.

pub(crate) mod conv;
mod gemm;

use burn::tensor::Device;
pub(crate) use gemm::{add_column_sums, affine, matmul, rm, tr};

/// Whether `device` is burn's CPU backend, where V and M run on the host passes.
pub(crate) fn on_host(device: &Device) -> bool {
    device.clone().inner() == Device::flex()
}

/// The logistic function `1 / (1 + e^{−x})`.
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `ln Σ exp(v)`, shifted by the maximum so that it neither overflows nor gives NaN.
pub(crate) fn log_sum_exp(v: &[f32]) -> f32 {
    let m = v.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    m + v.iter().map(|x| (x - m).exp()).sum::<f32>().ln()
}
