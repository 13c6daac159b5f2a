//! The plain-Rust MDN-RNN step for rollouts: [`MdrnnCell`] steps a batch of LSTM states with
//! the trained weights, without tensors; [`sample_next`] draws the next state from its
//! mixture.

use super::head::{HALF_LN_2PI, HeadLayout, LOG_SIGMA_LIMIT, gaussian_log_density};
use super::lstm::{CellOut, cell_update};
use super::{Mdrnn, MdrnnArch};
use crate::host::log_sum_exp;
use crate::{Result, WmError};
use burn::tensor::Device;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
/// M's open-loop prediction error `k` steps ahead ([`MdrnnCell::open_loop_errors`]), the
/// type `open_loop.json` records.
pub use runformat::rundir::OpenLoopError;

/// LSTM state of a batch of rollouts, plain Rust.
#[derive(Clone, Debug, PartialEq)]
pub struct LstmState {
    /// Hidden state `B × H`, row-major; this is the `h` the controller sees.
    pub h: Vec<f32>,
    /// Cell state `B × H`.
    pub c: Vec<f32>,
    /// Batch size `B`.
    pub batch: usize,
}

/// Mixture over the next state for one batch element.
#[derive(Clone, Debug, PartialEq)]
pub struct Mixture {
    /// Means `K × L`, absolute (a residual model's step adds the current state).
    pub means: Vec<f32>,
    /// Log-sigmas `K × L` (clamped to ±[`LOG_SIGMA_LIMIT`]).
    pub log_sigmas: Vec<f32>,
    /// Normalised log weights `K`.
    pub log_pi: Vec<f32>,
    /// Predicted reward.
    pub reward: f32,
    /// Done logit (done probability is its sigmoid).
    pub done_logit: f32,
}

impl Mixture {
    /// Negative log-likelihood of `z` (summed over dimensions), computed on the host with the
    /// same log-sum-exp as [`gmm_nll`](super::gmm_nll).
    pub fn nll(&self, z: &[f32]) -> f32 {
        let l = z.len();
        let lls: Vec<f32> = (0..self.log_pi.len())
            .map(|c| {
                let means = &self.means[c * l..(c + 1) * l];
                gaussian_log_density(
                    self.log_pi[c] - HALF_LN_2PI * l as f32,
                    z,
                    |d| means[d],
                    &self.log_sigmas[c * l..(c + 1) * l],
                )
            })
            .collect();
        -log_sum_exp(&lls)
    }

    /// The mixture in one row `o` of the head's output, for the current state `z` (added to
    /// the means of a residual model).
    fn of_head(arch: MdrnnArch, o: &[f32], z: &[f32]) -> Self {
        let head = HeadLayout::of(arch);
        let logits = &o[head.logits()];
        let lse = log_sum_exp(logits);
        let mut means = o[head.means()].to_vec();
        if arch.residual {
            for comp in means.chunks_exact_mut(arch.latent_dim) {
                comp.iter_mut().zip(z).for_each(|(m, zd)| *m += zd);
            }
        }
        Self {
            means,
            log_sigmas: o[head.log_sigmas()]
                .iter()
                .map(|v| v.clamp(-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT))
                .collect(),
            log_pi: logits.iter().map(|v| v - lse).collect(),
            reward: o[head.reward()],
            done_logit: o[head.done()],
        }
    }
}

/// Plain-Rust MDN-RNN for single-step inference in rollouts (no burn, no allocation beyond
/// the outputs). Built from a trained [`Mdrnn`] with [`Mdrnn::to_cell`], or seeded random for
/// the "untrained" ablations with [`MdrnnCell::untrained`].
///
/// It serialises (for MPI ranks, which run rollouts) as its architecture's fields and its
/// weights, checked for consistent sizes when read.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "CellWire", try_from = "CellWire")]
pub struct MdrnnCell {
    pub(super) arch: MdrnnArch,
    pub(super) w_ih: Vec<f32>,
    pub(super) w_hh: Vec<f32>,
    pub(super) bias: Vec<f32>,
    pub(super) head_w: Vec<f32>,
    pub(super) head_b: Vec<f32>,
}

