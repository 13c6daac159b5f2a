//! M's LSTM cell on host buffers, which M's training step on the CPU (`train_step.rs`) and
//! the rollout step (`cell.rs`) share; burn's module ([`Mdrnn::forward`](super::Mdrnn::forward))
//! computes the same cell with tensors, in the same gate order.
//!
//! A row's `4H` gate pre-activations are the input, forget and output gates (sigmoid), then
//! the cell candidate (tanh): `c = σ(f) · c_old + σ(i) · tanh(g)`, `h = σ(o) · tanh(c)`.

use crate::host::sigmoid;

/// Gates with a sigmoid, first in each row of pre-activations: input, forget, output.
pub(crate) const SIGMOID_GATES: usize = 3;

/// Where one row's step writes: the new cell state, its tanh (which the backward pass
/// reads) and the hidden state, `H` values each.
pub(crate) struct CellOut<'a> {
    /// Cell state `c`.
    pub c: &'a mut [f32],
    /// `tanh(c)`.
    pub tanh_c: &'a mut [f32],
    /// Hidden state `h`.
    pub h: &'a mut [f32],
}

/// One LSTM step of one row: activates the `4H` gate pre-activations `gates` in place
/// (σ(i), σ(f), σ(o), tanh(g)) and writes the new state into `out`, from the previous cell
/// state `c_old` (`None`: zero).
pub(crate) fn cell_update(gates: &mut [f32], c_old: Option<&[f32]>, out: CellOut) {
    let hd = out.c.len();
    let (ifo, cell) = gates.split_at_mut(SIGMOID_GATES * hd);
    ifo.iter_mut().for_each(|v| *v = sigmoid(*v));
    cell.iter_mut().for_each(|v| *v = v.tanh());
    for j in 0..hd {
        let old = c_old.map_or(0.0, |c| c[j]);
        let cj = ifo[hd + j] * old + ifo[j] * cell[j];
        let tcj = cj.tanh();
        out.c[j] = cj;
        out.tanh_c[j] = tcj;
        out.h[j] = ifo[2 * hd + j] * tcj;
    }
}
