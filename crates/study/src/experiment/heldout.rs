//! The held-out evaluation after every iteration (or loop): the best controller so far and
//! the CMA-ES mean, each run on `study.heldout_variations` cloth variations that training
//! never sees (drawn from `study.heldout_variation_seed`) and once on the training start
//! state. A controller that found a fold by luck on one start state scores high on the
//! latter and low on the former.

use foldenv::EnvConfig;

use super::agent::EpisodeOutcome;
use super::planner::{Planner, evaluate_planner};
use super::{Evaluation, ExperimentError, RolloutRunner};
use crate::assemble::Models;
use crate::config::Config;
use crate::rundir::{EvalController, EvalRecord, SeedState};
use crate::seeds;

/// Evaluates the best controller and the CMA-ES mean of `state` with the models `m`, or with
/// `plan` the planner with the iteration's M (recorded as the "best" controller);
/// `env_config` is the variant's training env, `tag` its (variant id, iteration). Returns
/// nothing when the evaluation is off (`heldout_variations = 0`) or no candidate has run.
#[allow(clippy::too_many_arguments)]
pub(super) fn evaluate_heldout(
    config: &Config,
    env_config: &EnvConfig,
    m: &Models,
    state: &SeedState,
    seed: u64,
    tag: (&str, usize),
    runner: &dyn RolloutRunner,
    plan: bool,
) -> Result<Vec<EvalRecord>, ExperimentError> {
    let k = config.study.heldout_variations;
    if k == 0 || (!plan && state.best_params.is_empty()) {
        return Ok(Vec::new());
    }
    let heldout_env = heldout_env(config, env_config);
    let start_seed = seeds::evaluation(seed, 0, 0, 0);
    // Each controller's k held-out episodes, one after the other, and its start episode.
    let (controllers, heldout, start): (&[EvalController], _, _) = if plan {
        let planner = Planner::of(config, m)?;
        let run =
            |env: &EnvConfig, seeds: Vec<u64>| -> Result<Vec<EpisodeOutcome>, ExperimentError> {
                let mut recorders = vec![(); seeds.len()];
                Ok(
                    evaluate_planner(env, &m.perception, planner, &seeds, &mut recorders)?
                        .into_iter()
                        .map(|(o, _)| o)
                        .collect(),
                )
            };
        (
            &[EvalController::Best],
            run(&heldout_env, (0..k as u64).collect())?,
            run(env_config, vec![start_seed])?,
        )
    } else {
        let params = vec![
            state.best_params.clone(),
            state.es.mean().iter().map(|&v| v as f32).collect(),
        ];
        let run = |env: &EnvConfig, per: usize, episode_seeds: Vec<u64>| {
            let episodes = runner.evaluate(&Evaluation {
                env,
                models: m,
                params: &params,
                per_candidate: per,
                seeds: &episode_seeds,
                record: false,
            })?;
            Ok::<_, ExperimentError>(episodes.into_iter().map(|e| e.outcome).collect::<Vec<_>>())
        };
        // Episode seed i picks held-out variation i.
        (
            &[EvalController::Best, EvalController::Mean],
            run(&heldout_env, k, (0..2).flat_map(|_| 0..k as u64).collect())?,
            run(env_config, 1, vec![start_seed; 2])?,
        )
    };
    Ok(controllers
        .iter()
        .zip(heldout.chunks(k))
        .zip(&start)
        .map(|((&controller, held), start)| record(state, seed, tag, controller, held, start))
        .collect())
}

/// The training env on `study.heldout_variations` variations drawn from
/// `study.heldout_variation_seed`: episode seed i is held-out variation i.
fn heldout_env(config: &Config, env_config: &EnvConfig) -> EnvConfig {
    let mut env = env_config.clone();
    env.variations.count = config.study.heldout_variations;
    env.variations.seed = config.study.heldout_variation_seed;
    env
}

fn record(
    state: &SeedState,
    seed: u64,
    tag: (&str, usize),
    controller: EvalController,
    heldout: &[EpisodeOutcome],
    start: &EpisodeOutcome,
) -> EvalRecord {
    let norms: Vec<f64> = heldout
        .iter()
        .map(|o| f64::from(o.final_normalized_performance))
        .collect();
    EvalRecord {
        variant: tag.0.to_string(),
        seed,
        iteration: tag.1 as u64,
        generations: state.generations as u64,
        env_steps: state.env_steps,
        controller,
        train_start_return: start.episode_return,
        train_start_normalized_performance: f64::from(start.final_normalized_performance),
        heldout_returns: heldout.iter().map(|o| o.episode_return).collect(),
        heldout_normalized_performance: norms.iter().sum::<f64>() / norms.len() as f64,
        heldout_normalized_performances: norms,
    }
}