/// [`MdrnnCell`] as it travels: every field plain, so that compact formats without field
/// names read it back.
#[derive(serde::Serialize, serde::Deserialize)]
struct CellWire {
    latent_dim: usize,
    action_dim: usize,
    hidden_dim: usize,
    gaussians: usize,
    residual: bool,
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    bias: Vec<f32>,
    head_w: Vec<f32>,
    head_b: Vec<f32>,
}

impl From<MdrnnCell> for CellWire {
    fn from(c: MdrnnCell) -> Self {
        let a = c.arch;
        Self {
            latent_dim: a.latent_dim,
            action_dim: a.action_dim,
            hidden_dim: a.hidden_dim,
            gaussians: a.gaussians,
            residual: a.residual,
            w_ih: c.w_ih,
            w_hh: c.w_hh,
            bias: c.bias,
            head_w: c.head_w,
            head_b: c.head_b,
        }
    }
}

impl TryFrom<CellWire> for MdrnnCell {
    type Error = String;
    fn try_from(w: CellWire) -> std::result::Result<Self, String> {
        let (l, ad, hd) = (w.latent_dim, w.action_dim, w.hidden_dim);
        let sizes_ok = w.w_ih.len() == (l + ad) * 4 * hd
            && w.w_hh.len() == hd * 4 * hd
            && w.bias.len() == 4 * hd
            && w.head_w.len() == hd * w.head_b.len();
        if !sizes_ok {
            return Err(format!(
                "an MDN-RNN cell's weights do not fit its shape (latent {l}, action {ad}, hidden {hd})"
            ));
        }
        Ok(Self {
            arch: MdrnnArch {
                latent_dim: l,
                action_dim: ad,
                hidden_dim: hd,
                gaussians: w.gaussians,
                residual: w.residual,
            },
            w_ih: w.w_ih,
            w_hh: w.w_hh,
            bias: w.bias,
            head_w: w.head_w,
            head_b: w.head_b,
        })
    }
}

/// `out += x · W` for a row-major `W` of `x.len()` rows of `out.len()` columns.
///
/// Element-wise multiply-adds in a fixed order (no reduction is reordered and Rust never
/// fuses a multiply and an add), so the AVX2 build of this loop ([`rows_acc`]) gives
/// bit-identical results to the portable one; it only processes 8 lanes at a time.
#[inline(always)]
fn axpy_rows_portable(out: &mut [f32], x: &[f32], w: &[f32]) {
    let n = out.len();
    for (&xi, row) in x.iter().zip(w.chunks_exact(n)) {
        for (o, &wv) in out.iter_mut().zip(row) {
            *o += xi * wv;
        }
    }
}

/// [`axpy_rows_portable`] for four rows at once: keeps each output in a register across the
/// four multiply-adds, in the same order, so the result is bit-identical with a quarter of
/// the loads and stores of `out`.
#[inline(always)]
fn axpy4_portable(out: &mut [f32], x: [f32; 4], w: &[f32]) {
    let n = out.len();
    let (r0, rest) = w.split_at(n);
    let (r1, rest) = rest.split_at(n);
    let (r2, r3) = rest.split_at(n);
    let [x0, x1, x2, x3] = x;
    for ((((o, a), b), c), d) in out.iter_mut().zip(r0).zip(r1).zip(r2).zip(r3) {
        *o = *o + x0 * a + x1 * b + x2 * c + x3 * d;
    }
}

/// `out[b] += x[b][off..off + len] · W` for every batch row `b`, with `x` rows of `stride`
/// values and `W` row-major with `len` rows of `out.len() / B` columns. Each weight row is
/// loaded once and applied to all rows; per output the accumulation order is the same as
/// [`axpy_rows_portable`] on that row alone, so batching does not change any bit.
fn rows_acc(out: &mut [f32], x: &[f32], stride: usize, off: usize, len: usize, w: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        unsafe { rows_acc_avx2(out, x, stride, off, len, w) };
        return;
    }
    rows_acc_portable(out, x, stride, off, len, w);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn rows_acc_avx2(out: &mut [f32], x: &[f32], stride: usize, off: usize, len: usize, w: &[f32]) {
    rows_acc_portable(out, x, stride, off, len, w);
}

