//! M's training step and held-out loss on the CPU as one fused forward and backward pass
//! over a batch of windows, in plain Rust on host buffers: [`loss_and_grads`].
//!
//! burn's autodiff runs the BPTT as about thirty small tensor operations per time step, each
//! allocating and recording a graph node; on the CPU that bookkeeping, not arithmetic, was
//! most of a training step. Here the work is laid out as PyTorch's fused LSTM lays it out:
//!
//! - the input projection of every step is one matrix product (`X · W_ih`), and so are the
//!   head (`H · W_head`) and every weight gradient (`Xᵀ · dG`, `H_prevᵀ · dG`, `Hᵀ · dOut`),
//!   through the `gemm` crate (the one burn's CPU backend uses);
//! - only the recurrence is sequential: per step, `h · W_hh` forward and `dG · W_hhᵀ`
//!   backward for a few sequences, by a kernel that streams the weights once
//!   ([`recurrent_product`]); the batch is cut into chunks of [`CHUNK`] sequences that run
//!   their recurrences in parallel, with no synchronisation between steps;
//! - gate activations (the LSTM cell of `lstm.rs`, which the rollout step shares), the
//!   mixture loss (the head layout and log-density of `head.rs`) and its gradient are
//!   element-wise loops over preallocated buffers.
//!
//! Deterministic for any thread count: the chunks do not depend on it, `gemm` splits work
//! over output tiles and never over the inner dimension, and sums over rows (the bias
//! gradients, the loss) run in a fixed order (tested). The gradients agree with burn's
//! autodiff of [`Mdrnn::forward`](super::Mdrnn::forward) and the loss of `train.rs` to
//! rounding (tested in `tests.rs`); training on other devices uses those.
//!
//! Measured side by side with PyTorch 2.15 on 2 cores (`clothwm bench models --threads 2`
//! against `bench/pytorch_reference.py --threads 2`, batch 16 × 32 steps, LSTM 256):
//! 946–1 097 sequences/s against 1 136–1 192 (0.80–0.97×); burn's autodiff gave 344–362.

use super::MdrnnArch;
use super::head::{HALF_LN_2PI, HeadLayout, LOG_SIGMA_LIMIT, gaussian_log_density};
use super::lstm::{CellOut, cell_update};
use crate::host::{add_column_sums, affine, log_sum_exp, matmul, rm, sigmoid, tr};
use rayon::prelude::*;

/// M's weights as host buffers, row-major, in the layout of the burn module: `w_ih`
/// `[L + A, 4H]`, `w_hh` `[H, 4H]`, `bias` `[4H]`, `head_w` `[H, O]`, `head_b` `[O]`, gates in
/// the order (input, forget, output, cell). Also the layout of their gradients.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct HostWeights {
    pub w_ih: Vec<f32>,
    pub w_hh: Vec<f32>,
    pub bias: Vec<f32>,
    pub head_w: Vec<f32>,
    pub head_b: Vec<f32>,
}

impl HostWeights {
    /// Zeros in the shape of `arch`.
    pub fn zeros(arch: MdrnnArch) -> Self {
        let (i, h, o) = (
            arch.latent_dim + arch.action_dim,
            arch.hidden_dim,
            arch.head_dim(),
        );
        Self {
            w_ih: vec![0.0; i * 4 * h],
            w_hh: vec![0.0; h * 4 * h],
            bias: vec![0.0; 4 * h],
            head_w: vec![0.0; h * o],
            head_b: vec![0.0; o],
        }
    }
}

/// One batch of windows, batch-major as assembled from episodes: `states` and `next`
/// `[B, T, L]`, `actions` `[B, T, A]`, `rewards` and `dones` `[B, T]`.
pub(crate) struct BatchRef<'a> {
    pub states: &'a [f32],
    pub actions: &'a [f32],
    pub next: &'a [f32],
    pub rewards: &'a [f32],
    pub dones: &'a [f32],
    pub batch: usize,
    pub seq_len: usize,
}

/// Loss weights of the objective `(nll + reward_weight · mse + done_weight · bce) / (L + 2)`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LossWeights {
    pub reward: f64,
    pub done: f64,
}

