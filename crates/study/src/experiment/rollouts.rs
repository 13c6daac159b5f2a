//! Where the study's rollouts run: a [`RolloutRunner`]. [`Local`] runs them in this process
//! (rayon); the `clothwm` binary built with its `mpi` feature hands them to MPI ranks as
//! [`Task`]s, which a [`Worker`] on each rank runs.
//!
//! A rollout's result depends only on its agent, its controller's parameters and its seed,
//! never on what else runs beside it: V's encoder gives each image the same latent in any
//! batch, M's step treats each row alone, and every episode has its own env. So a
//! generation split over ranks in any way gives the same returns, bit for bit, as one
//! process running it whole.

use std::collections::VecDeque;

use dataset::{DatasetWriter, Rollout};
use foldenv::collect::{self, RolloutStats};
use foldenv::{ClothFoldEnv, EnvConfig, PolicyConfig, PolicyKind, RolloutRecorder};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use worldmodel::{MdrnnCell, Standardizer, VaeEncoder};

use super::ExperimentError;
use super::agent::{Actuation, Brain, EpisodeOutcome, Memory, Perception, evaluate};
use crate::assemble::Models;

/// One rollout of an agent: its outcome and, when asked for, what it saw and did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Episode {
    /// Return, final performance, steps.
    pub outcome: EpisodeOutcome,
    /// The recorded rollout (V's and M's next training data), if recorded.
    pub rollout: Option<Rollout>,
}

/// Rollouts of one agent for a [`RolloutRunner`]: one per entry of `seeds` in `env` with
/// the agent `models`, rollout `i` with C's parameters `params[i / per_candidate]`.
#[derive(Clone, Copy)]
pub struct Evaluation<'a> {
    /// The env.
    pub env: &'a EnvConfig,
    /// The agent.
    pub models: &'a Models,
    /// C's parameters, one entry per candidate.
    pub params: &'a [Vec<f32>],
    /// Rollouts of each candidate.
    pub per_candidate: usize,
    /// Each rollout's episode seed.
    pub seeds: &'a [u64],
    /// Whether to record each rollout.
    pub record: bool,
}

/// Random rollouts for a [`RolloutRunner`]: `rollouts` of them from `seed` in `env`, written
/// into `writer` (then its manifest), `on_done` called after each is written.
pub struct RandomCollection<'a> {
    /// The env.
    pub env: &'a EnvConfig,
    /// Which policy collects them (`study.random_policy`).
    pub kind: PolicyKind,
    /// The policies' settings.
    pub policy: &'a PolicyConfig,
    /// How many rollouts.
    pub rollouts: usize,
    /// The dataset's seed.
    pub seed: u64,
    /// Where they go.
    pub writer: DatasetWriter,
    /// Called after each rollout is written.
    pub on_done: &'a (dyn Fn() + Sync),
}

/// Runs the study's rollouts: a generation's episodes and the random data.
pub trait RolloutRunner: Sync {
    /// Runs the rollouts of `batch`, recording each if it asks.
    fn evaluate(&self, batch: &Evaluation<'_>) -> Result<Vec<Episode>, ExperimentError>;

    /// Collects the random rollouts of `job`.
    fn collect_random(&self, job: RandomCollection<'_>) -> Result<(), ExperimentError>;
}

/// Every rollout in this process, in parallel over its threads.
#[derive(Clone, Copy, Debug, Default)]
pub struct Local;

impl RolloutRunner for Local {
    fn evaluate(&self, batch: &Evaluation<'_>) -> Result<Vec<Episode>, ExperimentError> {
        let m = batch.models;
        run_episodes(
            batch.env,
            (&m.perception, &m.memory, &m.brain, &m.actuation),
            batch.params,
            batch.per_candidate,
            batch.seeds,
            batch.record,
        )
    }

    fn collect_random(&self, job: RandomCollection<'_>) -> Result<(), ExperimentError> {
        collect::collect(
            job.env,
            job.kind,
            job.policy,
            job.rollouts,
            job.seed,
            job.writer,
            job.on_done,
        )?;
        Ok(())
    }
}

/// [`evaluate`] with a recorder per rollout when `record`, none otherwise.
fn run_episodes(
    env: &EnvConfig,
    (perception, memory, brain, actuation): (&Perception, &Memory, &Brain, &Actuation),
    params: &[Vec<f32>],
    per_candidate: usize,
    seeds: &[u64],
    record: bool,
) -> Result<Vec<Episode>, ExperimentError> {
    let mut recorders: Vec<Option<RolloutRecorder>> = seeds
        .iter()
        .map(|_| record.then(RolloutRecorder::new))
        .collect();
    let outcomes = evaluate(
        env,
        perception,
        memory,
        brain,
        actuation,
        params,
        per_candidate,
        seeds,
        &mut recorders,
    )?;
    Ok(outcomes
        .into_iter()
        .zip(recorders)
        .map(|(outcome, r)| Episode {
            outcome,
            rollout: r.map(RolloutRecorder::into_rollout),
        })
        .collect())
}

/// What a rank needs to run an agent's rollouts: the env and V, M and C's architecture,
/// with V as its encoder alone.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AgentSpec {
    /// The env, with the observations the agent reads.
    pub env: EnvConfig,
    /// V.
    pub perception: PerceptionSpec,
    /// M's cell, if the agent has memory.
    pub memory: Option<MdrnnCell>,
    /// C's architecture.
    pub brain: Brain,
    /// How C's outputs become actions.
    pub actuation: Actuation,
}

/// V as it travels.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum PerceptionSpec {
    /// Standardised keypoints.
    Keypoints(Standardizer),
    /// V's encoder on the CPU.
    Encoder(worldmodel::HostEncoder),
    /// Raw pixels.
    Pixels,
}

