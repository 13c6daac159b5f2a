//! A learned cloth model: a mesh graph network over the cloth's particles that predicts the
//! next env step, after Pfaff et al.'s MeshGraphNets (ICLR 2021) and Lin et al.'s VCD
//! (CoRL 2021).
//!
//! - [`graph`]: the cloth graph, one node per particle, directed mesh edges with rest
//!   lengths found from the flat cloth a rollout starts from.
//! - `model`: encode–process–decode on host buffers, forward and backward written out.
//! - [`GraphDynamics`]: the trained model with its normalisation statistics, one env step
//!   at a time ([`GraphDynamics::step`]), and [`train_dynamics`] on rollouts with particles
//!   (`clothwm collect --particles`).
//!
//! What it sees and predicts, per particle: its velocity over the last env step, its height,
//! whether a picker drives it, and where it is from each picker's centre and how that
//! picker moves (a picker pushes the cloth it passes through); it predicts the acceleration over the next env step, and
//! `x' = x + v + a`. A held particle is not predicted: it moves with its picker (VCD's
//! design), so the network learns only how the rest of the cloth follows. Inputs and targets
//! are normalised by statistics of the training data, and training adds Gaussian noise to
//! the input positions so that the model learns to correct its own drift (the two levers
//! MeshGraphNets names for stable long rollouts). After each predicted step a few passes
//! put every mesh edge back to its rest length: without them the predicted cloth shrinks.

pub mod graph;
mod model;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use graph::ClothGraph;
use model::{Batch, EDGE_FEATURES, Layout, NODE_FEATURES, OUTPUTS};

use crate::adam::{AdamParams, adam_update};
use crate::data::Standardizer;
use crate::{Result, WmError};
use dataset::Rollout;

/// The graph network's size and training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicsConfig {
    /// Width of every latent and hidden layer. Default 64.
    pub hidden: usize,
    /// Message-passing steps (MeshGraphNets: 15). Default 5.
    pub message_steps: usize,
    /// Mesh edges join particles closer than this many grid spacings at rest: 1.5 gives
    /// the 8 neighbours of a grid particle. Default 1.5.
    pub reach: f32,
    /// Standard deviation of the noise added to the input positions in training, metres.
    /// Default 0.0003.
    pub noise_std_m: f32,
    /// Adam's learning rate at the start. Default 0.001.
    pub learning_rate: f64,
    /// The learning rate decays exponentially to this fraction of itself by the last step.
    /// Default 0.1.
    pub final_learning_rate_fraction: f64,
    /// Passes over the training samples. Default 10.
    pub epochs: usize,
    /// Samples (env steps) per gradient step. Default 2.
    pub batch_size: usize,
    /// Fraction of the rollouts held out for the open-loop errors (at least one). Default 0.1.
    pub holdout_fraction: f64,
    /// Open-loop horizons reported, env steps. Default [1, 5, 10, 25].
    pub horizons: Vec<usize>,
    /// Open-loop rollouts start every this many steps of a held-out rollout. Default 5.
    pub eval_stride: usize,
    /// Seed of the initialisation, the shuffling and the noise. Default 0.
    pub seed: u64,
    /// After each predicted step, this many passes that put every mesh edge back to its
    /// rest length (held particles stay), so that the predicted cloth cannot shrink or
    /// stretch; 0 leaves the network's prediction as it is. Default 10 (10 steps ahead on
    /// quick: 0.72 → 0.64 × "nothing moves").
    pub projection_iterations: usize,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        Self {
            hidden: 64,
            message_steps: 5,
            reach: 1.5,
            noise_std_m: 3e-4,
            learning_rate: 1e-3,
            final_learning_rate_fraction: 0.1,
            epochs: 10,
            batch_size: 2,
            holdout_fraction: 0.1,
            horizons: vec![1, 5, 10, 25],
            eval_stride: 5,
            seed: 0,
            projection_iterations: 10,
        }
    }
}

