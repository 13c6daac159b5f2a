//! Checkpoints: weights as safetensors (through burn-store's `SafetensorsStore`) plus a JSON
//! sidecar with the architecture id, its shape-defining config, every tensor's shape, the
//! training config and metrics, and for resumable checkpoints the training state.
//!
//! Files of a checkpoint called `name` in `dir`:
//! - `name.safetensors`: the weights, keyed by module path (`enc1.weight`, ...);
//! - `name.json`: [`CheckpointInfo`];
//! - `name.adam_m.*`, `name.adam_v.*` (resumable checkpoints only): the Adam moments, laid
//!   out like the model (see [`crate::adam::HostAdam`]).
//!
//! Every file is written whole through `atomicio` (a temporary file beside it, synced and
//! renamed). The sidecar is written last, so a checkpoint whose sidecar exists is complete.

use crate::{Result, WmError};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::train::TrainState;

/// Version of the sidecar layout.
pub const FORMAT_VERSION: u32 = 1;

/// The JSON sidecar of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointInfo {
    /// Sidecar layout version ([`FORMAT_VERSION`]).
    pub format_version: u32,
    /// Architecture id, e.g. `vae-conv64-v1` or `mdrnn-lstm-gmm-v1`.
    pub architecture: String,
    /// Shape-defining configuration (latent size, hidden size, ...).
    pub arch: serde_json::Value,
    /// Tensor shapes by module path.
    pub tensors: BTreeMap<String, Vec<usize>>,
    /// Parameter ids in visiting order, restored on load so a saved optimizer state matches.
    pub param_ids: Vec<u64>,
    /// Full training configuration.
    pub config: serde_json::Value,
    /// Training metrics at the time of saving.
    pub metrics: serde_json::Value,
    /// Training progress, for resuming (absent in final checkpoints).
    pub train_state: Option<TrainState>,
}

impl CheckpointInfo {
    /// A sidecar for `module`, collecting its tensor shapes and parameter ids.
    pub fn new<M: Module>(
        architecture: &str,
        arch: serde_json::Value,
        config: serde_json::Value,
        metrics: serde_json::Value,
        module: &M,
    ) -> Self {
        let (tensors, param_ids) = module_layout(module);
        Self {
            format_version: FORMAT_VERSION,
            architecture: architecture.to_string(),
            arch,
            tensors,
            param_ids,
            config,
            metrics,
            train_state: None,
        }
    }
}

/// Path of a checkpoint's weights file.
pub fn weights_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.safetensors"))
}

/// Path of a checkpoint's sidecar.
pub fn info_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.json"))
}

/// True when a complete checkpoint `name` exists in `dir`.
pub fn exists(dir: &Path, name: &str) -> bool {
    info_path(dir, name).is_file() && weights_path(dir, name).is_file()
}

/// Saves `module` as checkpoint `name` in `dir` (created if missing).
pub fn save_module<M: Module>(
    module: &M,
    dir: &Path,
    name: &str,
    info: &CheckpointInfo,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| WmError::io(dir, e))?;
    let path = weights_path(dir, name);
    let mut store =
        SafetensorsStore::from_bytes(None).metadata("architecture", info.architecture.clone());
    module
        .save_into(&mut store)
        .map_err(|e| WmError::checkpoint(&path, format!("serialising weights: {e}")))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| WmError::checkpoint(&path, format!("serialising weights: {e}")))?;
    atomicio::write(&path, &bytes).map_err(|e| WmError::io(&path, e))?;
    let sidecar = info_path(dir, name);
    let json = serde_json::to_vec_pretty(info)
        .map_err(|e| WmError::checkpoint(&sidecar, e.to_string()))?;
    atomicio::write(&sidecar, &json).map_err(|e| WmError::io(&sidecar, e))
}

/// Saves a trained `module` as checkpoint `name` in `dir`, with its architecture id, its
/// shape-defining config `arch`, its training `config` and, when given, its `metrics`.
pub fn save_trained<M: Module>(
    module: &M,
    dir: &Path,
    name: &str,
    architecture: &str,
    arch: &impl Serialize,
    config: &impl Serialize,
    metrics: Option<&impl Serialize>,
) -> Result<()> {
    let info = CheckpointInfo::new(
        architecture,
        serde_json::to_value(arch).unwrap_or_default(),
        serde_json::to_value(config).unwrap_or_default(),
        metrics
            .and_then(|m| serde_json::to_value(m).ok())
            .unwrap_or_default(),
        module,
    );
    save_module(module, dir, name, &info)
}

