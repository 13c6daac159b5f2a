//! M's mixture-density head: where each quantity sits in a row of its output
//! ([`HeadLayout`]), and the mixture's log-density on the host ([`gaussian_log_density`]),
//! which M's training step on the CPU (`train_step.rs`) and the rollout step (`cell.rs`)
//! share; burn's module reads its output through the same layout.

use super::MdrnnArch;
use std::ops::Range;

/// Log-sigmas are clamped to `[-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT]` (σ between 9e-4 and 1 100)
/// so the log-likelihood stays finite in f32 whatever the network outputs.
pub const LOG_SIGMA_LIMIT: f32 = 7.0;
/// `ln(2π) / 2`, the constant of a Gaussian's log-density per dimension.
pub(crate) const HALF_LN_2PI: f32 = 0.918_938_5;

/// One row of the head's output, `K` components over an `L`-dimensional state: the means
/// `K × L` (offsets from the current state for a residual model), the log-sigmas `K × L`
/// (before clamping), the `K` mixture logits, the reward and the done logit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct HeadLayout {
    /// Components `K`.
    pub gaussians: usize,
    /// State dimension `L`.
    pub latent_dim: usize,
}

impl HeadLayout {
    /// The layout of `arch`'s head.
    pub fn of(arch: MdrnnArch) -> Self {
        Self {
            gaussians: arch.gaussians,
            latent_dim: arch.latent_dim,
        }
    }

    fn kl(&self) -> usize {
        self.gaussians * self.latent_dim
    }

    /// The means, component by component.
    pub fn means(&self) -> Range<usize> {
        0..self.kl()
    }

    /// The log-sigmas, component by component.
    pub fn log_sigmas(&self) -> Range<usize> {
        self.kl()..2 * self.kl()
    }

    /// The mixture logits.
    pub fn logits(&self) -> Range<usize> {
        2 * self.kl()..2 * self.kl() + self.gaussians
    }

    /// The predicted reward.
    pub fn reward(&self) -> usize {
        2 * self.kl() + self.gaussians
    }

    /// The done logit.
    pub fn done(&self) -> usize {
        self.reward() + 1
    }

    /// Values per row: `(2 · L + 1) · K + 2`.
    pub fn width(&self) -> usize {
        self.done() + 1
    }
}

/// `acc` plus a diagonal Gaussian's log-density of `y` without its constant
/// `−L · ln(2π) / 2`: `Σ_d (−s_d² / 2 − log σ_d)` with `s_d = (y_d − μ_d) / σ_d`, dimensions
/// in order, the mean of dimension d `mean(d)`, `log_sigmas` clamped to
/// ±[`LOG_SIGMA_LIMIT`].
pub(crate) fn gaussian_log_density(
    acc: f32,
    y: &[f32],
    mean: impl Fn(usize) -> f32,
    log_sigmas: &[f32],
) -> f32 {
    let mut ll = acc;
    for (dim, (yd, ls)) in y.iter().zip(log_sigmas).enumerate() {
        let ls = ls.clamp(-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT);
        let s = (yd - mean(dim)) * (-ls).exp();
        ll += -0.5 * s * s - ls;
    }
    ll
}
