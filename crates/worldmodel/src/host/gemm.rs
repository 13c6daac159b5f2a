//! Matrix products on host buffers, through the `gemm` crate that burn's CPU backend uses.
//!
//! `gemm` splits a product over tiles of the output, never over the inner dimension, so
//! every output is the same sequence of multiply-adds whatever the number of threads.

use rayon::prelude::*;

/// `dst (m × n) [+]= lhs (m × k) · rhs (k × n)` for strided views: element `(i, j)` of a view
/// with strides `(rs, cs)` is at `i · rs + j · cs`. `parallel` lets a large product use the
/// rayon threads; inside a task that is already one of many, pass false.
pub(crate) fn matmul(
    dst: &mut [f32],
    (m, n, k): (usize, usize, usize),
    lhs: (&[f32], usize, usize),
    rhs: (&[f32], usize, usize),
    accumulate: bool,
    parallel: bool,
) {
    let ((a, a_rs, a_cs), (b, b_rs, b_cs)) = (lhs, rhs);
    if m == 0 || n == 0 {
        return;
    }
    // Bounds: the last element of each view lies inside its slice.
    let last = |rows: usize, cols: usize, rs: usize, cs: usize| (rows - 1) * rs + (cols - 1) * cs;
    assert!(dst.len() > last(m, n, n, 1));
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(0.0);
        }
        return;
    }
    assert!(a.len() > last(m, k, a_rs, a_cs) && b.len() > last(k, n, b_rs, b_cs));
    let parallelism = if parallel && m * n * k >= 1 << 16 && rayon::current_num_threads() > 1 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: every view was checked to lie within its slice above, `dst` is exclusively
    // borrowed and does not overlap the inputs.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// A row-major `rows × cols` matrix as a view.
pub(crate) fn rm(a: &[f32], cols: usize) -> (&[f32], usize, usize) {
    (a, cols, 1)
}

/// The transpose of a row-major matrix of `cols` columns, as a view.
pub(crate) fn tr(a: &[f32], cols: usize) -> (&[f32], usize, usize) {
    (a, 1, cols)
}

/// Column sums of a row-major `rows × cols` matrix added to `out`, rows in order.
pub(crate) fn add_column_sums(out: &mut [f32], a: &[f32]) {
    let off_range = |blk: usize, len: usize| blk * 64..blk * 64 + len;
    let cols = out.len();
    out.par_chunks_mut(64).enumerate().for_each(|(blk, out)| {
        let cols_here = off_range(blk, out.len());
        for row in a.chunks_exact(cols) {
            for (o, v) in out.iter_mut().zip(&row[cols_here.clone()]) {
                *o += v;
            }
        }
    });
}

/// `x · W + b` for the rows of the row-major `x`, `W` `[in, out]` row-major and `b` `[out]`:
/// the bias repeated per row, the product added onto it.
pub(crate) fn affine(x: &[f32], weight: &[f32], bias: &[f32], parallel: bool) -> Vec<f32> {
    let o = bias.len();
    let i = weight.len() / o.max(1);
    let rows = x.len() / i;
    let mut y: Vec<f32> = bias.repeat(rows);
    matmul(
        &mut y,
        (rows, o, i),
        rm(x, i),
        rm(weight, o),
        true,
        parallel,
    );
    y
}
