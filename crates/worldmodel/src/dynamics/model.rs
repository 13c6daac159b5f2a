//! The graph network itself, on host buffers: encode the particles and mesh edges, pass
//! messages along the edges a few times, decode an acceleration per particle. Forward and
//! backward are written out (two-layer ReLU MLPs, residual updates, sums over incoming
//! edges), with every product through [`crate::host::gemm`] and every sum over edges in edge
//! order, so a result never depends on the thread count.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};

use crate::host::{add_column_sums, affine, matmul, rm, tr};

/// Inputs per particle: velocity over the last env step (3), height (1), driven by a picker
/// (1), the picker's motion when driven (3), then for each of the two pickers whether it
/// holds a particle (1), this particle's offset from the picker's centre (3) and the
/// picker's motion over the next step (3): what drags or pushes the cloth reaches every
/// particle at once, not only as far as the messages carry.
pub const NODE_FEATURES: usize = 8 + 2 * 7;
/// Inputs per directed edge: sender minus receiver (3), its length (1), the rest length (1).
pub const EDGE_FEATURES: usize = 5;
/// Outputs per particle: the acceleration over the next env step (3).
pub const OUTPUTS: usize = 3;

/// One dense layer's place in the flat parameter vector: `W` `[i, o]` row-major, then `b`.
#[derive(Clone, Copy, Debug)]
struct Dense {
    w: usize,
    b: usize,
    i: usize,
    o: usize,
}

/// Linear → ReLU → linear.
#[derive(Clone, Copy, Debug)]
struct Mlp {
    first: Dense,
    second: Dense,
}

/// Where each layer's weights are in the parameter vector.
#[derive(Clone, Debug)]
pub(super) struct Layout {
    hidden: usize,
    node_encoder: Mlp,
    edge_encoder: Mlp,
    /// Per message-passing step: the edge update and the node update.
    steps: Vec<(Mlp, Mlp)>,
    decoder: Mlp,
    /// Parameters in all.
    pub len: usize,
}

impl Layout {
    pub(super) fn new(hidden: usize, message_steps: usize) -> Self {
        let mut len = 0;
        let mut dense = |i: usize, o: usize| {
            let d = Dense {
                w: len,
                b: len + i * o,
                i,
                o,
            };
            len += i * o + o;
            d
        };
        let mut mlp = |i: usize, o: usize| Mlp {
            first: dense(i, hidden),
            second: dense(hidden, o),
        };
        let node_encoder = mlp(NODE_FEATURES, hidden);
        let edge_encoder = mlp(EDGE_FEATURES, hidden);
        let steps = (0..message_steps)
            .map(|_| (mlp(3 * hidden, hidden), mlp(2 * hidden, hidden)))
            .collect();
        let decoder = mlp(hidden, OUTPUTS);
        Self {
            hidden,
            node_encoder,
            edge_encoder,
            steps,
            decoder,
            len,
        }
    }

    /// Seeded initial parameters: each layer's weights and biases uniform in ±1/√fan-in
    /// (PyTorch's `nn.Linear`).
    pub(super) fn initial(&self, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut p = vec![0.0; self.len];
        let mut fill = |d: Dense, rng: &mut ChaCha8Rng| {
            let bound = 1.0 / (d.i as f32).sqrt();
            let u = Uniform::new_inclusive(-bound, bound).expect("a finite bound");
            for v in &mut p[d.w..d.b + d.o] {
                *v = u.sample(rng);
            }
        };
        let mut mlps = vec![self.node_encoder, self.edge_encoder];
        mlps.extend(self.steps.iter().flat_map(|&(e, n)| [e, n]));
        mlps.push(self.decoder);
        for m in mlps {
            fill(m.first, &mut rng);
            fill(m.second, &mut rng);
        }
        p
    }
}

/// A batch of graphs of one topology, flattened: `nodes` particles and `edges` directed
/// edges in all, with global node indices.
pub(super) struct Batch<'a> {
    pub senders: &'a [u32],
    pub receivers: &'a [u32],
    /// Normalised node inputs, `nodes × NODE_FEATURES`.
    pub node_inputs: &'a [f32],
    /// Normalised edge inputs, `edges × EDGE_FEATURES`.
    pub edge_inputs: &'a [f32],
}

impl Batch<'_> {
    fn nodes(&self) -> usize {
        self.node_inputs.len() / NODE_FEATURES
    }
}

