//! `foldenv`: the ClothFold task on top of `clothsim`.
//!
//! A Gymnasium-shaped environment — `reset(seed) → (obs, info)`,
//! `step(action) → (obs, reward, terminated, truncated, info)` — with SoftGym's action
//! mapping, reward and normalised performance, keypoint observations, cloth variations, and
//! the policies that ship with the task (`random`, `brownian`, `zero`, `scripted`, and the
//! `cem-oracle` planner of [`cem`]).

pub mod bench;
pub mod cem;
pub mod collect;
pub mod config;
pub mod env;
pub mod layout;
pub mod policy;
pub mod record;
pub mod reward;
pub mod rollout;
pub mod seeds;
pub mod soak;
pub mod space;
pub mod vector;

pub use config::{EnvConfig, KeypointLayout, KeypointOrigin};
pub use env::{
    ACTION_DIM, Action, ClothFoldEnv, EnvError, EnvState, Info, NUM_PICKERS, Observation,
    Particles, Step,
};
pub use policy::{PickPlaceMotion, Policy, PolicyConfig, PolicyKind, make_policy};
pub use record::{Recorder, RolloutRecorder, VideoEvery, VideoRecorder};
pub use rollout::{EpisodeSummary, run_episode};
pub use space::{BoxSpace, ImageSpace, ObservationSpace};
pub use vector::{Batch, EpisodeSeeds, Outcome, VecEnv, VecEnvError};