impl DynamicsConfig {
    /// Checks every value is in range; the error names the key.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let positive = [
            ("hidden", self.hidden),
            ("message_steps", self.message_steps),
            ("epochs", self.epochs),
            ("batch_size", self.batch_size),
            ("eval_stride", self.eval_stride),
        ];
        if let Some((key, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(format!("dynamics.{key} must be at least 1"));
        }
        if !(self.reach.is_finite() && self.reach > 1.0) {
            return Err(format!(
                "dynamics.reach = {}: needs more than 1 grid spacing",
                self.reach
            ));
        }
        if !(self.noise_std_m.is_finite() && self.noise_std_m >= 0.0) {
            return Err(format!(
                "dynamics.noise_std_m = {}: needs >= 0",
                self.noise_std_m
            ));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!(
                "dynamics.learning_rate = {}: needs > 0",
                self.learning_rate
            ));
        }
        if !(self.final_learning_rate_fraction > 0.0 && self.final_learning_rate_fraction <= 1.0) {
            return Err("dynamics.final_learning_rate_fraction must be in (0, 1]".into());
        }
        if !(self.holdout_fraction > 0.0 && self.holdout_fraction < 1.0) {
            return Err("dynamics.holdout_fraction must be in (0, 1)".into());
        }
        if self.horizons.is_empty() || self.horizons.contains(&0) {
            return Err("dynamics.horizons must list horizons of at least 1 step".into());
        }
        Ok(())
    }
}

/// Mean and standard deviation of each input and output, for normalisation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Statistics {
    /// Node inputs.
    pub node: Standardizer,
    /// Edge inputs.
    pub edge: Standardizer,
    /// Accelerations.
    pub target: Standardizer,
}

/// One env step's inputs: the positions before the last step and now (`N × 3` each), and
/// the particles the pickers drive over the next step with their motion.
#[derive(Clone, Copy, Debug)]
pub struct StepInput<'a> {
    /// Positions one env step ago.
    pub previous: &'a [f32],
    /// Positions now.
    pub current: &'a [f32],
    /// What the pickers do over the step.
    pub control: &'a Control,
}

/// The raw (unnormalised) node and edge inputs of a step.
fn features(graph: &ClothGraph, input: &StepInput<'_>) -> (Vec<f32>, Vec<f32>) {
    let (prev, cur) = (input.previous, input.current);
    let mut nodes = vec![0.0; graph.nodes * NODE_FEATURES];
    for (n, row) in nodes.chunks_exact_mut(NODE_FEATURES).enumerate() {
        for k in 0..3 {
            row[k] = cur[3 * n + k] - prev[3 * n + k];
        }
        row[3] = cur[3 * n + 1];
    }
    for &(held, motion) in &input.control.driven {
        let row = &mut nodes[held * NODE_FEATURES..(held + 1) * NODE_FEATURES];
        row[4] = 1.0;
        row[5..8].copy_from_slice(&motion);
    }
    for (k, picker) in input.control.pickers.iter().enumerate().take(2) {
        for (n, row) in nodes.chunks_exact_mut(NODE_FEATURES).enumerate() {
            let features = &mut row[8 + 7 * k..8 + 7 * (k + 1)];
            features[0] = f32::from(u8::from(picker.holds));
            for d in 0..3 {
                features[1 + d] = cur[3 * n + d] - picker.centre[d];
                features[4 + d] = picker.motion[d];
            }
        }
    }
    let mut edges = Vec::with_capacity(graph.edges() * EDGE_FEATURES);
    for ((&s, &r), &rest) in graph.senders.iter().zip(&graph.receivers).zip(&graph.rest) {
        let (s, r) = (3 * s as usize, 3 * r as usize);
        let d = [
            cur[s] - cur[r],
            cur[s + 1] - cur[r + 1],
            cur[s + 2] - cur[r + 2],
        ];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        edges.extend_from_slice(&[d[0], d[1], d[2], len, rest]);
    }
    (nodes, edges)
}

/// The acceleration of each particle over a step: `next − current − (current − previous)`.
fn accelerations(input: &StepInput<'_>, next: &[f32]) -> Vec<f32> {
    let (prev, cur) = (input.previous, input.current);
    (0..next.len())
        .map(|i| next[i] - cur[i] - (cur[i] - prev[i]))
        .collect()
}