/// What the backward pass needs of one MLP: its input and its hidden activation.
struct MlpCache {
    input: Vec<f32>,
    hidden: Vec<f32>,
}

/// What the backward pass needs of one edge update: the edge and node latents it read and
/// its hidden activation.
struct EdgeCache {
    edges: Vec<f32>,
    nodes: Vec<f32>,
    hidden: Vec<f32>,
}

/// The forward pass's intermediate values.
pub(super) struct Forward {
    node_encoder: MlpCache,
    edge_encoder: MlpCache,
    steps: Vec<(EdgeCache, MlpCache)>,
    decoder: MlpCache,
    /// The decoded outputs, `nodes × OUTPUTS` (normalised accelerations).
    pub output: Vec<f32>,
}

fn dense(p: &[f32], d: Dense, x: &[f32]) -> Vec<f32> {
    affine(x, &p[d.w..d.b], &p[d.b..d.b + d.o], true)
}

fn mlp(p: &[f32], m: Mlp, input: Vec<f32>) -> (MlpCache, Vec<f32>) {
    let mut hidden = dense(p, m.first, &input);
    for h in &mut hidden {
        *h = h.max(0.0);
    }
    let out = dense(p, m.second, &hidden);
    (MlpCache { input, hidden }, out)
}

/// `x · W` for the weights `W` `[i, o]` at offset `w`.
fn product(p: &[f32], w: usize, (i, o): (usize, usize), x: &[f32]) -> Vec<f32> {
    let rows = x.len() / i;
    let mut y = vec![0.0; rows * o];
    matmul(
        &mut y,
        (rows, o, i),
        rm(x, i),
        rm(&p[w..w + i * o], o),
        false,
        true,
    );
    y
}

/// Adds the gradient of `x · W` (weights `[i, o]` at offset `w`) for output gradient `dy`
/// to `g`; returns the input gradient.
fn product_backward(
    p: &[f32],
    g: &mut [f32],
    w: usize,
    (i, o): (usize, usize),
    x: &[f32],
    dy: &[f32],
) -> Vec<f32> {
    let rows = dy.len() / o;
    matmul(
        &mut g[w..w + i * o],
        (i, o, rows),
        tr(x, i),
        rm(dy, o),
        true,
        true,
    );
    let mut dx = vec![0.0; rows * i];
    matmul(
        &mut dx,
        (rows, i, o),
        rm(dy, o),
        tr(&p[w..w + i * o], o),
        false,
        true,
    );
    dx
}

/// Adds `d`'s weight and bias gradients for input `x` and output gradient `dy` to `g`;
/// returns the input gradient.
fn dense_backward(p: &[f32], g: &mut [f32], d: Dense, x: &[f32], dy: &[f32]) -> Vec<f32> {
    add_column_sums(&mut g[d.b..d.b + d.o], dy);
    product_backward(p, g, d.w, (d.i, d.o), x, dy)
}

fn add(a: &mut [f32], b: &[f32]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
}

fn mlp_backward(p: &[f32], g: &mut [f32], m: Mlp, cache: &MlpCache, dy: &[f32]) -> Vec<f32> {
    let mut dh = dense_backward(p, g, m.second, &cache.hidden, dy);
    for (d, &h) in dh.iter_mut().zip(&cache.hidden) {
        if h <= 0.0 {
            *d = 0.0;
        }
    }
    dense_backward(p, g, m.first, &cache.input, &dh)
}

/// The edge update `MLP([e, v_s, v_r])`, its first layer split by the three parts of its
/// input: `e · W_e + b` per edge, `v · W_s` and `v · W_r` once per node, then summed per
/// edge, so that a node's latent is multiplied once, not once per edge it touches.
fn edge_update(
    p: &[f32],
    m: Mlp,
    h: usize,
    (e, v): (&[f32], &[f32]),
    batch: &Batch<'_>,
) -> (EdgeCache, Vec<f32>) {
    let first = m.first;
    let mut hidden = affine(
        e,
        &p[first.w..first.w + h * h],
        &p[first.b..first.b + h],
        true,
    );
    let from_sender = product(p, first.w + h * h, (h, h), v);
    let from_receiver = product(p, first.w + 2 * h * h, (h, h), v);
    for (j, (&s, &r)) in batch.senders.iter().zip(batch.receivers).enumerate() {
        let row = &mut hidden[j * h..(j + 1) * h];
        add(row, &from_sender[s as usize * h..(s as usize + 1) * h]);
        add(row, &from_receiver[r as usize * h..(r as usize + 1) * h]);
    }
    for x in &mut hidden {
        *x = x.max(0.0);
    }
    let out = dense(p, m.second, &hidden);
    let cache = EdgeCache {
        edges: e.to_vec(),
        nodes: v.to_vec(),
        hidden,
    };
    (cache, out)
}

