//! `clothwm._core`: the Rust side of the Python package. The Gymnasium classes in
//! `clothwm/` wrap these: [`Env`] (one ClothFold env), [`VecEnv`] (many, stepped on Rust
//! threads with the GIL released, into the caller's numpy arrays), [`EnvState`] snapshots
//! and the [`ScriptedPolicy`] (the oracle fold).

use std::sync::Mutex;

use foldenv::{
    ACTION_DIM, Action, Batch, ClothFoldEnv, EnvConfig, EnvError, EpisodeSeeds, Info, Observation,
    Policy, PolicyConfig, PolicyKind, VecEnvError, make_policy,
};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArray4, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// A Python exception for an env error: stepping past the horizon is a `RuntimeError`
/// (call order), everything else a `ValueError` (a bad action, config or state).
fn env_err(e: &EnvError) -> PyErr {
    match e {
        EnvError::EpisodeOver { .. } => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

fn vec_err(e: VecEnvError) -> PyErr {
    match &e {
        VecEnvError::Env { index, source } => match source {
            EnvError::EpisodeOver { .. } => {
                PyRuntimeError::new_err(format!("env {index}: {source}"))
            }
            _ => PyValueError::new_err(e.to_string()),
        },
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// The env configuration: a preset's or a file's `[env]` section (defaults otherwise),
/// loaded as the CLI loads a whole configuration ([`presets::Source`]), then each
/// `(dotted key under env, TOML value)` override in order.
fn env_config(
    preset: Option<&str>,
    config: Option<&str>,
    overrides: &[(String, String)],
) -> PyResult<EnvConfig> {
    let py_err = |e: presets::ConfigError| PyValueError::new_err(e.to_string());
    let source = presets::Source::of(
        preset,
        config.map(std::path::Path::new),
        presets::Source::Defaults,
    )
    .map_err(py_err)?;
    let env = match source.table().map_err(py_err)?.remove("env") {
        Some(toml::Value::Table(env)) => env,
        Some(_) => {
            return Err(PyValueError::new_err(format!(
                "invalid config {}: `env` must be a section",
                source.origin()
            )));
        }
        None => toml::Table::new(),
    };
    let mut cfg: EnvConfig =
        presets::from_table(env, &format!("{} [env]", source.origin())).map_err(py_err)?;
    for (key, value) in overrides {
        cfg = presets::set(&cfg, key, value)
            .map_err(|m| PyValueError::new_err(format!("cannot set env.{key} = {value}: {m}")))?;
    }
    Ok(cfg)
}

/// An action from a 1-d float32 array of 8 values.
fn action_of(a: &[f32]) -> PyResult<Action> {
    a.try_into().map_err(|_| {
        PyValueError::new_err(format!(
            "an action has {ACTION_DIM} values (dx, dy, dz, pick per picker), got {}",
            a.len()
        ))
    })
}

fn info_dict<'py>(
    py: Python<'py>,
    info: &Info,
    keypoints: Vec<f32>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("performance", info.performance)?;
    d.set_item("normalized_performance", info.normalized_performance)?;
    d.set_item("held", (info.held[0], info.held[1]))?;
    d.set_item("step", info.step)?;
    d.set_item("variation", info.variation)?;
    d.set_item("non_finite_positions", info.non_finite_positions)?;
    d.set_item("keypoints", PyArray1::from_vec(py, keypoints))?;
    Ok(d)
}

/// An observation as numpy arrays: keypoints (K,) float32 and, when the mode has one, the
/// image (H, W, 3) uint8.
type Obs<'py> = (Bound<'py, PyArray1<f32>>, Option<Bound<'py, PyArray3<u8>>>);

/// New zeroed observation arrays of `env`'s shape.
fn obs_arrays<'py>(py: Python<'py>, env: &ClothFoldEnv) -> Obs<'py> {
    let [h, w] = env.image_hw();
    let has_rgb = env.config().observation.mode.has_rgb();
    (
        PyArray1::<f32>::zeros(py, env.keypoint_len(), false),
        has_rgb.then(|| PyArray3::<u8>::zeros(py, [h, w, 3], false)),
    )
}

/// Runs `f` on the observation arrays' memory.
fn with_obs_slices<R>(
    obs: &Obs<'_>,
    f: impl FnOnce(&mut [f32], Option<&mut [u8]>) -> R,
) -> PyResult<R> {
    let mut kp = obs.0.readwrite();
    let mut rgb = obs.1.as_ref().map(|r| r.readwrite());
    let rgb = match rgb.as_mut() {
        Some(r) => Some(r.as_slice_mut()?),
        None => None,
    };
    Ok(f(kp.as_slice_mut()?, rgb))
}

/// The observation now, as new arrays.
fn observe<'py>(py: Python<'py>, env: &mut ClothFoldEnv) -> PyResult<Obs<'py>> {
    let obs = obs_arrays(py, env);
    with_obs_slices(&obs, |kp, rgb| env.write_observation(kp, rgb))?.map_err(|e| env_err(&e))?;
    Ok(obs)
}