/// The learned cloth model: the network's parameters and its normalisation statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraphDynamics {
    /// Width of the latent layers.
    pub hidden: usize,
    /// Message-passing steps.
    pub message_steps: usize,
    /// Mesh edges' reach in grid spacings (the graph of a cloth is built from its rest
    /// state with it).
    pub reach: f32,
    /// Normalisation statistics.
    pub statistics: Statistics,
    /// Every parameter, layer by layer.
    pub params: Vec<f32>,
    /// Passes of edge-length projection after each predicted step
    /// ([`DynamicsConfig::projection_iterations`]).
    #[serde(default)]
    pub projection_iterations: usize,
}

impl GraphDynamics {
    fn layout(&self) -> Layout {
        Layout::new(self.hidden, self.message_steps)
    }

    /// The graph of a cloth whose rest state is `rest` (`N × 3`).
    pub fn graph(&self, rest: &[f32]) -> Result<ClothGraph> {
        ClothGraph::from_rest(rest, self.reach)
    }

    /// Normalised batch inputs of several steps of one cloth.
    fn batch_inputs(&self, graph: &ClothGraph, inputs: &[StepInput<'_>]) -> BatchInputs {
        let mut b = BatchInputs::default();
        for (k, input) in inputs.iter().enumerate() {
            let (mut nodes, mut edges) = features(graph, input);
            self.statistics.node.apply_in_place(&mut nodes);
            self.statistics.edge.apply_in_place(&mut edges);
            b.nodes.extend(nodes);
            b.edges.extend(edges);
            let offset = (k * graph.nodes) as u32;
            b.senders.extend(graph.senders.iter().map(|s| s + offset));
            b.receivers
                .extend(graph.receivers.iter().map(|r| r + offset));
        }
        b
    }

    /// The positions one env step later for each input (`N × 3` each): the network's
    /// acceleration for free particles, the picker's motion for held ones.
    pub fn step(&self, graph: &ClothGraph, inputs: &[StepInput<'_>]) -> Result<Vec<Vec<f32>>> {
        for input in inputs {
            check_input(graph, input)?;
        }
        let b = self.batch_inputs(graph, inputs);
        let out = self.layout().forward(&self.params, &b.batch()).output;
        let Standardizer { mean, std } = &self.statistics.target;
        Ok(inputs
            .iter()
            .zip(out.chunks_exact(graph.nodes * OUTPUTS))
            .map(|(input, out)| {
                let (prev, cur) = (input.previous, input.current);
                let mut next: Vec<f32> = (0..cur.len())
                    .map(|i| {
                        let a = out[i] * std[i % 3] + mean[i % 3];
                        cur[i] + (cur[i] - prev[i]) + a
                    })
                    .collect();
                for &(n, m) in &input.control.driven {
                    for k in 0..3 {
                        next[3 * n + k] = cur[3 * n + k] + m[k];
                    }
                }
                project(graph, &mut next, input.control, self.projection_iterations);
                next
            })
            .collect())
    }

    /// Writes the model as JSON (through a temporary file, then renamed).
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        let json = serde_json::to_vec(self).map_err(|e| WmError::Data(e.to_string()))?;
        atomicio::write_creating_dirs(path, json).map_err(|source| WmError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads a model [`save`](Self::save) wrote.
    pub fn load(path: &std::path::Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| WmError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let model: Self = serde_json::from_slice(&bytes).map_err(|e| {
            WmError::Data(format!(
                "{}: not a graph dynamics model: {e}",
                path.display()
            ))
        })?;
        if model.params.len() != model.layout().len {
            return Err(WmError::ParamCount {
                expected: model.layout().len,
                got: model.params.len(),
            });
        }
        Ok(model)
    }
}

/// `iterations` Gauss–Seidel passes over the mesh edges (each once, in edge order) that
/// move both ends of an edge along it until it has its rest length, held particles fixed.
fn project(graph: &ClothGraph, x: &mut [f32], control: &Control, iterations: usize) {
    let free: Vec<f32> = (0..graph.nodes)
        .map(|n| if control.drives(n) { 0.0 } else { 1.0 })
        .collect();
    for _ in 0..iterations {
        for ((&s, &r), &rest) in graph.senders.iter().zip(&graph.receivers).zip(&graph.rest) {
            let (s, r) = (s as usize, r as usize);
            let w = free[s] + free[r];
            if s > r || w == 0.0 {
                continue;
            }
            let d: [f32; 3] = std::array::from_fn(|k| x[3 * s + k] - x[3 * r + k]);
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if len < 1e-9 {
                continue;
            }
            let c = (len - rest) / (len * w);
            for k in 0..3 {
                x[3 * s + k] -= free[s] * c * d[k];
                x[3 * r + k] += free[r] * c * d[k];
            }
        }
    }
}

fn check_input(graph: &ClothGraph, input: &StepInput<'_>) -> Result<()> {
    let want = 3 * graph.nodes;
    if input.previous.len() != want || input.current.len() != want {
        return Err(WmError::Data(format!(
            "a step of this cloth needs {want} position values, got {} and {}",
            input.previous.len(),
            input.current.len()
        )));
    }
    if let Some(&(n, _)) = input.control.driven.iter().find(|(n, _)| *n >= graph.nodes) {
        return Err(WmError::Data(format!(
            "particle {n} is driven, but the cloth has {}",
            graph.nodes
        )));
    }
    Ok(())
}

#[derive(Default)]
struct BatchInputs {
    nodes: Vec<f32>,
    edges: Vec<f32>,
    senders: Vec<u32>,
    receivers: Vec<u32>,
}

impl BatchInputs {
    fn batch(&self) -> Batch<'_> {
        Batch {
            senders: &self.senders,
            receivers: &self.receivers,
            node_inputs: &self.nodes,
            edge_inputs: &self.edges,
        }
    }
}

/// A held particle and its picker's motion over the next env step.
pub type Driven = (usize, [f32; 3]);

/// One picker over one env step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PickerMotion {
    /// Its centre at the start of the step, metres.
    pub centre: [f32; 3],
    /// Its motion over the step, metres.
    pub motion: [f32; 3],
    /// Whether it holds a particle after the step.
    pub holds: bool,
}

/// What the pickers do over one env step: each picker's centre and motion (a picker pushes
/// the cloth it moves through, holding or not), and the particles they hold, which move
/// with them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Control {
    /// Each picker, in order.
    pub pickers: Vec<PickerMotion>,
    /// Each held particle with its picker's motion.
    pub driven: Vec<Driven>,
}