/// The backward pass of [`edge_update`]: adds its parameter gradients to `g` and the
/// gradients of its inputs to `de` and `dv`.
#[allow(clippy::too_many_arguments)]
fn edge_update_backward(
    p: &[f32],
    g: &mut [f32],
    m: Mlp,
    h: usize,
    cache: &EdgeCache,
    batch: &Batch<'_>,
    d_out: &[f32],
    (de, dv): (&mut [f32], &mut [f32]),
) {
    let first = m.first;
    let mut dz = dense_backward(p, g, m.second, &cache.hidden, d_out);
    for (d, &x) in dz.iter_mut().zip(&cache.hidden) {
        if x <= 0.0 {
            *d = 0.0;
        }
    }
    add_column_sums(&mut g[first.b..first.b + h], &dz);
    add(
        de,
        &product_backward(p, g, first.w, (h, h), &cache.edges, &dz),
    );
    let nodes = cache.nodes.len() / h;
    let (mut d_sender, mut d_receiver) = (vec![0.0; nodes * h], vec![0.0; nodes * h]);
    for (j, (&s, &r)) in batch.senders.iter().zip(batch.receivers).enumerate() {
        let row = &dz[j * h..(j + 1) * h];
        add(&mut d_sender[s as usize * h..(s as usize + 1) * h], row);
        add(&mut d_receiver[r as usize * h..(r as usize + 1) * h], row);
    }
    let w = first.w + h * h;
    add(
        dv,
        &product_backward(p, g, w, (h, h), &cache.nodes, &d_sender),
    );
    let w = first.w + 2 * h * h;
    add(
        dv,
        &product_backward(p, g, w, (h, h), &cache.nodes, &d_receiver),
    );
}

impl Layout {
    /// The forward pass over `batch`.
    pub(super) fn forward(&self, p: &[f32], batch: &Batch<'_>) -> Forward {
        let h = self.hidden;
        let nodes = batch.nodes();
        let (node_encoder, mut v) = mlp(p, self.node_encoder, batch.node_inputs.to_vec());
        let (edge_encoder, mut e) = mlp(p, self.edge_encoder, batch.edge_inputs.to_vec());
        let mut steps = Vec::with_capacity(self.steps.len());
        for &(edge_mlp, node_mlp) in &self.steps {
            let (edge_cache, de) = edge_update(p, edge_mlp, h, (&e, &v), batch);
            add(&mut e, &de);
            let mut rows = vec![0.0; nodes * 2 * h];
            for (n, row) in rows.chunks_exact_mut(2 * h).enumerate() {
                row[..h].copy_from_slice(&v[n * h..(n + 1) * h]);
            }
            for (i, &r) in batch.receivers.iter().enumerate() {
                let agg = &mut rows[r as usize * 2 * h + h..(r as usize + 1) * 2 * h];
                add(agg, &e[i * h..(i + 1) * h]);
            }
            let (node_cache, dv) = mlp(p, node_mlp, rows);
            add(&mut v, &dv);
            steps.push((edge_cache, node_cache));
        }
        let (decoder, output) = mlp(p, self.decoder, v);
        Forward {
            node_encoder,
            edge_encoder,
            steps,
            decoder,
            output,
        }
    }