/// What an env's configuration gives the spaces and wrappers.
fn describe<'py>(py: Python<'py>, env: &ClothFoldEnv) -> PyResult<Bound<'py, PyDict>> {
    let c = env.config();
    let d = PyDict::new(py);
    d.set_item("keypoint_len", env.keypoint_len())?;
    d.set_item("image_shape", (c.render.height, c.render.width, 3))?;
    let mode = match c.observation.mode {
        foldenv::config::ObservationMode::Keypoints => "keypoints",
        foldenv::config::ObservationMode::Rgb => "rgb",
        foldenv::config::ObservationMode::Both => "both",
        foldenv::config::ObservationMode::Particles => "particles",
    };
    d.set_item("obs_mode", mode)?;
    d.set_item("horizon", c.horizon)?;
    d.set_item("action_repeat", c.action_repeat)?;
    d.set_item("variations", c.variations.count)?;
    let [nx, nz] = env.sim().grid();
    d.set_item("cloth_grid", (nx, nz))?;
    d.set_item("num_particles", env.sim().positions().len())?;
    Ok(d)
}

/// One ClothFold env (the Rust side of `clothwm.ClothFoldEnv`).
#[pyclass(module = "clothwm._core")]
struct Env {
    env: ClothFoldEnv,
    seeds: EpisodeSeeds,
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (preset=None, config=None, overrides=Vec::new()))]
    fn new(
        preset: Option<&str>,
        config: Option<&str>,
        overrides: Vec<(String, String)>,
    ) -> PyResult<Self> {
        let cfg = env_config(preset, config, &overrides)?;
        Ok(Self {
            env: ClothFoldEnv::new(cfg).map_err(|e| env_err(&e))?,
            seeds: EpisodeSeeds::default(),
        })
    }

    /// Keypoint length, image shape, mode, horizon, action repeat, variations, cloth size,
    /// particles.
    fn describe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        describe(py, &self.env)
    }

    /// The full env configuration as TOML, every default filled in.
    fn config_toml(&self) -> PyResult<String> {
        toml::to_string_pretty(self.env.config()).map_err(|e| PyValueError::new_err(e.to_string()))
    }

    /// Starts an episode: with `seed`, the env's episode seeds restart there (Rust's
    /// `reset(seed)`); without, the next one. Returns (keypoints, rgb or None, info).
    #[pyo3(signature = (seed=None))]
    #[allow(clippy::type_complexity)]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        Option<Bound<'py, PyArray3<u8>>>,
        Bound<'py, PyDict>,
    )> {
        let s = self.seeds.for_reset(seed);
        let env = &mut self.env;
        let (obs, info) = py.detach(|| env.reset(s)).map_err(|e| env_err(&e))?;
        let [h, w] = self.env.image_hw();
        let rgb = obs
            .rgb
            .map(|v| PyArray1::from_vec(py, v).reshape([h, w, 3]))
            .transpose()?;
        let info = info_dict(py, &info, obs.keypoints.clone())?;
        Ok((PyArray1::from_vec(py, obs.keypoints), rgb, info))
    }

    /// Applies an action (8 float32). Returns (keypoints, rgb or None, reward, terminated,
    /// truncated, info).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        Option<Bound<'py, PyArray3<u8>>>,
        f32,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        let action = action_of(action.as_slice()?)?;
        let obs = obs_arrays(py, &self.env);
        let env = &mut self.env;
        let step = with_obs_slices(&obs, |kp, rgb| {
            py.detach(|| env.step_into(&action, kp, rgb))
        })?
        .map_err(|e| env_err(&e))?;
        let info = info_dict(py, &step.info, obs.0.to_vec()?)?;
        let (kp, rgb) = obs;
        Ok((kp, rgb, step.reward, step.terminated, step.truncated, info))
    }

    /// The current state drawn at `width` × `height` (any size): (height, width, 3) uint8.
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        width: usize,
        height: usize,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let env = &mut self.env;
        let frame = py
            .detach(|| env.render_frame(width, height))
            .map_err(|e| env_err(&e))?;
        PyArray1::from_vec(py, frame.rgb).reshape([height, width, 3])
    }

    /// A snapshot of the episode so far.
    fn state(&self) -> EnvState {
        EnvState {
            state: self.env.state(),
            seeds: self.seeds,
        }
    }

    /// Goes back to a snapshot of this env or of one made with the same configuration.
    fn restore(&mut self, state: &EnvState) -> PyResult<()> {
        self.env.restore(&state.state).map_err(|e| env_err(&e))?;
        self.seeds = state.seeds;
        Ok(())
    }

    /// The current observation (keypoints, rgb or None), without stepping.
    fn observation<'py>(&mut self, py: Python<'py>) -> PyResult<Obs<'py>> {
        observe(py, &mut self.env)
    }

    /// The cloth as particles now: every particle's position (N, 3) float32, the pickers'
    /// centres (2, 3) float32 and the particle each holds (2,) int32, −1 for none.
    #[allow(clippy::type_complexity)]
    fn particles<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<i32>>,
    )> {
        let p = foldenv::Particles::of(self.env.sim());
        let n = p.len();
        Ok((
            PyArray1::from_vec(py, p.positions).reshape([n, 3])?,
            PyArray1::from_vec(py, p.pickers.as_flattened().to_vec()).reshape([2, 3])?,
            PyArray1::from_vec(py, p.held.to_vec()),
        ))
    }

    /// The diagnostics now.
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        info_dict(py, &self.env.info(), self.env.keypoint_vector())
    }
}