impl Control {
    fn drives(&self, particle: usize) -> bool {
        self.driven.iter().any(|d| d.0 == particle)
    }
}

/// What the pickers do in step `t` of `r`: their motion over it, and the particles held
/// after it.
pub fn control_at(r: &Rollout, t: usize) -> Control {
    let (Some(held), Some(before), Some(after)) =
        (r.held_at(t), r.pickers_at(t), r.pickers_at(t + 1))
    else {
        return Control::default();
    };
    let pickers: Vec<PickerMotion> = held
        .iter()
        .enumerate()
        .map(|(i, &h)| PickerMotion {
            centre: std::array::from_fn(|k| before[3 * i + k]),
            motion: std::array::from_fn(|k| after[3 * i + k] - before[3 * i + k]),
            holds: h >= 0,
        })
        .collect();
    let driven = held
        .iter()
        .zip(&pickers)
        .filter(|(h, _)| **h >= 0)
        .map(|(&h, p)| (h as usize, p.motion))
        .collect();
    Control { pickers, driven }
}

/// The input of step `t` of rollout `r` (the cloth at rest before the first step).
fn step_input<'a>(r: &'a Rollout, t: usize, control: &'a Control) -> StepInput<'a> {
    let current = r.particles_at(t).unwrap_or_default();
    StepInput {
        previous: r.particles_at(t.saturating_sub(1)).unwrap_or(current),
        current,
        control,
    }
}

/// Open-loop error at one horizon: the model's and "nothing moves"'s mean squared particle
/// position error (m²: the squared distance, averaged over particles and start points).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopError {
    /// Env steps ahead.
    pub steps: usize,
    /// The model's error.
    pub model: f64,
    /// The error of predicting that nothing moves.
    pub nothing_moves: f64,
}

