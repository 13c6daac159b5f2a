//! Adam with its update fused into one host pass per parameter.
//!
//! burn's `Adam` runs about a dozen element-wise tensor operations per parameter, each
//! allocating and walking the whole tensor; for the VAE's 4.4 M parameters that was about a
//! sixth of a training step on the CPU. This version reads each gradient and parameter to the
//! host once, updates the moments and the parameter in one loop, and writes the parameter
//! back. Same algorithm as PyTorch's `Adam` (no weight decay, no AMSGrad):
//! `m ← β1·m + (1−β1)·g`, `v ← β2·v + (1−β2)·g²`,
//! `p ← p − lr · (m / (1−β1^t)) / (sqrt(v / (1−β2^t)) + ε)`.
//!
//! The moments can be saved and restored with a checkpoint (as safetensors, in the layout of
//! the model itself), so a resumed run continues exactly.

use crate::checkpoint::{self, CheckpointInfo};
use crate::{Result, WmError};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// Adam hyper-parameters (PyTorch defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamParams {
    /// First-moment decay (default 0.9).
    pub beta_1: f32,
    /// Second-moment decay (default 0.999).
    pub beta_2: f32,
    /// Added to the root of the second moment (default 1e-8).
    pub epsilon: f32,
}

impl Default for AdamParams {
    fn default() -> Self {
        Self {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
        }
    }
}

/// Adam state: the step count and both moments of every parameter, keyed by parameter id.
#[derive(Clone, Debug, Default)]
pub struct HostAdam {
    params: AdamParams,
    step: u64,
    moments: HashMap<ParamId, (Vec<f32>, Vec<f32>)>,
}

impl HostAdam {
    /// Fresh optimizer.
    pub fn new(params: AdamParams) -> Self {
        Self {
            params,
            step: 0,
            moments: HashMap::new(),
        }
    }

    /// Applies one update with learning rate `lr` to every parameter of `module` that has a
    /// gradient in `grads`.
    pub fn step<M: Module>(&mut self, lr: f64, module: M, mut grads: GradientsParams) -> Result<M> {
        self.step += 1;
        let mut mapper = AdamMapper {
            adam: self,
            grads: &mut grads,
            lr: lr as f32,
            error: None,
        };
        let module = module.map(&mut mapper);
        match mapper.error.take() {
            Some(e) => Err(e),
            None => Ok(module),
        }
    }

    /// Saves the moments as checkpoint `name` in `dir` (`name.safetensors` + `name.json`),
    /// laid out like `module`.
    pub fn save<M: Module>(&self, module: &M, dir: &Path, name: &str) -> Result<()> {
        let m1 = module.clone().map(&mut MomentWriter {
            adam: self,
            second: false,
        });
        let m2 = module.clone().map(&mut MomentWriter {
            adam: self,
            second: true,
        });
        let meta = serde_json::json!({ "step": self.step, "params": self.params });
        for (m, suffix) in [(m1, "adam_m"), (m2, "adam_v")] {
            let info = CheckpointInfo::new(
                "adam-moments",
                serde_json::Value::Null,
                meta.clone(),
                serde_json::Value::Null,
                &m,
            );
            checkpoint::save_module(&m, dir, &format!("{name}.{suffix}"), &info)?;
        }
        Ok(())
    }

    /// Restores the moments saved next to checkpoint `name`; `module` must be the model loaded
    /// from that checkpoint (so parameter ids match). Without saved moments, returns a fresh
    /// optimizer.
    pub fn load<M: Module>(params: AdamParams, module: &M, dir: &Path, name: &str) -> Result<Self> {
        let mut adam = Self::new(params);
        let (m_name, v_name) = (format!("{name}.adam_m"), format!("{name}.adam_v"));
        if !checkpoint::exists(dir, &m_name) {
            return Ok(adam);
        }
        let read = |n: &str| -> Result<(ParamValues, CheckpointInfo)> {
            let (m, info) = checkpoint::load_module(
                module.clone(),
                dir,
                n,
                "adam-moments",
                &serde_json::Value::Null,
            )?;
            let mut c = ValueCollector::default();
            m.visit(&mut c);
            Ok((c.values, info))
        };
        let (m1, info) = read(&m_name)?;
        let (m2, _) = read(&v_name)?;
        adam.step = info
            .config
            .get("step")
            .and_then(|s| s.as_u64())
            .ok_or_else(|| {
                WmError::checkpoint(
                    checkpoint::info_path(dir, &m_name),
                    "missing Adam step count",
                )
            })?;
        for ((id, a), (_, b)) in m1.into_iter().zip(m2) {
            adam.moments.insert(id, (a, b));
        }
        Ok(adam)
    }
}