/// An env snapshot (`ClothFoldEnv.get_state()`), restored with `set_state`.
#[pyclass(module = "clothwm._core")]
struct EnvState {
    state: foldenv::EnvState,
    seeds: EpisodeSeeds,
}

#[pymethods]
impl EnvState {
    /// Env steps of the episode when the snapshot was taken.
    #[getter]
    fn steps(&self) -> usize {
        self.state.steps()
    }

    fn __repr__(&self) -> String {
        format!("EnvState(steps={})", self.state.steps())
    }
}

/// The scripted fold (the oracle): hover over the A corners, pick, carry over, release.
#[pyclass(module = "clothwm._core")]
struct ScriptedPolicy {
    policy: Mutex<Box<dyn Policy + Send>>,
}

#[pymethods]
impl ScriptedPolicy {
    #[new]
    fn new() -> Self {
        Self {
            policy: Mutex::new(make_policy(PolicyKind::Scripted, &PolicyConfig::default())),
        }
    }

    /// The action for `env`'s current state (it reads the cloth's corners). At an
    /// episode's first step the fold starts over.
    fn act<'py>(&self, py: Python<'py>, env: &Env) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let obs = Observation {
            keypoints: env.env.keypoint_vector(),
            rgb: None,
            particles: None,
        };
        let mut policy = self
            .policy
            .lock()
            .map_err(|_| PyRuntimeError::new_err("policy poisoned"))?;
        if env.env.steps() == 0 {
            policy.reset(0);
        }
        Ok(PyArray1::from_vec(py, policy.act(&obs, &env.env).to_vec()))
    }

    /// Called at the start of every episode.
    fn reset(&self, seed: u64) -> PyResult<()> {
        let mut policy = self
            .policy
            .lock()
            .map_err(|_| PyRuntimeError::new_err("policy poisoned"))?;
        policy.reset(seed);
        Ok(())
    }
}