/// What [`train_dynamics`] reports after each epoch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DynamicsEpoch {
    /// Epoch, from 1.
    pub epoch: usize,
    /// Mean training loss (normalised accelerations, squared).
    pub train_loss: f64,
    /// One-step mean squared position error on the held-out rollouts, m².
    pub heldout_one_step: f64,
    /// Seconds since training began.
    pub seconds: f64,
}

/// The result of [`train_dynamics`].
pub struct TrainedDynamics {
    /// The model after the last epoch.
    pub model: GraphDynamics,
    /// The cloth graph it was trained on.
    pub graph: ClothGraph,
    /// Each epoch's losses.
    pub epochs: Vec<DynamicsEpoch>,
    /// Open-loop errors on the held-out rollouts at each configured horizon.
    pub open_loop: Vec<OpenLoopError>,
    /// Indices of the held-out rollouts.
    pub heldout: Vec<usize>,
}

/// Checks that every rollout stores particles of one cloth.
fn check_rollouts(rollouts: &[Rollout]) -> Result<()> {
    let Some(first) = rollouts.first() else {
        return Err(WmError::Data("no rollouts to train on".into()));
    };
    for (i, r) in rollouts.iter().enumerate() {
        if !r.has_particles() {
            return Err(WmError::Data(format!(
                "rollout {i} has no particles; collect with `clothwm collect --particles`"
            )));
        }
        if r.num_particles != first.num_particles {
            return Err(WmError::Data(format!(
                "rollout {i} has {} particles, rollout 0 {}: the model learns one cloth (collect without variations)",
                r.num_particles, first.num_particles
            )));
        }
    }
    Ok(())
}