/// Loss terms of a batch, means over its `B · T` steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct HostLoss {
    /// The training objective.
    pub total: f64,
    /// GMM NLL summed over the state dimensions.
    pub nll: f64,
    /// Reward MSE.
    pub reward_mse: f64,
    /// Done BCE.
    pub done_bce: f64,
    /// Squared error of the mixture mean `Σ_k π_k μ_k`, summed over the dimensions.
    pub mean_sq_error: f64,
}

/// `out (m × n) += a (m × k) · w (k × n)`, all row-major, for the few rows (`m ≤ CHUNK`) of
/// one step of the recurrence. A general matrix product packs `w` into panels on every call,
/// which for eight rows costs as much as the product; this kernel streams `w` once, in place:
/// each eight-column slice of `out` stays in registers for all `m` rows while `k` runs, one
/// load of `w` serving `m` multiply-adds. With AVX2 and FMA the multiply-adds are fused; the
/// portable loop (other CPUs) rounds them separately. Either way each output is the same
/// sequence of operations whatever the thread count.
fn recurrent_product(out: &mut [f32], a: &[f32], w: &[f32], (m, n, k): (usize, usize, usize)) {
    assert!(m <= CHUNK && out.len() >= m * n && a.len() >= m * k && w.len() >= k * n);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA (checked just above); sizes checked above.
        unsafe { recurrent_product_fma(out, a, w, (m, n, k)) };
        return;
    }
    for r in 0..m {
        let row = &mut out[r * n..(r + 1) * n];
        for (kk, w_row) in w.chunks_exact(n).take(k).enumerate() {
            let x = a[r * k + kk];
            row.iter_mut().zip(w_row).for_each(|(o, wv)| *o += x * wv);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn recurrent_product_fma(out: &mut [f32], a: &[f32], w: &[f32], (m, n, k): (usize, usize, usize)) {
    // One instance per row count, so the accumulators are registers.
    match m {
        8 => tiles_fma::<8>(out, a, w, (n, k)),
        7 => tiles_fma::<7>(out, a, w, (n, k)),
        6 => tiles_fma::<6>(out, a, w, (n, k)),
        5 => tiles_fma::<5>(out, a, w, (n, k)),
        4 => tiles_fma::<4>(out, a, w, (n, k)),
        3 => tiles_fma::<3>(out, a, w, (n, k)),
        2 => tiles_fma::<2>(out, a, w, (n, k)),
        1 => tiles_fma::<1>(out, a, w, (n, k)),
        _ => {}
    }
    let vec_cols = n / 8 * 8;
    for r in 0..m {
        for j in vec_cols..n {
            let mut v = out[r * n + j];
            for kk in 0..k {
                v = a[r * k + kk].mul_add(w[kk * n + j], v);
            }
            out[r * n + j] = v;
        }
    }
}

/// The eight-column tiles of [`recurrent_product_fma`] for `M` rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn tiles_fma<const M: usize>(out: &mut [f32], a: &[f32], w: &[f32], (n, k): (usize, usize)) {
    use std::arch::x86_64::*;
    let (out, a, w) = (out.as_mut_ptr(), a.as_ptr(), w.as_ptr());
    for j in (0..n / 8 * 8).step_by(8) {
        // SAFETY (every access below): the caller checked `out` holds M × n values, `a`
        // M × k and `w` k × n; r < M, kk < k and j + 8 <= n.
        unsafe {
            let mut acc = [_mm256_setzero_ps(); M];
            for (r, acc) in acc.iter_mut().enumerate() {
                *acc = _mm256_loadu_ps(out.add(r * n + j));
            }
            for kk in 0..k {
                let wv = _mm256_loadu_ps(w.add(kk * n + j));
                for (r, acc) in acc.iter_mut().enumerate() {
                    *acc = _mm256_fmadd_ps(_mm256_broadcast_ss(&*a.add(r * k + kk)), wv, *acc);
                }
            }
            for (r, acc) in acc.iter().enumerate() {
                _mm256_storeu_ps(out.add(r * n + j), *acc);
            }
        }
    }
}

/// Sequences per task of the recurrence. The batch is cut into chunks of this many
/// sequences whatever the thread count, and each chunk runs its whole recurrence as one task,
/// so the arithmetic, and so every bit of the result, does not depend on the threads.
const CHUNK: usize = 8;

/// How the `B · T` rows of the step buffers are laid out: chunk by chunk of [`CHUNK`]
/// sequences, within a chunk step by step, within a step sequence by sequence. A chunk's
/// rows are contiguous, and so are one step's rows of a chunk.
struct Layout {
    /// `(first sequence, sequences)` of each chunk.
    chunks: Vec<(usize, usize)>,
    /// Steps per sequence.
    t: usize,
    /// For each row, the row of the batch-major input (`sequence · T + step`).
    src: Vec<usize>,
}

impl Layout {
    fn new(b: usize, t: usize) -> Self {
        let chunks: Vec<(usize, usize)> = (0..b)
            .step_by(CHUNK)
            .map(|s| (s, CHUNK.min(b - s)))
            .collect();
        let mut src = Vec::with_capacity(b * t);
        for &(first, m) in &chunks {
            for step in 0..t {
                src.extend((first..first + m).map(|seq| seq * t + step));
            }
        }
        Self { chunks, t, src }
    }

    /// The first row of each chunk and, last, the number of rows.
    fn bounds(&self) -> impl Iterator<Item = usize> + '_ {
        let starts = self.chunks.iter().map(|&(first, _)| first * self.t);
        starts.chain(std::iter::once(self.src.len()))
    }

    /// Splits a buffer of `width` values per row into the chunks' regions.
    fn regions<'a>(&self, mut buf: &'a mut [f32], width: usize) -> Vec<&'a mut [f32]> {
        let mut out = Vec::with_capacity(self.chunks.len());
        for &(_, m) in &self.chunks {
            let (region, rest) = buf.split_at_mut(m * self.t * width);
            out.push(region);
            buf = rest;
        }
        out
    }

    /// The chunks' regions of a read-only buffer of `width` values per row.
    fn regions_of<'a>(&self, buf: &'a [f32], width: usize) -> Vec<&'a [f32]> {
        let bounds: Vec<usize> = self.bounds().collect();
        bounds
            .windows(2)
            .map(|w| &buf[w[0] * width..w[1] * width])
            .collect()
    }
}