/// Many envs of one configuration (the Rust side of `clothwm.ClothFoldVectorEnv`).
#[pyclass(module = "clothwm._core")]
struct VecEnv {
    envs: foldenv::VecEnv,
    pool: Option<rayon::ThreadPool>,
}

/// Runs `f` on `pool`, or on rayon's global pool without one.
fn in_pool<T: Send>(pool: &Option<rayon::ThreadPool>, f: impl FnOnce() -> T + Send) -> T {
    match pool {
        Some(pool) => pool.install(f),
        None => f(),
    }
}

impl VecEnv {
    /// Runs `f` on the envs and the batch arrays' memory, on the env's threads with the GIL
    /// released.
    fn with_batch(
        &mut self,
        py: Python<'_>,
        keypoints: Bound<'_, PyArray2<f32>>,
        rgb: Option<Bound<'_, PyArray4<u8>>>,
        f: impl FnOnce(&mut foldenv::VecEnv, Batch) -> Result<(), VecEnvError> + Send,
    ) -> PyResult<()> {
        let mut kp = keypoints.readwrite();
        let mut rgb = rgb.as_ref().map(|r| r.readwrite());
        let batch = batch_slices(&mut kp, &mut rgb)?;
        let (envs, pool) = (&mut self.envs, &self.pool);
        py.detach(|| in_pool(pool, || f(envs, batch)))
            .map_err(vec_err)
    }
}