/// Trains the graph network on `rollouts` (all of one cloth, with particles), holding out
/// the last `holdout_fraction` of them for the open-loop errors. `on_epoch` sees each
/// epoch's losses as it ends. Deterministic for a seed, whatever the thread count.
pub fn train_dynamics(
    rollouts: &[Rollout],
    config: &DynamicsConfig,
    on_epoch: &mut dyn FnMut(&DynamicsEpoch),
) -> Result<TrainedDynamics> {
    config.validate().map_err(WmError::Config)?;
    check_rollouts(rollouts)?;
    if rollouts.len() < 2 {
        return Err(WmError::Data(
            "training a dynamics model needs at least 2 rollouts (one is held out)".into(),
        ));
    }
    let n_held = ((rollouts.len() as f64 * config.holdout_fraction).ceil() as usize)
        .clamp(1, rollouts.len() - 1);
    let split = rollouts.len() - n_held;
    let (train, held) = rollouts.split_at(split);
    let graph = ClothGraph::from_rest(train[0].particles_at(0).unwrap_or_default(), config.reach)?;
    let samples: Vec<(usize, usize)> = train
        .iter()
        .enumerate()
        .flat_map(|(i, r)| (0..r.len()).map(move |t| (i, t)))
        .collect();
    let controls: Vec<Vec<Control>> = train
        .iter()
        .map(|r| (0..r.len()).map(|t| control_at(r, t)).collect())
        .collect();
    let statistics = statistics(&graph, train, &controls, &samples)?;
    let layout = Layout::new(config.hidden, config.message_steps);
    let mut model = GraphDynamics {
        hidden: config.hidden,
        message_steps: config.message_steps,
        reach: config.reach,
        statistics,
        params: layout.initial(config.seed),
        projection_iterations: config.projection_iterations,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed);
    let noise =
        Normal::new(0.0f32, config.noise_std_m).map_err(|e| WmError::Config(e.to_string()))?;
    let (mut m, mut v) = (vec![0.0; layout.len], vec![0.0; layout.len]);
    let steps_per_epoch = samples.len().div_ceil(config.batch_size);
    let total_steps = (steps_per_epoch * config.epochs).max(1) as f64;
    let mut step = 0u64;
    let start = std::time::Instant::now();
    let mut epochs = Vec::new();
    for epoch in 1..=config.epochs {
        let mut order = samples.clone();
        order.shuffle(&mut rng);
        let mut loss_sum = 0.0;
        for chunk in order.chunks(config.batch_size) {
            // Noisy current positions (held particles stay exact), drawn in sample order.
            let noisy: Vec<Vec<f32>> = chunk
                .iter()
                .map(|&(i, t)| {
                    let mut cur = train[i].particles_at(t).unwrap_or_default().to_vec();
                    let control = &controls[i][t];
                    for (n, p) in cur.chunks_exact_mut(3).enumerate() {
                        if !control.drives(n) {
                            p.iter_mut().for_each(|x| *x += noise.sample(&mut rng));
                        }
                    }
                    cur
                })
                .collect();
            let inputs: Vec<StepInput<'_>> = chunk
                .iter()
                .zip(&noisy)
                .map(|(&(i, t), cur)| StepInput {
                    current: cur,
                    ..step_input(&train[i], t, &controls[i][t])
                })
                .collect();
            let targets: Vec<f32> = chunk
                .iter()
                .zip(&inputs)
                .flat_map(|(&(i, t), input)| {
                    accelerations(input, train[i].particles_at(t + 1).unwrap_or_default())
                })
                .collect();
            let mask: Vec<bool> = chunk
                .iter()
                .flat_map(|&(i, t)| {
                    let control = &controls[i][t];
                    (0..graph.nodes).map(move |n| !control.drives(n))
                })
                .collect();
            let b = model.batch_inputs(&graph, &inputs);
            let fwd = layout.forward(&model.params, &b.batch());
            let Standardizer { mean, std } = &model.statistics.target;
            let count = (mask.iter().filter(|&&f| f).count() * OUTPUTS).max(1) as f32;
            let mut d_out = vec![0.0; fwd.output.len()];
            let mut loss = 0.0f64;
            for (i, (d, (&o, &a))) in d_out
                .iter_mut()
                .zip(fwd.output.iter().zip(&targets))
                .enumerate()
            {
                if mask[i / OUTPUTS] {
                    let target = (a - mean[i % 3]) / std[i % 3];
                    loss += f64::from((o - target).powi(2));
                    *d = 2.0 * (o - target) / count;
                }
            }
            loss_sum += loss / f64::from(count);
            let mut g = vec![0.0; layout.len];
            layout.backward(&model.params, &mut g, &b.batch(), &fwd, &d_out);
            step += 1;
            let lr = config.learning_rate
                * config
                    .final_learning_rate_fraction
                    .powf((step - 1) as f64 / total_steps);
            adam_update(
                AdamParams::default(),
                step,
                lr as f32,
                &mut model.params,
                (&mut m, &mut v),
                &g,
            );
        }
        let report = DynamicsEpoch {
            epoch,
            train_loss: loss_sum / steps_per_epoch.max(1) as f64,
            heldout_one_step: open_loop_errors(&model, &graph, held, &[1], 1)?[0].model,
            seconds: start.elapsed().as_secs_f64(),
        };
        if !report.train_loss.is_finite() {
            return Err(WmError::Data(format!(
                "the training loss became {} in epoch {epoch}; lower dynamics.learning_rate",
                report.train_loss
            )));
        }
        on_epoch(&report);
        epochs.push(report);
    }
    let open_loop = open_loop_errors(&model, &graph, held, &config.horizons, config.eval_stride)?;
    Ok(TrainedDynamics {
        model,
        graph,
        epochs,
        open_loop,
        heldout: (split..rollouts.len()).collect(),
    })
}

/// Normalisation statistics from up to 256 evenly spread training samples.
fn statistics(
    graph: &ClothGraph,
    train: &[Rollout],
    controls: &[Vec<Control>],
    samples: &[(usize, usize)],
) -> Result<Statistics> {
    let every = samples.len().div_ceil(256).max(1);
    let (mut nodes, mut edges, mut targets) = (Vec::new(), Vec::new(), Vec::new());
    for &(i, t) in samples.iter().step_by(every) {
        let input = step_input(&train[i], t, &controls[i][t]);
        let (n, e) = features(graph, &input);
        nodes.extend(n);
        edges.extend(e);
        let a = accelerations(&input, train[i].particles_at(t + 1).unwrap_or_default());
        for (node, acc) in a.chunks_exact(3).enumerate() {
            if !input.control.drives(node) {
                targets.extend_from_slice(acc);
            }
        }
    }
    if targets.is_empty() {
        return Err(WmError::Data(
            "every particle of the training data is held: nothing to learn".into(),
        ));
    }
    Ok(Statistics {
        node: Standardizer::fit(&nodes, NODE_FEATURES)?,
        edge: Standardizer::fit(&edges, EDGE_FEATURES)?,
        target: Standardizer::fit(&targets, OUTPUTS)?,
    })
}