    /// Adds the gradient of the loss with respect to every parameter to `g`, given the
    /// loss's gradient `d_output` with respect to the forward pass's output.
    pub(super) fn backward(
        &self,
        p: &[f32],
        g: &mut [f32],
        batch: &Batch<'_>,
        fwd: &Forward,
        d_output: &[f32],
    ) {
        let h = self.hidden;
        let mut dv = mlp_backward(p, g, self.decoder, &fwd.decoder, d_output);
        let mut de = vec![0.0; batch.senders.len() * h];
        for (&(edge_mlp, node_mlp), (edge_cache, node_cache)) in
            self.steps.iter().zip(&fwd.steps).rev()
        {
            // v ← v + node_mlp([v, Σ e]).
            let d_rows = mlp_backward(p, g, node_mlp, node_cache, &dv);
            for (n, row) in d_rows.chunks_exact(2 * h).enumerate() {
                add(&mut dv[n * h..(n + 1) * h], &row[..h]);
            }
            for (i, &r) in batch.receivers.iter().enumerate() {
                let agg = &d_rows[r as usize * 2 * h + h..(r as usize + 1) * 2 * h];
                add(&mut de[i * h..(i + 1) * h], agg);
            }
            // e ← e + edge_mlp([e, v_s, v_r]).
            let d_e = de.clone();
            edge_update_backward(
                p,
                g,
                edge_mlp,
                h,
                edge_cache,
                batch,
                &d_e,
                (&mut de, &mut dv),
            );
        }
        mlp_backward(p, g, self.edge_encoder, &fwd.edge_encoder, &de);
        mlp_backward(p, g, self.node_encoder, &fwd.node_encoder, &dv);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    /// A triangle of three nodes, both ways round.
    fn batch_inputs(rng: &mut ChaCha8Rng) -> (Vec<u32>, Vec<u32>, Vec<f32>, Vec<f32>) {
        let senders = vec![0, 1, 1, 2, 2, 0];
        let receivers = vec![1, 0, 2, 1, 0, 2];
        let mut f = |n: usize| {
            (0..n)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect::<Vec<f32>>()
        };
        let nodes = f(3 * NODE_FEATURES);
        let edges = f(6 * EDGE_FEATURES);
        (senders, receivers, nodes, edges)
    }

    #[test]
    fn the_backward_pass_is_the_gradient_of_the_forward_pass() {
        let layout = Layout::new(6, 2);
        let p = layout.initial(3);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (senders, receivers, nodes, edges) = batch_inputs(&mut rng);
        let batch = Batch {
            senders: &senders,
            receivers: &receivers,
            node_inputs: &nodes,
            edge_inputs: &edges,
        };
        let weights: Vec<f32> = (0..3 * OUTPUTS)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        // loss = Σ w · output: its gradient with respect to the output is w.
        let loss = |p: &[f32]| -> f64 {
            let out = layout.forward(p, &batch).output;
            out.iter()
                .zip(&weights)
                .map(|(o, w)| f64::from(o * w))
                .sum()
        };
        let mut g = vec![0.0; layout.len];
        layout.backward(&p, &mut g, &batch, &layout.forward(&p, &batch), &weights);
        // One-sided differences: where the forward and the backward one disagree, a ReLU
        // switches within the step (a kink), and the parameter is passed over.
        let base = loss(&p);
        let slopes = |k: usize, eps: f32| {
            let (mut hi, mut lo) = (p.clone(), p.clone());
            hi[k] += eps;
            lo[k] -= eps;
            let e = f64::from(eps);
            ((loss(&hi) - base) / e, (base - loss(&lo)) / e)
        };
        let (mut checked, mut kinks, mut non_zero) = (0, 0, 0);
        for k in (0..layout.len).step_by(3) {
            let (ahead, behind) = slopes(k, 5e-4);
            let fine = 0.5 * (ahead + behind);
            if (ahead - behind).abs() > 1e-3 + 1e-2 * fine.abs() {
                kinks += 1;
                continue;
            }
            let err = (fine - f64::from(g[k])).abs();
            assert!(
                err < 1e-3 + 1e-2 * fine.abs(),
                "parameter {k}: backward {} numeric {fine}",
                g[k]
            );
            checked += 1;
            non_zero += usize::from(g[k] != 0.0);
        }
        assert!(
            kinks * 5 < checked,
            "{kinks} kinks among {checked} parameters"
        );
        assert!(
            4 * non_zero > checked,
            "{non_zero} of {checked} gradients are non-zero"
        );
    }

    #[test]
    fn initialisation_is_seeded() {
        let layout = Layout::new(8, 3);
        assert_eq!(layout.initial(1), layout.initial(1));
        assert_ne!(layout.initial(1), layout.initial(2));
        let expected = (NODE_FEATURES * 8 + 8 + 8 * 8 + 8)
            + (5 * 8 + 8 + 8 * 8 + 8)
            + 3 * ((24 * 8 + 8 + 8 * 8 + 8) + (16 * 8 + 8 + 8 * 8 + 8))
            + (8 * 8 + 8 + 8 * 3 + 3);
        assert_eq!(layout.len, expected);
    }
}
