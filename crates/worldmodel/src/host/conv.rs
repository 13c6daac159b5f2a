//! V's layers on host buffers: images channels-last (as the renderer writes them), every
//! layer one matrix product over the rows of a batch (pixels) plus a gather (im2col) or a
//! scatter (its adjoint) of patches.
//!
//! - convolution forward: im2col, `cols · W`; backward: `colsᵀ · dY` for the weights,
//!   `dY · Wᵀ` and a scatter of the patches for the input;
//! - transposed convolution forward: `X · W` gives every input pixel's patch, scattered into
//!   the output; backward: a gather of the output gradient's patches, `Xᵀ · dP` for the
//!   weights, `dP · Wᵀ` for the input;
//! - dense layer `y = x · W + b`, `W` `[in, out]` (burn's layout).
//!
//! Every pass takes a [`Threads`]: a batch-wide pass spreads its products and gathers over
//! rayon's threads, a pass that is already one task of many (V's encoder, a group of images
//! per task) runs in the calling thread. Gathers and scatters work image by image, each
//! image's output its own; sums over rows run in a fixed order; products go through `gemm`
//! ([`matmul`]). So no bit of a result depends on the thread count.
//!
//! The weights come from burn's module through index maps ([`Perm`]): convolutions
//! `[C_out, C_in, k, k]` become `[(ky · k + kx) · C_in + c_in, C_out]` (the order of a
//! channels-last patch), transposed convolutions `[C_in, C_out, k, k]` become
//! `[C_in, (ky · k + kx) · C_out + c_out]` (one output patch per input pixel), and a dense
//! layer that reads a flattened feature map takes its rows channels-last instead of
//! channels-first.

use super::{add_column_sums, affine, matmul, rm, tr};
use crate::data::to_vec;
use crate::{Result, WmError};
use burn::module::Param;
use burn::nn::Linear;
use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::tensor::Tensor;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Stride of every (transposed) convolution of V; there is no padding.
pub(crate) const STRIDE: usize = 2;

/// Where a pass runs its work.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Threads {
    /// Spread over rayon's threads (a batch-wide pass).
    Pool,
    /// In the calling thread (a pass that is already one task of many).
    Caller,
}

impl Threads {
    fn parallel(self) -> bool {
        self == Threads::Pool
    }
}

/// The shape of a gather or scatter: `images` channels-last images of side `side` with
/// `channels` channels, cut into a `grid × grid` grid of `k × k` patches at stride 2.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Patches {
    /// Side of the images the patches index into.
    pub side: usize,
    /// Patches per row and column.
    pub grid: usize,
    /// Kernel side.
    pub k: usize,
    /// Channels per pixel.
    pub channels: usize,
}

impl Patches {
    /// Values of one image's patches.
    fn per_image(&self) -> usize {
        self.grid * self.grid * self.k * self.k * self.channels
    }

    /// Values of one image.
    fn image_len(&self) -> usize {
        self.side * self.side * self.channels
    }
}

/// Runs `f` on each image's pair of regions, `dst` cut every `dst_len` values and `src`
/// every `src_len`, in parallel or in the calling thread as `threads` says.
fn per_image(
    threads: Threads,
    dst: &mut [f32],
    dst_len: usize,
    src: &[f32],
    src_len: usize,
    f: impl Fn((&mut [f32], &[f32])) + Send + Sync,
) {
    if threads.parallel() {
        let pairs = dst.par_chunks_mut(dst_len).zip(src.par_chunks(src_len));
        pairs.for_each(f);
    } else {
        dst.chunks_mut(dst_len).zip(src.chunks(src_len)).for_each(f);
    }
}

/// im2col: `patches[(img, py, px), (ky, kx, c)] = image[img, py · 2 + ky, px · 2 + kx, c]`.
pub(crate) fn gather(image: &[f32], patches: &mut [f32], shape: Patches, threads: Threads) {
    let Patches { side, grid, k, .. } = shape;
    let run = k * shape.channels;
    let (dst_len, src_len) = (shape.per_image(), shape.image_len());
    per_image(threads, patches, dst_len, image, src_len, |(dst, img)| {
        for (r, patch) in dst.chunks_exact_mut(k * run).enumerate() {
            let (py, px) = (r / grid, r % grid);
            for ky in 0..k {
                let src = ((py * STRIDE + ky) * side + px * STRIDE) * shape.channels;
                patch[ky * run..(ky + 1) * run].copy_from_slice(&img[src..src + run]);
            }
        }
    });
}