#[inline(always)]
fn rows_acc_portable(out: &mut [f32], x: &[f32], stride: usize, off: usize, len: usize, w: &[f32]) {
    let batch = x.len() / stride.max(1);
    let n = out.len() / batch.max(1);
    let blocks = len / 4;
    for blk in 0..blocks {
        let rows = &w[blk * 4 * n..(blk + 1) * 4 * n];
        for bi in 0..batch {
            let xs = &x[bi * stride + off + blk * 4..];
            axpy4_portable(
                &mut out[bi * n..(bi + 1) * n],
                [xs[0], xs[1], xs[2], xs[3]],
                rows,
            );
        }
    }
    for i in blocks * 4..len {
        let row = &w[i * n..(i + 1) * n];
        for bi in 0..batch {
            let xi = x[bi * stride + off + i];
            axpy_rows_portable(&mut out[bi * n..(bi + 1) * n], &[xi], row);
        }
    }
}

impl MdrnnCell {
    /// The MDN-RNN at its seeded random initialisation ("untrained" M), identical to
    /// `Mdrnn::new(arch, seed, ..).to_cell(..)`.
    pub fn untrained(arch: MdrnnArch, seed: u64) -> Result<Self> {
        Mdrnn::new(arch, seed, &Device::flex()).to_cell(arch.action_dim)
    }

    /// Shape of the model.
    pub fn arch(&self) -> MdrnnArch {
        self.arch
    }

    /// Zero state for `batch` rollouts.
    pub fn initial_state(&self, batch: usize) -> LstmState {
        let h = self.arch.hidden_dim;
        LstmState {
            h: vec![0.0; batch * h],
            c: vec![0.0; batch * h],
            batch,
        }
    }

    /// One step for a batch: states `z` (`B × L`), actions `a` (`B × A`). Returns the mixture
    /// over each next state and the new LSTM state (whose `h` is the controller's input).
    pub fn step(
        &self,
        z: &[f32],
        a: &[f32],
        state: &LstmState,
    ) -> Result<(Vec<Mixture>, LstmState)> {
        let MdrnnArch {
            latent_dim: l,
            action_dim: ad,
            hidden_dim: hd,
            ..
        } = self.arch;
        let b = state.batch;
        if z.len() != b * l
            || a.len() != b * ad
            || state.h.len() != b * hd
            || state.c.len() != b * hd
        {
            return Err(WmError::Data(format!(
                "mdrnn step: expected {b}×{l} states, {b}×{ad} actions and {b}×{hd} LSTM state"
            )));
        }
        let mut next = LstmState {
            h: vec![0.0; b * hd],
            c: vec![0.0; b * hd],
            batch: b,
        };
        // Gate pre-activations of the whole batch, `B × 4H`; every weight row is read once
        // per step and applied to all batch elements.
        let mut gates: Vec<f32> = self.bias.repeat(b);
        rows_acc(&mut gates, z, l, 0, l, &self.w_ih[..l * 4 * hd]);
        rows_acc(&mut gates, a, ad, 0, ad, &self.w_ih[l * 4 * hd..]);
        rows_acc(&mut gates, &state.h, hd, 0, hd, &self.w_hh);
        let mut tanh_c = vec![0.0; hd];
        for i in 0..b {
            let row = i * hd..(i + 1) * hd;
            cell_update(
                &mut gates[i * 4 * hd..(i + 1) * 4 * hd],
                Some(&state.c[row.clone()]),
                CellOut {
                    c: &mut next.c[row.clone()],
                    tanh_c: &mut tanh_c,
                    h: &mut next.h[row],
                },
            );
        }
        let head_dim = self.arch.head_dim();
        let mut out: Vec<f32> = self.head_b.repeat(b);
        rows_acc(&mut out, &next.h, hd, 0, hd, &self.head_w);
        let mixtures = out
            .chunks_exact(head_dim)
            .zip(z.chunks_exact(l))
            .map(|(o, z_i)| Mixture::of_head(self.arch, o, z_i))
            .collect();
        Ok((mixtures, next))
    }
}