/// Open-loop errors of `model` on `rollouts` at each of `horizons`: from every
/// `stride`-th step that leaves room for the horizon, the model is rolled forward on its
/// own predictions, the pickers' grasps and motions taken from the rollout.
pub fn open_loop_errors(
    model: &GraphDynamics,
    graph: &ClothGraph,
    rollouts: &[Rollout],
    horizons: &[usize],
    stride: usize,
) -> Result<Vec<OpenLoopError>> {
    check_rollouts(rollouts)?;
    let longest = horizons.iter().copied().max().unwrap_or(1);
    let starts: Vec<(usize, usize)> = rollouts
        .iter()
        .enumerate()
        .flat_map(|(i, r)| {
            let last = r
                .len()
                .saturating_sub(horizons.iter().copied().min().unwrap_or(1));
            (0..=last).step_by(stride.max(1)).map(move |t| (i, t))
        })
        .collect();
    // Each start's errors per horizon (None beyond the rollout's end), summed in order.
    let per_start: Vec<Vec<Option<(f64, f64)>>> = starts
        .par_iter()
        .map(|&(i, t0)| -> Result<Vec<Option<(f64, f64)>>> {
            let r = &rollouts[i];
            let predicted = open_loop(model, graph, r, t0, longest)?;
            let start = r.particles_at(t0).unwrap_or_default();
            Ok(horizons
                .iter()
                .map(|&h| {
                    let truth = r.particles_at(t0 + h)?;
                    let model = predicted.get(h.checked_sub(1)?)?;
                    Some((mean_squared(model, truth), mean_squared(start, truth)))
                })
                .collect())
        })
        .collect::<Result<_>>()?;
    Ok(horizons
        .iter()
        .enumerate()
        .map(|(k, &steps)| {
            let found: Vec<(f64, f64)> = per_start.iter().filter_map(|e| e[k]).collect();
            let n = found.len().max(1) as f64;
            OpenLoopError {
                steps,
                model: found.iter().map(|e| e.0).sum::<f64>() / n,
                nothing_moves: found.iter().map(|e| e.1).sum::<f64>() / n,
            }
        })
        .collect())
}

/// The model rolled forward up to `steps` env steps from step `t0` of `r` on its own
/// predictions, the pickers' motions and grasps taken from `r`: the positions after each
/// step (fewer where the rollout ends first).
pub fn open_loop(
    model: &GraphDynamics,
    graph: &ClothGraph,
    r: &Rollout,
    t0: usize,
    steps: usize,
) -> Result<Vec<Vec<f32>>> {
    let start = r.particles_at(t0).ok_or_else(|| {
        WmError::Data(format!(
            "step {t0} is beyond a rollout of {} steps with particles",
            r.len()
        ))
    })?;
    let mut previous = r
        .particles_at(t0.saturating_sub(1))
        .unwrap_or(start)
        .to_vec();
    let mut current = start.to_vec();
    let mut out = Vec::new();
    for t in t0..(t0 + steps).min(r.len()) {
        let control = control_at(r, t);
        let input = StepInput {
            previous: &previous,
            current: &current,
            control: &control,
        };
        let next = model.step(graph, &[input])?.remove(0);
        previous = std::mem::replace(&mut current, next);
        out.push(current.clone());
    }
    Ok(out)
}

/// Mean over particles of the squared distance between two `N × 3` position arrays.
fn mean_squared(a: &[f32], b: &[f32]) -> f64 {
    let sum: f64 = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum();
    sum / (a.len() / 3).max(1) as f64
}

#[cfg(test)]
mod tests;