/// Buffers of one forward pass, rows laid out by [`Layout`].
struct Forward {
    layout: Layout,
    /// Inputs `[N, L + A]`.
    x: Vec<f32>,
    /// Gate activations `[N, 4H]`: σ(i), σ(f), σ(o), tanh(g).
    gates: Vec<f32>,
    /// Cell states `[N, H]`.
    c: Vec<f32>,
    /// `tanh(c)` `[N, H]`.
    tanh_c: Vec<f32>,
    /// Hidden states `[N, H]`.
    h: Vec<f32>,
    /// Head outputs `[N, O]`.
    out: Vec<f32>,
}

/// One chunk's recurrence forward: `gates` holds each step's input pre-activations and
/// receives the activations; `c`, `tanh_c` and `h` receive the states.
fn recur_forward(
    w_hh: &[f32],
    (m, t, hd): (usize, usize, usize),
    gates: &mut [f32],
    c: &mut [f32],
    tanh_c: &mut [f32],
    h: &mut [f32],
) {
    let g_dim = 4 * hd;
    for step in 0..t {
        let (h_prev, h_now) = h.split_at_mut(step * m * hd);
        let g_t = &mut gates[step * m * g_dim..(step + 1) * m * g_dim];
        if step > 0 {
            let h_prev = &h_prev[(step - 1) * m * hd..];
            recurrent_product(g_t, h_prev, w_hh, (m, g_dim, hd));
        }
        let (c_prev, c_now) = c.split_at_mut(step * m * hd);
        let c_prev = (step > 0).then(|| &c_prev[(step - 1) * m * hd..]);
        let tc_now = &mut tanh_c[step * m * hd..(step + 1) * m * hd];
        for bi in 0..m {
            let row = bi * hd..(bi + 1) * hd;
            cell_update(
                &mut g_t[bi * g_dim..(bi + 1) * g_dim],
                c_prev.map(|cp| &cp[row.clone()]),
                CellOut {
                    c: &mut c_now[row.clone()],
                    tanh_c: &mut tc_now[row.clone()],
                    h: &mut h_now[row],
                },
            );
        }
    }
}