/// The adjoint of [`gather`]: adds every patch back into `image` (zeroed first).
pub(crate) fn scatter(patches: &[f32], image: &mut [f32], shape: Patches, threads: Threads) {
    let Patches { side, grid, k, .. } = shape;
    let run = k * shape.channels;
    let (dst_len, src_len) = (shape.image_len(), shape.per_image());
    per_image(threads, image, dst_len, patches, src_len, |(img, src)| {
        img.fill(0.0);
        for (r, patch) in src.chunks_exact(k * run).enumerate() {
            let (py, px) = (r / grid, r % grid);
            for ky in 0..k {
                let at = ((py * STRIDE + ky) * side + px * STRIDE) * shape.channels;
                let dst = &mut img[at..at + run];
                dst.iter_mut()
                    .zip(&patch[ky * run..(ky + 1) * run])
                    .for_each(|(o, v)| *o += v);
            }
        }
    });
}

/// A convolution (`transposed: false`) or a transposed convolution (`transposed: true`) of
/// `cin` to `cout` channels with `k × k` kernels, stride 2, no padding; `weight` and `bias`
/// (`C_out`) in the layouts of the module documentation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ConvLayer {
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub transposed: bool,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// The forward inputs a layer's backward pass reads: its `input` of side `side`, and for a
/// convolution the input's patches (`cols`) that its forward pass gathered.
#[derive(Clone, Copy)]
pub(crate) struct Saved<'a> {
    /// The layer's input.
    pub input: &'a [f32],
    /// The input's patches (a convolution's; empty for a transposed one).
    pub cols: &'a [f32],
    /// Side of the input.
    pub side: usize,
}

impl ConvLayer {
    /// A convolution read from burn's module.
    pub fn conv_of(conv: &Conv2d) -> Result<Self> {
        Self::read(&conv.weight, &conv.bias, false)
    }

    /// A transposed convolution read from burn's module.
    pub fn deconv_of(conv: &ConvTranspose2d) -> Result<Self> {
        Self::read(&conv.weight, &conv.bias, true)
    }

    /// A layer from burn's weights: `[C_out, C_in, k, k]` for a convolution, `[C_in, C_out,
    /// k, k]` for a transposed one.
    fn read(
        weight: &Param<Tensor<4>>,
        bias: &Option<Param<Tensor<1>>>,
        transposed: bool,
    ) -> Result<Self> {
        let [a, b, k, kw] = weight.dims();
        square(k, kw)?;
        let (cin, cout) = if transposed { (a, b) } else { (b, a) };
        let layer = Self {
            cin,
            cout,
            k,
            transposed,
            weight: Vec::new(),
            bias: bias_of(bias, cout)?,
        };
        let weight = if transposed {
            deconv_perm(cout, k).host_of(&to_vec(weight.val())?)
        } else {
            conv_perm(cout, cin, k).host_of(&to_vec(weight.val())?)
        };
        Ok(Self { weight, ..layer })
    }

    /// Values in this layer's host weight layout (weights, gradients or moments) in burn's.
    pub fn burn_weight(&self, host: &[f32]) -> Vec<f32> {
        if self.transposed {
            deconv_perm(self.cout, self.k).burn_of(host)
        } else {
            conv_perm(self.cout, self.cin, self.k).burn_of(host)
        }
    }

    /// Side of the output for an input of side `side`.
    pub fn out_side(&self, side: usize) -> usize {
        if self.transposed {
            (side - 1) * STRIDE + self.k
        } else {
            (side - self.k) / STRIDE + 1
        }
    }

    /// The layer's patches for input side `side` and `channels` per pixel: where the
    /// patches sit (the output of a convolution, the input of a transposed one) and the
    /// side of the image they index into.
    fn patches(&self, side: usize, channels: usize) -> Patches {
        let (grid, side) = if self.transposed {
            (side, self.out_side(side))
        } else {
            (self.out_side(side), side)
        };
        Patches {
            side,
            grid,
            k: self.k,
            channels,
        }
    }

    /// Pre-activation output of `g` images of side `side`. `cols` receives a
    /// convolution's input patches, which its backward pass needs, or a transposed
    /// convolution's output patches (scratch).
    pub fn forward(
        &self,
        input: &[f32],
        g: usize,
        side: usize,
        cols: &mut Vec<f32>,
        threads: Threads,
    ) -> Vec<f32> {
        let patch = self.k * self.k;
        let parallel = threads.parallel();
        if self.transposed {
            let shape = self.patches(side, self.cout);
            let rows = g * shape.grid * shape.grid;
            cols.resize(rows * patch * self.cout, 0.0);
            matmul(
                cols,
                (rows, patch * self.cout, self.cin),
                rm(input, self.cin),
                rm(&self.weight, patch * self.cout),
                false,
                parallel,
            );
            let out_side = self.out_side(side);
            let mut out = vec![0.0f32; g * out_side * out_side * self.cout];
            scatter(cols, &mut out, shape, threads);
            for px in out.chunks_exact_mut(self.cout) {
                px.iter_mut().zip(&self.bias).for_each(|(o, b)| *o += b);
            }
            out
        } else {
            let shape = self.patches(side, self.cin);
            let rows = g * shape.grid * shape.grid;
            cols.resize(rows * patch * self.cin, 0.0);
            gather(input, cols, shape, threads);
            let mut out: Vec<f32> = self.bias.repeat(rows);
            matmul(
                &mut out,
                (rows, self.cout, patch * self.cin),
                rm(cols, patch * self.cin),
                rm(&self.weight, self.cout),
                true,
                parallel,
            );
            out
        }
    }