impl MdrnnCell {
    /// [`step`](Self::step) with the batch split over rayon's threads: the same result
    /// bit for bit (each batch row is computed as alone), faster for large batches.
    pub fn step_par(
        &self,
        z: &[f32],
        a: &[f32],
        state: &LstmState,
    ) -> Result<(Vec<Mixture>, LstmState)> {
        use rayon::prelude::*;
        let (l, ad, hd) = (
            self.arch.latent_dim,
            self.arch.action_dim,
            self.arch.hidden_dim,
        );
        let b = state.batch;
        let chunk = b.div_ceil(rayon::current_num_threads().max(1)).max(1);
        if chunk >= b || z.len() != b * l || a.len() != b * ad || state.h.len() != b * hd {
            return self.step(z, a, state);
        }
        let parts: Vec<(Vec<Mixture>, LstmState)> = (0..b.div_ceil(chunk))
            .into_par_iter()
            .map(|p| {
                let (lo, hi) = (p * chunk, ((p + 1) * chunk).min(b));
                let part = LstmState {
                    h: state.h[lo * hd..hi * hd].to_vec(),
                    c: state.c[lo * hd..hi * hd].to_vec(),
                    batch: hi - lo,
                };
                self.step(&z[lo * l..hi * l], &a[lo * ad..hi * ad], &part)
            })
            .collect::<Result<_>>()?;
        let mut mixtures = Vec::with_capacity(b);
        let mut next = LstmState {
            h: Vec::with_capacity(b * hd),
            c: Vec::with_capacity(b * hd),
            batch: b,
        };
        for (m, s) in parts {
            mixtures.extend(m);
            next.h.extend(s.h);
            next.c.extend(s.c);
        }
        Ok((mixtures, next))
    }
}

/// Samples a next state from a mixture at temperature `tau` (World Models): component
/// weights `softmax(log_pi / tau)`, then the component's Gaussian with σ scaled by `sqrt(tau)`.
/// `tau = 0` (or below) returns the mean of the most likely component.
pub fn sample_next(mixture: &Mixture, tau: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let k = mixture.log_pi.len();
    let l = mixture.means.len() / k.max(1);
    let comp = if tau <= 0.0 || !tau.is_finite() {
        (0..k)
            .max_by(|&a, &b| mixture.log_pi[a].total_cmp(&mixture.log_pi[b]))
            .unwrap_or(0)
    } else {
        let scaled: Vec<f32> = mixture.log_pi.iter().map(|v| v / tau).collect();
        let m = scaled.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        let w: Vec<f32> = scaled.iter().map(|v| (v - m).exp()).collect();
        let total: f32 = w.iter().sum();
        let mut u = rng.random::<f32>() * total;
        let mut c = k - 1;
        for (i, wi) in w.iter().enumerate() {
            if u < *wi {
                c = i;
                break;
            }
            u -= wi;
        }
        c
    };
    let scale = if tau > 0.0 && tau.is_finite() {
        tau.sqrt()
    } else {
        0.0
    };
    (0..l)
        .map(|d| {
            let eps: f32 = StandardNormal.sample(rng);
            mixture.means[comp * l + d] + mixture.log_sigmas[comp * l + d].exp() * scale * eps
        })
        .collect()
}