impl AgentSpec {
    /// The spec of `models` in `env`; an error for V on a GPU, whose encoder other ranks
    /// cannot run the same way.
    pub fn of(env: &EnvConfig, models: &Models) -> Result<Self, ExperimentError> {
        let perception = match &models.perception {
            Perception::Keypoints(s) => PerceptionSpec::Keypoints(s.clone()),
            Perception::Vae(_, e) | Perception::Encoder(e) => match e.as_ref() {
                VaeEncoder::Host(h) => PerceptionSpec::Encoder(h.clone()),
                VaeEncoder::Module(_) => {
                    return Err(ExperimentError::Config(
                        "V runs on a GPU, and MPI ranks encode on the CPU (with different rounding); run the study with study.device = \"cpu\" under mpirun".into(),
                    ));
                }
            },
            Perception::Pixels => PerceptionSpec::Pixels,
        };
        let memory = match &models.memory {
            Memory::None => None,
            Memory::Rnn(cell) => Some(cell.clone()),
        };
        Ok(Self {
            env: env.clone(),
            perception,
            memory,
            brain: models.brain.clone(),
            actuation: models.actuation.clone(),
        })
    }

    fn build(self) -> Result<BuiltAgent, ExperimentError> {
        ClothFoldEnv::new(self.env.clone())?;
        let perception = match self.perception {
            PerceptionSpec::Keypoints(s) => Perception::Keypoints(s),
            PerceptionSpec::Encoder(h) => Perception::Encoder(Box::new(VaeEncoder::Host(h))),
            PerceptionSpec::Pixels => Perception::Pixels,
        };
        let memory = match self.memory {
            None => Memory::None,
            Some(cell) => Memory::Rnn(cell),
        };
        Ok(BuiltAgent {
            env: self.env,
            perception,
            memory,
            brain: self.brain,
            actuation: self.actuation,
        })
    }
}

/// An agent as a worker keeps it.
struct BuiltAgent {
    env: EnvConfig,
    perception: Perception,
    memory: Memory,
    brain: Brain,
    actuation: Actuation,
}

/// Agents a worker keeps at once; the sender mirrors this to know which it holds. Enough
/// for every (variant, seed) run that the first rank runs at once to keep its agent.
pub const AGENT_CACHE: usize = 64;

/// A unit of work for a rank.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum Task {
    /// The agent that the following [`Task::Evaluate`]s with this id run (kept in the
    /// worker's cache of [`AGENT_CACHE`], oldest dropped first).
    Agent {
        /// The agent's id (a hash of its spec).
        id: u64,
        /// The agent.
        spec: Box<AgentSpec>,
    },
    /// Rollouts of agent `agent`: rollout `i` with C's parameters `params[i]` from `seeds[i]`.
    Evaluate {
        /// The agent's id.
        agent: u64,
        /// C's parameters of each rollout.
        params: Vec<Vec<f32>>,
        /// Each rollout's episode seed.
        seeds: Vec<u64>,
        /// Whether to send back the recorded rollouts.
        record: bool,
    },
    /// Random rollouts of global indices `indices` of the dataset collected from `seed`.
    Random {
        /// The env.
        env: Box<EnvConfig>,
        /// Which policy collects them.
        kind: PolicyKind,
        /// The policies' settings.
        policy: PolicyConfig,
        /// The dataset's seed.
        seed: u64,
        /// Global rollout indices.
        indices: Vec<usize>,
    },
    /// The run is over: the worker exits.
    Stop,
}