    /// Given the gradient of the pre-activation output of `g` images and what the forward
    /// pass saw, writes the weight and bias gradients into `grad` and returns the input's
    /// gradient when `want_input`. Runs over rayon's threads.
    pub fn backward(
        &self,
        d_out: &[f32],
        saved: Saved,
        g: usize,
        grad: &mut ConvLayer,
        want_input: bool,
    ) -> Option<Vec<f32>> {
        let threads = Threads::Pool;
        let patch = self.k * self.k;
        grad.bias.fill(0.0);
        add_column_sums(&mut grad.bias, d_out);
        if self.transposed {
            let shape = self.patches(saved.side, self.cout);
            let rows = g * shape.grid * shape.grid;
            let mut d_cols = vec![0.0f32; rows * patch * self.cout];
            gather(d_out, &mut d_cols, shape, threads);
            matmul(
                &mut grad.weight,
                (self.cin, patch * self.cout, rows),
                tr(saved.input, self.cin),
                rm(&d_cols, patch * self.cout),
                false,
                true,
            );
            want_input.then(|| {
                let mut d_in = vec![0.0f32; rows * self.cin];
                matmul(
                    &mut d_in,
                    (rows, self.cin, patch * self.cout),
                    rm(&d_cols, patch * self.cout),
                    tr(&self.weight, patch * self.cout),
                    false,
                    true,
                );
                d_in
            })
        } else {
            let shape = self.patches(saved.side, self.cin);
            let rows = g * shape.grid * shape.grid;
            let width = patch * self.cin;
            matmul(
                &mut grad.weight,
                (width, self.cout, rows),
                tr(saved.cols, width),
                rm(d_out, self.cout),
                false,
                true,
            );
            want_input.then(|| {
                let mut d_cols = vec![0.0f32; rows * width];
                matmul(
                    &mut d_cols,
                    (rows, width, self.cout),
                    rm(d_out, self.cout),
                    tr(&self.weight, self.cout),
                    false,
                    true,
                );
                let mut d_in = vec![0.0f32; g * shape.image_len()];
                scatter(&d_cols, &mut d_in, shape, threads);
                d_in
            })
        }
    }

    /// Zeros in this layer's shape (for gradients and moments).
    pub fn zeros_like(&self) -> Self {
        Self {
            weight: vec![0.0; self.weight.len()],
            bias: vec![0.0; self.bias.len()],
            ..*self
        }
    }
}

/// A dense layer `y = x · W + b`, `W` `[in, out]` row-major.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Dense {
    /// Weights `[in, out]`; rows channels-last for a layer that reads a feature map.
    pub weight: Vec<f32>,
    /// Bias `[out]`.
    pub bias: Vec<f32>,
    /// The `(channels, side)` of the feature map whose flattening it reads, if it reads one:
    /// burn flattens it channels-first, the host channels-last.
    pub feature_map: Option<(usize, usize)>,
}

impl Dense {
    /// A dense layer read from burn's module; with `feature_map`, one that reads the
    /// flattening of that `(channels, side)` map, checked against its input width.
    pub fn of(lin: &Linear, feature_map: Option<(usize, usize)>) -> Result<Self> {
        let [i, o] = lin.weight.dims();
        let w = to_vec(lin.weight.val())?;
        let weight = match feature_map {
            Some((c, s)) if i != c * s * s => {
                return Err(WmError::Data(format!(
                    "the encoder gives {c} x {s} x {s} features, its heads take {i}"
                )));
            }
            Some((c, s)) => flat_perm(c, s, o).host_of(&w),
            None => w,
        };
        Ok(Self {
            weight,
            bias: bias_of(&lin.bias, o)?,
            feature_map,
        })
    }

    /// Values in this layer's host weight layout in burn's.
    pub fn burn_weight(&self, host: &[f32]) -> Vec<f32> {
        match self.feature_map {
            Some((c, s)) => flat_perm(c, s, self.bias.len()).burn_of(host),
            None => host.to_vec(),
        }
    }

    /// `(in, out)` widths.
    pub fn dims(&self) -> (usize, usize) {
        let out = self.bias.len();
        (self.weight.len() / out.max(1), out)
    }