/// Mutable slices of the batch arrays: (keypoints, rgb).
fn batch_slices<'a>(
    kp: &'a mut numpy::PyReadwriteArray2<'_, f32>,
    rgb: &'a mut Option<numpy::PyReadwriteArray4<'_, u8>>,
) -> PyResult<Batch<'a>> {
    Ok(Batch {
        keypoints: kp.as_slice_mut()?,
        rgb: match rgb.as_mut() {
            Some(r) => Some(r.as_slice_mut()?),
            None => None,
        },
    })
}

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (num_envs, preset=None, config=None, overrides=Vec::new(), num_threads=None, sim_threads=None))]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        preset: Option<&str>,
        config: Option<&str>,
        overrides: Vec<(String, String)>,
        num_threads: Option<usize>,
        sim_threads: Option<usize>,
    ) -> PyResult<Self> {
        let cfg = env_config(preset, config, &overrides)?;
        let pool = match num_threads {
            None => None,
            Some(0) => return Err(PyValueError::new_err("num_threads must be at least 1")),
            Some(n) => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| {
                        PyRuntimeError::new_err(format!("cannot start {n} threads: {e}"))
                    })?,
            ),
        };
        let envs = py
            .detach(|| in_pool(&pool, || foldenv::VecEnv::new(&cfg, num_envs)))
            .map_err(vec_err)?;
        let mut vec = Self { envs, pool };
        vec.envs.set_sim_threads(sim_threads.unwrap_or(0));
        Ok(vec)
    }

    /// What env 0's configuration gives the spaces (all envs share it).
    fn describe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        describe(py, self.envs.env(0))
    }

    /// Resets env i with seeds[i] (None: its next episode seed), writing the observations
    /// into `keypoints` (n, K) and, for image modes, `rgb` (n, H, W, 3).
    #[pyo3(signature = (seeds, keypoints, rgb=None))]
    fn reset(
        &mut self,
        py: Python<'_>,
        seeds: Vec<Option<u64>>,
        keypoints: Bound<'_, PyArray2<f32>>,
        rgb: Option<Bound<'_, PyArray4<u8>>>,
    ) -> PyResult<()> {
        self.with_batch(py, keypoints, rgb, |envs, batch| envs.reset(&seeds, batch))
    }

    /// Steps env i with actions[i] (n, 8) — or resets it if its episode ended on the last
    /// step — writing the observations into the batch arrays.
    #[pyo3(signature = (actions, keypoints, rgb=None))]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: PyReadonlyArray2<'_, f32>,
        keypoints: Bound<'_, PyArray2<f32>>,
        rgb: Option<Bound<'_, PyArray4<u8>>>,
    ) -> PyResult<()> {
        let [n, d] = [actions.shape()[0], actions.shape()[1]];
        if d != ACTION_DIM || n != self.envs.len() {
            return Err(PyValueError::new_err(format!(
                "actions must have shape ({}, {ACTION_DIM}), got ({n}, {d})",
                self.envs.len()
            )));
        }
        let flat = actions.as_slice()?;
        let acts: Vec<Action> = flat
            .chunks_exact(ACTION_DIM)
            .map(|c| c.try_into().expect("chunks of ACTION_DIM"))
            .collect();
        self.with_batch(py, keypoints, rgb, |envs, batch| envs.step(&acts, batch))
    }

    /// The last call's outcome per env: reward, terminated, truncated, reset (n,) arrays and
    /// the info arrays performance, normalized_performance, held (n, 2; -1: nothing), step,
    /// variation.
    fn outcomes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let o = self.envs.outcomes();
        let d = PyDict::new(py);
        let col_f =
            |f: fn(&foldenv::Outcome) -> f32| PyArray1::from_vec(py, o.iter().map(f).collect());
        let col_b =
            |f: fn(&foldenv::Outcome) -> bool| PyArray1::from_vec(py, o.iter().map(f).collect());
        let col_i =
            |f: fn(&foldenv::Outcome) -> i64| PyArray1::from_vec(py, o.iter().map(f).collect());
        d.set_item("reward", col_f(|o| o.reward))?;
        d.set_item("terminated", col_b(|o| o.terminated))?;
        d.set_item("truncated", col_b(|o| o.truncated))?;
        d.set_item("reset", col_b(|o| o.reset))?;
        d.set_item("performance", col_f(|o| o.info.performance))?;
        d.set_item(
            "normalized_performance",
            col_f(|o| o.info.normalized_performance),
        )?;
        d.set_item("step", col_i(|o| o.info.step as i64))?;
        d.set_item("variation", col_i(|o| o.info.variation as i64))?;
        d.set_item(
            "non_finite_positions",
            col_i(|o| o.info.non_finite_positions as i64),
        )?;
        let held: Vec<i64> = o
            .iter()
            .flat_map(|o| o.info.held.map(|h| h.map_or(-1, |p| p as i64)))
            .collect();
        d.set_item("held", PyArray1::from_vec(py, held).reshape([o.len(), 2])?)?;
        Ok(d)
    }

    /// Number of envs.
    fn __len__(&self) -> usize {
        self.envs.len()
    }

    /// Threads the envs are stepped on.
    #[getter]
    fn num_threads(&self) -> usize {
        in_pool(&self.pool, rayon::current_num_threads)
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<EnvState>()?;
    m.add_class::<ScriptedPolicy>()?;
    m.add_class::<VecEnv>()?;
    m.add("ACTION_DIM", ACTION_DIM)?;
    m.add("PRESETS", presets::names().to_vec())?;
    Ok(())
}