/// Runs the LSTM and the head over the batch from a zero state.
fn forward(w: &HostWeights, arch: MdrnnArch, batch: &BatchRef) -> Forward {
    let (l, a, hd) = (arch.latent_dim, arch.action_dim, arch.hidden_dim);
    let (b, t) = (batch.batch, batch.seq_len);
    let (i_dim, g_dim, n) = (l + a, 4 * hd, b * t);
    let layout = Layout::new(b, t);
    let mut x = vec![0.0f32; n * i_dim];
    for (row, &src) in x.chunks_exact_mut(i_dim).zip(&layout.src) {
        row[..l].copy_from_slice(&batch.states[src * l..(src + 1) * l]);
        row[l..].copy_from_slice(&batch.actions[src * a..(src + 1) * a]);
    }
    // Pre-activations of every step's input part; the recurrence adds `h · W_hh`.
    let mut gates = affine(&x, &w.w_ih, &w.bias, true);
    let mut c = vec![0.0f32; n * hd];
    let mut tanh_c = vec![0.0f32; n * hd];
    let mut h = vec![0.0f32; n * hd];
    let sizes: Vec<usize> = layout.chunks.iter().map(|&(_, m)| m).collect();
    layout
        .regions(&mut gates, g_dim)
        .into_par_iter()
        .zip(layout.regions(&mut c, hd))
        .zip(layout.regions(&mut tanh_c, hd))
        .zip(layout.regions(&mut h, hd))
        .zip(sizes)
        .for_each(|((((g, c), tc), h), m)| recur_forward(&w.w_hh, (m, t, hd), g, c, tc, h));
    let out = affine(&h, &w.head_w, &w.head_b, true);
    Forward {
        layout,
        x,
        gates,
        c,
        tanh_c,
        h,
        out,
    }
}

/// One chunk's recurrence backward: `d_h` holds the head's gradient of each step's `h` and
/// gains the recurrent part; `d_gates` receives the gradients of the gate pre-activations.
fn recur_backward(
    w_hh_t: &[f32],
    (m, t, hd): (usize, usize, usize),
    (gates, c, tanh_c): (&[f32], &[f32], &[f32]),
    d_h: &mut [f32],
    d_gates: &mut [f32],
) {
    let g_dim = 4 * hd;
    let mut d_c = vec![0.0f32; m * hd];
    for step in (0..t).rev() {
        let (d_h_prev, d_h_now) = d_h.split_at_mut(step * m * hd);
        let dg_t = &mut d_gates[step * m * g_dim..(step + 1) * m * g_dim];
        let c_prev = (step > 0).then(|| &c[(step - 1) * m * hd..step * m * hd]);
        for bi in 0..m {
            let r = step * m + bi;
            let act = &gates[r * g_dim..(r + 1) * g_dim];
            let tc = &tanh_c[r * hd..(r + 1) * hd];
            let dh = &d_h_now[bi * hd..(bi + 1) * hd];
            let dg = &mut dg_t[bi * g_dim..(bi + 1) * g_dim];
            let dc = &mut d_c[bi * hd..(bi + 1) * hd];
            for j in 0..hd {
                let (ig, fg, og, gg) = (act[j], act[hd + j], act[2 * hd + j], act[3 * hd + j]);
                let c_old = c_prev.map_or(0.0, |cp| cp[bi * hd + j]);
                let d_o = dh[j] * tc[j];
                let dcj = dc[j] + dh[j] * og * (1.0 - tc[j] * tc[j]);
                dg[j] = dcj * gg * ig * (1.0 - ig);
                dg[hd + j] = dcj * c_old * fg * (1.0 - fg);
                dg[2 * hd + j] = d_o * og * (1.0 - og);
                dg[3 * hd + j] = dcj * ig * (1.0 - gg * gg);
                dc[j] = dcj * fg;
            }
        }
        if step > 0 {
            let d_h_prev = &mut d_h_prev[(step - 1) * m * hd..];
            recurrent_product(d_h_prev, dg_t, w_hh_t, (m, hd, g_dim));
        }
    }
}