    /// `x · W + b` for the rows of `x`.
    pub fn forward(&self, x: &[f32], threads: Threads) -> Vec<f32> {
        affine(x, &self.weight, &self.bias, threads.parallel())
    }

    /// Weight and bias gradients into `grad`; adds the input's gradient to `d_in`. Runs over
    /// rayon's threads.
    pub fn backward(&self, x: &[f32], d_y: &[f32], grad: &mut Dense, d_in: &mut [f32]) {
        let (i, o) = self.dims();
        let rows = x.len() / i;
        matmul(
            &mut grad.weight,
            (i, o, rows),
            tr(x, i),
            rm(d_y, o),
            false,
            true,
        );
        grad.bias.fill(0.0);
        add_column_sums(&mut grad.bias, d_y);
        matmul(
            d_in,
            (rows, i, o),
            rm(d_y, o),
            tr(&self.weight, o),
            true,
            true,
        );
    }

    /// Zeros in this layer's shape.
    pub fn zeros_like(&self) -> Self {
        Self {
            weight: vec![0.0; self.weight.len()],
            bias: vec![0.0; self.bias.len()],
            feature_map: self.feature_map,
        }
    }
}

fn square(kh: usize, kw: usize) -> Result<()> {
    if kh == kw {
        Ok(())
    } else {
        Err(WmError::Data(format!(
            "the host layers need square kernels, got {kh}x{kw}"
        )))
    }
}

fn bias_of(b: &Option<Param<Tensor<1>>>, n: usize) -> Result<Vec<f32>> {
    match b {
        Some(b) => to_vec(b.val()),
        None => Ok(vec![0.0; n]),
    }
}

/// Where each value of a host layout comes from in burn's layout, and back: index maps
/// `host index → burn index` and `burn index → host index`, both applied as parallel
/// gathers.
struct Perm<F: Fn(usize) -> usize + Sync, G: Fn(usize) -> usize + Sync> {
    to_burn: F,
    to_host: G,
}

impl<F: Fn(usize) -> usize + Sync, G: Fn(usize) -> usize + Sync> Perm<F, G> {
    fn host_of(&self, burn: &[f32]) -> Vec<f32> {
        (0..burn.len())
            .into_par_iter()
            .map(|j| burn[(self.to_burn)(j)])
            .collect()
    }

    fn burn_of(&self, host: &[f32]) -> Vec<f32> {
        (0..host.len())
            .into_par_iter()
            .map(|i| host[(self.to_host)(i)])
            .collect()
    }
}

/// burn conv weights `[co, ci, k, k]` ↔ host `[(ky, kx, ci), co]`.
fn conv_perm(
    co: usize,
    ci: usize,
    k: usize,
) -> Perm<impl Fn(usize) -> usize + Sync, impl Fn(usize) -> usize + Sync> {
    Perm {
        to_burn: move |j| {
            let (row, o) = (j / co, j % co);
            let (kk, i) = (row / ci, row % ci);
            ((o * ci + i) * k + kk / k) * k + kk % k
        },
        to_host: move |src| {
            let (o, rest) = (src / (ci * k * k), src % (ci * k * k));
            let (i, kk) = (rest / (k * k), rest % (k * k));
            (kk * ci + i) * co + o
        },
    }
}

/// burn transposed-conv weights `[ci, co, k, k]` ↔ host `[ci, (ky, kx, co)]`.
fn deconv_perm(
    co: usize,
    k: usize,
) -> Perm<impl Fn(usize) -> usize + Sync, impl Fn(usize) -> usize + Sync> {
    Perm {
        to_burn: move |j| {
            let (i, rest) = (j / (k * k * co), j % (k * k * co));
            let (kk, o) = (rest / co, rest % co);
            (i * co + o) * k * k + kk
        },
        to_host: move |src| {
            let (i, rest) = (src / (co * k * k), src % (co * k * k));
            let (o, kk) = (rest / (k * k), rest % (k * k));
            i * (k * k * co) + kk * co + o
        },
    }
}

/// Dense weights `[c · s · s (channels-first), L]` ↔ rows in channels-last order.
fn flat_perm(
    c: usize,
    s: usize,
    l: usize,
) -> Perm<impl Fn(usize) -> usize + Sync, impl Fn(usize) -> usize + Sync> {
    Perm {
        to_burn: move |j| {
            let (row, col) = (j / l, j % l);
            let (p, ch) = (row / c, row % c);
            (ch * s * s + p) * l + col
        },
        to_host: move |src| {
            let (row, col) = (src / l, src % l);
            let (ch, p) = (row / (s * s), row % (s * s));
            (p * c + ch) * l + col
        },
    }
}