/// Reads and parses the sidecar of checkpoint `name`.
pub fn read_info(dir: &Path, name: &str) -> Result<CheckpointInfo> {
    if !dir.is_dir() {
        return Err(WmError::checkpoint(
            dir,
            "checkpoint directory does not exist",
        ));
    }
    let path = info_path(dir, name);
    let text = std::fs::read_to_string(&path)
        .map_err(|e| WmError::checkpoint(&path, format!("cannot read sidecar: {e}")))?;
    serde_json::from_str(&text)
        .map_err(|e| WmError::checkpoint(&path, format!("corrupt sidecar: {e}")))
}

/// Errors unless the sidecar names `architecture`.
pub fn check_architecture(
    info: &CheckpointInfo,
    dir: &Path,
    name: &str,
    architecture: &str,
) -> Result<()> {
    if info.architecture != architecture {
        return Err(WmError::checkpoint(
            weights_path(dir, name),
            format!(
                "holds a '{}' model, expected '{}'",
                info.architecture, architecture
            ),
        ));
    }
    Ok(())
}

/// Loads checkpoint `name` into `module` (which fixes the expected shapes), after checking
/// the architecture id, the shape-defining config `expected_arch` and every tensor's shape.
/// Restores the saved parameter ids so that a saved optimizer state applies.
pub fn load_module<M: Module>(
    module: M,
    dir: &Path,
    name: &str,
    architecture: &str,
    expected_arch: &serde_json::Value,
) -> Result<(M, CheckpointInfo)> {
    let info = read_info(dir, name)?;
    let path = weights_path(dir, name);
    check_architecture(&info, dir, name, architecture)?;
    if &info.arch != expected_arch {
        return Err(WmError::checkpoint(
            &path,
            format!(
                "architecture config mismatch: file has {}, expected {}",
                info.arch, expected_arch
            ),
        ));
    }
    let (shapes, _) = module_layout(&module);
    if shapes != info.tensors {
        let mut diffs = Vec::new();
        for (k, v) in &shapes {
            match info.tensors.get(k) {
                None => diffs.push(format!("{k} missing from file")),
                Some(f) if f != v => diffs.push(format!("{k}: file {f:?}, model {v:?}")),
                _ => {}
            }
        }
        for k in info.tensors.keys().filter(|k| !shapes.contains_key(*k)) {
            diffs.push(format!("{k} not in model"));
        }
        return Err(WmError::checkpoint(
            &path,
            format!("tensor shape mismatch: {}", diffs.join("; ")),
        ));
    }
    let bytes = std::fs::read(&path)
        .map_err(|e| WmError::checkpoint(&path, format!("cannot read weights: {e}")))?;
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let mut module = module;
    let result = module
        .load_from(&mut store)
        .map_err(|e| WmError::checkpoint(&path, format!("cannot load weights: {e}")))?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        let mut msgs: Vec<String> = result.errors.iter().map(|e| e.to_string()).collect();
        msgs.extend(
            result
                .missing
                .iter()
                .map(|(p, why)| format!("{p} missing ({why})")),
        );
        return Err(WmError::checkpoint(&path, msgs.join("; ")));
    }
    if info.param_ids.len() == shapes.len() {
        module = module.map(&mut IdRestorer {
            ids: &info.param_ids,
            next: 0,
        });
    }
    Ok((module, info))
}

/// Tensor shapes by path and parameter ids in visiting order.
pub fn module_layout<M: Module>(module: &M) -> (BTreeMap<String, Vec<usize>>, Vec<u64>) {
    let mut v = LayoutVisitor::default();
    module.visit(&mut v);
    (v.shapes, v.ids)
}

#[derive(Default)]
struct LayoutVisitor {
    path: Vec<String>,
    shapes: BTreeMap<String, Vec<usize>>,
    ids: Vec<u64>,
}

impl ModuleVisitor for LayoutVisitor {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let key = self
            .path
            .iter()
            .filter(|s| !s.is_empty())
            .cloned()
            .collect::<Vec<_>>()
            .join(".");
        self.shapes.insert(key, param.lazy_shape().to_vec());
        self.ids.push(param.id.val());
    }
}

struct IdRestorer<'a> {
    ids: &'a [u64],
    next: usize,
}

impl ModuleMapper for IdRestorer<'_> {
    fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if let Some(&id) = self.ids.get(self.next) {
            param.id = ParamId::from(id);
        }
        self.next += 1;
        param
    }
}