/// Per-row loss terms: NLL, squared reward error, BCE, squared error of the mixture mean.
type RowLoss = (f64, f64, f64, f64);

/// The loss of one step's head output `o` against the next state `y`, reward `r` and done
/// `d` (current state `z` for a residual model); writes the gradient of
/// `nll + rw · (r̂ − r)² + dw · bce(d̂, d)`, times `scale`, into `grad` when given.
fn row_loss(
    arch: MdrnnArch,
    o: &[f32],
    z: &[f32],
    (y, r, d): (&[f32], f32, f32),
    weights: LossWeights,
    scale: f32,
    grad: Option<&mut [f32]>,
) -> RowLoss {
    let head = HeadLayout::of(arch);
    let (k, l) = (arch.gaussians, arch.latent_dim);
    let (means, log_sigmas) = (&o[head.means()], &o[head.log_sigmas()]);
    let logits = &o[head.logits()];
    let lse_logits = log_sum_exp(logits);
    let offset = |dim: usize| if arch.residual { z[dim] } else { 0.0 };
    // Per component: log-likelihood of `y` plus the log weight; and the mixture mean.
    let mut x = vec![0f32; k];
    let mut mean = vec![0f32; l];
    for c in 0..k {
        let log_pi = logits[c] - lse_logits;
        let mu = |dim: usize| means[c * l + dim] + offset(dim);
        let ll = gaussian_log_density(
            -HALF_LN_2PI * l as f32,
            y,
            mu,
            &log_sigmas[c * l..(c + 1) * l],
        );
        for (dim, m) in mean.iter_mut().enumerate() {
            *m += log_pi.exp() * mu(dim);
        }
        x[c] = ll + log_pi;
    }
    let mean_sq: f64 = mean
        .iter()
        .zip(y)
        .map(|(m, y)| ((m - y) as f64).powi(2))
        .sum();
    let lse_x = log_sum_exp(&x);
    let nll = -lse_x;
    let (r_hat, d_hat) = (o[head.reward()], o[head.done()]);
    let sq = (r_hat - r) * (r_hat - r);
    let bce = d_hat.max(0.0) - d_hat * d + (-d_hat.abs()).exp().ln_1p();
    if let Some(g) = grad {
        let (g_means, rest) = g.split_at_mut(head.log_sigmas().start);
        let (g_log_sigmas, g_rest) = rest.split_at_mut(k * l);
        for c in 0..k {
            // Responsibility of component c, and its mixture weight.
            let resp = (x[c] - lse_x).exp();
            let pi = (logits[c] - lse_logits).exp();
            for dim in 0..l {
                let mu = means[c * l + dim] + offset(dim);
                let raw = log_sigmas[c * l + dim];
                let ls = raw.clamp(-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT);
                let inv = (-ls).exp();
                let s = (y[dim] - mu) * inv;
                g_means[c * l + dim] = -scale * resp * s * inv;
                g_log_sigmas[c * l + dim] = if raw.abs() <= LOG_SIGMA_LIMIT {
                    -scale * resp * (s * s - 1.0)
                } else {
                    0.0
                };
            }
            g_rest[c] = scale * (pi - resp);
        }
        g[head.reward()] = scale * weights.reward as f32 * 2.0 * (r_hat - r);
        g[head.done()] = scale * weights.done as f32 * (sigmoid(d_hat) - d);
    }
    (nll as f64, sq as f64, bce as f64, mean_sq)
}