/// The Adam update of one parameter at step `t` (counted from 1): moments `m`, `v` and the
/// parameter `p` in place from its gradient `g`, element by element (so the layout of the
/// four buffers does not matter as long as it is the same).
pub(crate) fn adam_update(
    params: AdamParams,
    t: u64,
    lr: f32,
    p: &mut [f32],
    (m, v): (&mut [f32], &mut [f32]),
    g: &[f32],
) {
    let AdamParams {
        beta_1,
        beta_2,
        epsilon,
    } = params;
    let t = t as i32;
    let c1 = 1.0 / (1.0 - beta_1.powi(t));
    let c2 = 1.0 / (1.0 - beta_2.powi(t));
    const CHUNK: usize = 1 << 14;
    p.par_chunks_mut(CHUNK)
        .zip(m.par_chunks_mut(CHUNK))
        .zip(v.par_chunks_mut(CHUNK))
        .zip(g.par_chunks(CHUNK))
        .for_each(|(((p, m), v), g)| {
            for i in 0..p.len() {
                m[i] = beta_1 * m[i] + (1.0 - beta_1) * g[i];
                v[i] = beta_2 * v[i] + (1.0 - beta_2) * g[i] * g[i];
                p[i] -= lr * (m[i] * c1) / ((v[i] * c2).sqrt() + epsilon);
            }
        });
}

impl HostAdam {
    /// Counts one more step; returns the hyper-parameters and the step number for
    /// [`adam_update`] (for a trainer that keeps its parameters on the host between steps).
    pub(crate) fn advance(&mut self) -> (AdamParams, u64) {
        self.step += 1;
        (self.params, self.step)
    }

    /// `module` with every parameter replaced by its first (`second: false`) or second moment
    /// (zeros before the first step), to read the moments in the module's layout.
    pub(crate) fn moments_as<M: Module>(&self, module: &M, second: bool) -> M {
        module.clone().map(&mut MomentWriter { adam: self, second })
    }

    /// Sets the moments of parameter `id`.
    pub(crate) fn set_moments(&mut self, id: ParamId, m: Vec<f32>, v: Vec<f32>) {
        self.moments.insert(id, (m, v));
    }
}

/// Parameter values by id, in visiting order.
type ParamValues = Vec<(ParamId, Vec<f32>)>;

struct AdamMapper<'a> {
    adam: &'a mut HostAdam,
    grads: &'a mut GradientsParams,
    lr: f32,
    error: Option<WmError>,
}

fn host(t: Tensor<1>) -> Result<Vec<f32>> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| WmError::Data(format!("reading a tensor back: {e:?}")))
}

impl ModuleMapper for AdamMapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if self.error.is_some() {
            return param;
        }
        let Some(grad) = self.grads.remove::<D>(param.id) else {
            return param;
        };
        let (id, value, mapper) = param.consume();
        let shape = value.shape();
        let device = value.device();
        let n = shape.num_elements();
        let (g, mut p) = match (host(grad.reshape([n])), host(value.clone().reshape([n]))) {
            (Ok(g), Ok(p)) => (g, p),
            (Err(e), _) | (_, Err(e)) => {
                self.error = Some(e);
                return Param::from_mapped_value(id, value, mapper);
            }
        };
        let (params, t) = (self.adam.params, self.adam.step);
        let (m, v) = self
            .adam
            .moments
            .entry(id)
            .or_insert_with(|| (vec![0.0; n], vec![0.0; n]));
        adam_update(params, t, self.lr, &mut p, (m, v), &g);
        let new = Tensor::<D>::from_data(TensorData::new(p, shape), &device).require_grad();
        Param::from_mapped_value(id, new, mapper)
    }
}

struct MomentWriter<'a> {
    adam: &'a HostAdam,
    second: bool,
}

impl ModuleMapper for MomentWriter<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, value, mapper) = param.consume();
        let shape = value.shape();
        let n = shape.num_elements();
        let data = match self.adam.moments.get(&id) {
            Some((m, v)) => {
                if self.second {
                    v.clone()
                } else {
                    m.clone()
                }
            }
            None => vec![0.0; n],
        };
        let t = Tensor::<D>::from_data(TensorData::new(data, shape), &value.device());
        Param::from_mapped_value(id, t, mapper)
    }
}

#[derive(Default)]
struct ValueCollector {
    values: ParamValues,
}

impl ModuleVisitor for ValueCollector {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let v = param.val();
        let n = v.shape().num_elements();
        if let Ok(data) = host(v.reshape([n])) {
            self.values.push((param.id, data));
        }
    }
}
