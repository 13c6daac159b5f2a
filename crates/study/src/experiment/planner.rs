//! The planning variants in the real env: before every step, CEM ([`foldenv::cem`]) searches
//! action sequences scored by rolling M forward from the current state and M's memory
//! ([`score_in_model`]); the first action of the best is taken, M's memory advances on it,
//! and the next step plans again.

use foldenv::cem::{Cem, CemConfig};
use foldenv::seeds::{STREAM_PLAN, derive};
use foldenv::{ClothFoldEnv, EnvConfig, Recorder, RolloutRecorder};
use rayon::prelude::*;
use worldmodel::MdrnnCell;

use super::ExperimentError;
use super::agent::{EpisodeOutcome, Memory, Perception};
use super::dream::score_in_model;
use super::engine::{Engine, Generation, RealBest};
use crate::assemble::Models;
use crate::config::Config;
use crate::rundir::SeedState;
use crate::seeds;

/// What the planner plans with: M, the planner's settings and M's temperature while
/// scoring (`plan.temperature`).
#[derive(Clone, Copy)]
pub struct Planner<'a> {
    /// M.
    pub cell: &'a MdrnnCell,
    /// CEM's settings (`[policy.cem]`).
    pub cem: &'a CemConfig,
    /// Temperature of M's predictions while scoring.
    pub temperature: f32,
}

/// Runs one real episode per entry of `seeds`, planned by `planner`, in parallel;
/// `recorders[i]` watches episode `i`. Returns each episode's outcome and the M steps its
/// planning took.
pub fn evaluate_planner<R: Recorder + Send>(
    env_config: &EnvConfig,
    perception: &Perception,
    planner: Planner<'_>,
    seeds: &[u64],
    recorders: &mut [R],
) -> Result<Vec<(EpisodeOutcome, u64)>, ExperimentError> {
    assert_eq!(recorders.len(), seeds.len(), "one recorder per episode");
    seeds
        .par_iter()
        .zip(recorders.par_iter_mut())
        .map(|(&seed, rec)| planned_episode(env_config, perception, planner, seed, rec))
        .collect()
}

fn planned_episode(
    env_config: &EnvConfig,
    perception: &Perception,
    planner: Planner<'_>,
    seed: u64,
    rec: &mut impl Recorder,
) -> Result<(EpisodeOutcome, u64), ExperimentError> {
    let mut env = ClothFoldEnv::new(env_config.clone())?;
    let mut cem = Cem::new(planner.cem.clone()).map_err(ExperimentError::Config)?;
    let cell = planner.cell;
    let (mut obs, _) = env.reset(seed)?;
    rec.on_reset(&mut env, &obs)?;
    let mut memory = cell.initial_state(1);
    let mut out = EpisodeOutcome {
        episode_return: 0.0,
        final_normalized_performance: 0.0,
        steps: 0,
        non_finite_positions: 0,
    };
    let mut model_steps = 0;
    let horizon = env_config.horizon;
    for t in 0..horizon {
        let z = perception.encode(std::slice::from_ref(&obs))?;
        let stream = [seed, t as u64];
        // M's samples (at a temperature above 0), per refit of this step's search.
        let mut refit = 0u64;
        let (action, stats) = cem.plan(horizon - t, stream, |seqs, h| {
            refit += 1;
            let sample_seed = derive(
                planner.cem.seed,
                &[STREAM_PLAN, 1, stream[0], stream[1], refit],
            );
            score_in_model(cell, &z, &memory, seqs, h, planner.temperature, sample_seed)
        })?;
        model_steps += stats.model_steps;
        let (_, next) = cell.step(&z, &action, &memory)?;
        memory = next;
        let step = if rec.wants_frames() {
            env.step_with_frames(&action, &mut |e| rec.on_frame(e))?
        } else {
            env.step(&action)?
        };
        rec.on_step(&mut env, &action, &step)?;
        out.episode_return += f64::from(step.reward);
        out.final_normalized_performance = step.info.normalized_performance;
        out.steps += 1;
        out.non_finite_positions = step.info.non_finite_positions;
        obs = step.obs;
    }
    Ok((out, model_steps))
}

/// One real episode planned with M, the planning variant's "generation" (recorded when the
/// engine records); its return is the generation's one candidate's.
pub(crate) fn planned_generation(
    engine: &Engine<'_>,
    state: &SeedState,
) -> Result<Generation, ExperimentError> {
    let planner = Planner::of(engine.config, engine.models)?;
    let mut recorders = vec![engine.record_rollouts.then(RolloutRecorder::new)];
    let (o, model_steps) = evaluate_planner(
        engine.env,
        &engine.models.perception,
        planner,
        &[seeds::evaluation(engine.seed, state.generations, 0, 0)],
        &mut recorders,
    )?
    .remove(0);
    let norm = f64::from(o.final_normalized_performance);
    Ok(Generation {
        returns: vec![o.episode_return],
        real: Some(RealBest {
            episode_return: o.episode_return,
            normalized_performance: norm,
            normalized_performances: vec![norm],
            params: None,
        }),
        env_steps: o.steps as u64,
        model_steps,
        non_finite_positions: o.non_finite_positions,
        restarts: 0,
        param_count: 0,
        dream_return: None,
        rollouts: recorders
            .into_iter()
            .flatten()
            .map(RolloutRecorder::into_rollout)
            .collect(),
    })
}

impl<'a> Planner<'a> {
    /// The planner of the config (`[policy.cem]`, `plan.temperature`) on the models' M.
    pub fn of(config: &'a Config, models: &'a Models) -> Result<Self, ExperimentError> {
        let Memory::Rnn(cell) = &models.memory else {
            return Err(ExperimentError::Config(
                "a planning variant needs a trained MDN-RNN".into(),
            ));
        };
        Ok(Self {
            cell,
            cem: &config.policy.cem,
            temperature: config.plan.temperature as f32,
        })
    }
}