/// The loss of a batch and, when `grads` is given, its gradient with respect to every
/// weight (overwriting `grads`). The objective is the mean over the batch's steps of
/// `(nll + reward_weight · mse + done_weight · bce) / (L + 2)`, as `train.rs` defines it.
pub(crate) fn loss_and_grads(
    w: &HostWeights,
    arch: MdrnnArch,
    batch: &BatchRef,
    weights: LossWeights,
    grads: Option<&mut HostWeights>,
) -> HostLoss {
    let (l, a, hd) = (arch.latent_dim, arch.action_dim, arch.hidden_dim);
    let (b, t) = (batch.batch, batch.seq_len);
    let (i_dim, g_dim, o_dim, n) = (l + a, 4 * hd, arch.head_dim(), b * t);
    let fwd = forward(w, arch, batch);
    let scale = 1.0 / (n as f32 * (l + 2) as f32);
    let want_grads = grads.is_some();
    let mut d_out = vec![0.0f32; if want_grads { n * o_dim } else { 0 }];
    let row = |r: usize, g: Option<&mut [f32]>| {
        let src = fwd.layout.src[r];
        row_loss(
            arch,
            &fwd.out[r * o_dim..(r + 1) * o_dim],
            &batch.states[src * l..(src + 1) * l],
            (
                &batch.next[src * l..(src + 1) * l],
                batch.rewards[src],
                batch.dones[src],
            ),
            weights,
            scale,
            g,
        )
    };
    let rows: Vec<RowLoss> = if want_grads {
        d_out
            .par_chunks_mut(o_dim)
            .enumerate()
            .map(|(r, g)| row(r, Some(g)))
            .collect()
    } else {
        (0..n).into_par_iter().map(|r| row(r, None)).collect()
    };
    let mean = |f: fn(&RowLoss) -> f64| rows.iter().map(f).sum::<f64>() / n as f64;
    let (nll, mse, bce, sq) = (mean(|r| r.0), mean(|r| r.1), mean(|r| r.2), mean(|r| r.3));
    let loss = HostLoss {
        total: (nll + weights.reward * mse + weights.done * bce) / (l + 2) as f64,
        nll,
        reward_mse: mse,
        done_bce: bce,
        mean_sq_error: sq,
    };
    let Some(grads) = grads else {
        return loss;
    };

    // Head.
    matmul(
        &mut grads.head_w,
        (hd, o_dim, n),
        tr(&fwd.h, hd),
        rm(&d_out, o_dim),
        false,
        true,
    );
    grads.head_b.fill(0.0);
    add_column_sums(&mut grads.head_b, &d_out);
    let mut d_h = vec![0.0f32; n * hd];
    matmul(
        &mut d_h,
        (n, hd, o_dim),
        rm(&d_out, o_dim),
        tr(&w.head_w, o_dim),
        false,
        true,
    );

    // Back through time, chunk by chunk, with `W_hhᵀ` row-major `[4H, H]`.
    let layout = &fwd.layout;
    let mut w_hh_t = vec![0.0f32; hd * g_dim];
    for (r, row) in w.w_hh.chunks_exact(g_dim).enumerate() {
        for (c, v) in row.iter().enumerate() {
            w_hh_t[c * hd + r] = *v;
        }
    }
    let mut d_gates = vec![0.0f32; n * g_dim];
    let sizes: Vec<usize> = layout.chunks.iter().map(|&(_, m)| m).collect();
    layout
        .regions(&mut d_h, hd)
        .into_par_iter()
        .zip(layout.regions(&mut d_gates, g_dim))
        .zip(layout.regions_of(&fwd.gates, g_dim))
        .zip(layout.regions_of(&fwd.c, hd))
        .zip(layout.regions_of(&fwd.tanh_c, hd))
        .zip(sizes)
        .for_each(|(((((dh, dg), g), c), tc), m)| {
            recur_backward(&w_hh_t, (m, t, hd), (g, c, tc), dh, dg)
        });

    // Weight gradients, each one product over all steps.
    matmul(
        &mut grads.w_ih,
        (i_dim, g_dim, n),
        tr(&fwd.x, i_dim),
        rm(&d_gates, g_dim),
        false,
        true,
    );
    // Step t's recurrent input is h_{t−1}, zero at t = 0: `h` shifted by one step per chunk.
    let mut h_prev = vec![0.0f32; n * hd];
    for ((dst, src), &(_, m)) in layout
        .regions(&mut h_prev, hd)
        .into_iter()
        .zip(layout.regions_of(&fwd.h, hd))
        .zip(&layout.chunks)
    {
        dst[m * hd..].copy_from_slice(&src[..(t - 1) * m * hd]);
    }
    matmul(
        &mut grads.w_hh,
        (hd, g_dim, n),
        tr(&h_prev, hd),
        rm(&d_gates, g_dim),
        false,
        true,
    );
    grads.bias.fill(0.0);
    add_column_sums(&mut grads.bias, &d_gates);
    loss
}