/// A rank's message to the first rank: its greeting, or its answer to a
/// [`Task::Evaluate`] or [`Task::Random`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum Reply {
    /// The first message of a worker: its build and its threads.
    Hello {
        /// [`build_id`] of its binary.
        build: String,
        /// Threads it runs rollouts on.
        threads: usize,
    },
    /// The answer to a task, and the seconds the worker spent on it.
    Done(Answer, f64),
}

/// What a task produced.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum Answer {
    /// The rollouts, in the task's order.
    Episodes(Vec<Episode>),
    /// The random rollouts, in the task's order.
    Random(Vec<(Rollout, RolloutStats)>),
    /// The task failed; the error, as text.
    Failed(String),
}

/// Encodes a message for the wire.
pub fn encode<T: Serialize>(message: &T) -> Vec<u8> {
    postcard::to_allocvec(message).expect("a task or reply always serialises")
}

/// Decodes a message from the wire.
pub fn decode<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T, ExperimentError> {
    postcard::from_bytes(bytes)
        .map_err(|e| ExperimentError::Config(format!("a message between ranks is unreadable: {e}")))
}

/// FNV-1a, 64 bits, of `bytes`: stable across builds and machines, unlike std's hasher.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// What every rank must share to run the same study: the version and a hash of the running
/// binary (ranks built from different sources, or with different features, differ).
pub fn build_id() -> String {
    let exe = std::env::current_exe()
        .and_then(std::fs::read)
        .map(|b| format!("{:016x}", fnv1a(&b)))
        .unwrap_or_else(|e| format!("unknown ({e})"));
    format!("clothwm {} binary {exe}", env!("CARGO_PKG_VERSION"))
}

/// Runs tasks on a rank: keeps the agents it was sent and answers each rollout task.
#[derive(Default)]
pub struct Worker {
    /// Agents by id, oldest first; one that could not be built keeps its error.
    agents: VecDeque<(u64, Result<BuiltAgent, String>)>,
}

impl Worker {
    /// A worker holding no agent.
    pub fn new() -> Self {
        Self::default()
    }

    /// Runs `task`: `None` for an agent (which needs no answer) and for [`Task::Stop`],
    /// else the answer.
    pub fn run(&mut self, task: Task) -> Option<Answer> {
        match task {
            Task::Agent { id, spec } => {
                if self.agents.len() == AGENT_CACHE {
                    self.agents.pop_front();
                }
                let built = spec.build().map_err(|e| e.to_string());
                self.agents.push_back((id, built));
                None
            }
            Task::Evaluate {
                agent,
                params,
                seeds,
                record,
            } => Some(self.evaluate(agent, &params, &seeds, record)),
            Task::Random {
                env,
                kind,
                policy,
                seed,
                indices,
            } => Some(random(&env, (kind, &policy), seed, &indices)),
            Task::Stop => None,
        }
    }

    fn evaluate(&self, agent: u64, params: &[Vec<f32>], seeds: &[u64], record: bool) -> Answer {
        let a = match self.agents.iter().find(|(id, _)| *id == agent) {
            Some((_, Ok(a))) => a,
            Some((_, Err(e))) => return Answer::Failed(format!("the agent cannot be built: {e}")),
            None => {
                return Answer::Failed(format!(
                    "this rank holds no agent {agent:#x}: it was never sent"
                ));
            }
        };
        match run_episodes(
            &a.env,
            (&a.perception, &a.memory, &a.brain, &a.actuation),
            params,
            1,
            seeds,
            record,
        ) {
            Ok(episodes) => Answer::Episodes(episodes),
            Err(e) => Answer::Failed(e.to_string()),
        }
    }
}

fn random(
    env: &EnvConfig,
    (kind, policy): (PolicyKind, &PolicyConfig),
    seed: u64,
    indices: &[usize],
) -> Answer {
    let out: Result<Vec<(Rollout, RolloutStats)>, foldenv::EnvError> = indices
        .par_iter()
        .map_init(
            || ClothFoldEnv::new(env.clone()),
            |e, &i| {
                let e = e.as_mut().map_err(|err| foldenv::EnvError::InvalidConfig {
                    name: "env",
                    reason: err.to_string(),
                })?;
                collect::collect_one(e, kind, policy, seed, i)
            },
        )
        .collect();
    match out {
        Ok(r) => Answer::Random(r),
        Err(e) => Answer::Failed(e.to_string()),
    }
}