impl MdrnnCell {
    /// Open-loop prediction errors on `episodes`, for each `k` in `ks`: M reads the real
    /// states and actions up to a start step t, then predicts k steps from the real actions
    /// alone, each next state the mean of its most likely component fed back as the input;
    /// its prediction of step t + k is compared with the real state. Start steps are every
    /// `stride`-th with `t + k` within the episode; a `k` longer than every episode has no
    /// windows and NaN errors.
    pub fn open_loop_errors(
        &self,
        episodes: &[crate::SequenceEpisode],
        ks: &[usize],
        stride: usize,
    ) -> Result<Vec<OpenLoopError>> {
        let (l, ad) = (self.arch.latent_dim, self.arch.action_dim);
        for ep in episodes {
            ep.check(l, ad)?;
        }
        ks.iter()
            .map(|&k| {
                let (mut mse, mut copy, mut reward, mut windows) = (0.0f64, 0.0f64, 0.0f64, 0);
                for ep in episodes.iter().filter(|ep| k >= 1 && ep.len() >= k) {
                    let starts: Vec<usize> = (0..=ep.len() - k).step_by(stride.max(1)).collect();
                    let predicted = self.predict_open_loop(ep, &starts, k)?;
                    for (&t, (z, r)) in starts.iter().zip(&predicted) {
                        let real = &ep.states[(t + k) * l..(t + k + 1) * l];
                        let before = &ep.states[t * l..(t + 1) * l];
                        let sq = |p: &[f32]| -> f64 {
                            p.iter()
                                .zip(real)
                                .map(|(a, b)| f64::from(a - b).powi(2))
                                .sum::<f64>()
                                / l as f64
                        };
                        mse += sq(z);
                        copy += sq(before);
                        reward += f64::from((r - ep.rewards[t + k - 1]).abs());
                    }
                    windows += starts.len();
                }
                let n = windows as f64;
                let mean = |v: f64| if windows == 0 { f64::NAN } else { v / n };
                Ok(OpenLoopError {
                    k,
                    mse: mean(mse),
                    copy_mse: mean(copy),
                    reward_mae: mean(reward),
                    windows,
                })
            })
            .collect()
    }

    /// From each start step of `ep`, M's open-loop prediction `k` steps ahead: the state
    /// (its most likely component's mean, fed back each step) and the reward of the k-th
    /// step.
    fn predict_open_loop(
        &self,
        ep: &crate::SequenceEpisode,
        starts: &[usize],
        k: usize,
    ) -> Result<Vec<(Vec<f32>, f32)>> {
        let (l, ad) = (self.arch.latent_dim, self.arch.action_dim);
        // M's memory before each start step, reading the real episode.
        let last = starts.last().copied().unwrap_or(0);
        let mut memories = Vec::with_capacity(starts.len());
        let mut state = self.initial_state(1);
        for t in 0..=last {
            if starts.contains(&t) {
                memories.push(state.clone());
            }
            if t < last {
                let (_, next) = self.step(
                    &ep.states[t * l..(t + 1) * l],
                    &ep.actions[t * ad..(t + 1) * ad],
                    &state,
                )?;
                state = next;
            }
        }
        let mut batch = LstmState {
            h: memories.iter().flat_map(|m| m.h.iter().copied()).collect(),
            c: memories.iter().flat_map(|m| m.c.iter().copied()).collect(),
            batch: starts.len(),
        };
        let mut z: Vec<f32> = starts
            .iter()
            .flat_map(|&t| ep.states[t * l..(t + 1) * l].iter().copied())
            .collect();
        let mut rewards = vec![0.0; starts.len()];
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for j in 0..k {
            let a: Vec<f32> = starts
                .iter()
                .flat_map(|&t| ep.actions[(t + j) * ad..(t + j + 1) * ad].iter().copied())
                .collect();
            let (mixtures, next) = self.step(&z, &a, &batch)?;
            for ((zi, mix), r) in z.chunks_exact_mut(l).zip(&mixtures).zip(&mut rewards) {
                zi.copy_from_slice(&sample_next(mix, 0.0, &mut rng));
                *r = mix.reward;
            }
            batch = next;
        }
        Ok(z.chunks_exact(l)
            .map(<[f32]>::to_vec)
            .zip(rewards)
            .collect())
    }
}

#[cfg(test)]
mod kernel_tests {
    #[test]
    fn vector_and_portable_axpy_agree_bitwise() {
        let (rows, cols) = (37, 1029);
        let x: Vec<f32> = (0..rows).map(|i| ((i * 7) as f32 * 0.31).sin()).collect();
        let w: Vec<f32> = (0..rows * cols)
            .map(|i| ((i * 13) as f32 * 0.017).cos())
            .collect();
        let mut a = vec![0.25f32; cols];
        let mut b = a.clone();
        super::rows_acc(&mut a, &x, rows, 0, rows, &w);
        super::axpy_rows_portable(&mut b, &x, &w);
        assert_eq!(a, b);
        assert!(a.iter().any(|v| *v != 0.25));
    }
}
