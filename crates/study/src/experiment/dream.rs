//! Inside M: C's episodes in the dream (Ha & Schmidhuber's Doom agent), and CEM's action
//! sequences scored by rolling M forward. Both start from real states, encoded as the
//! controller sees them, and step M's plain-Rust cell for the whole batch at once.

use foldenv::seeds::derive;
use foldenv::{ACTION_DIM, ClothFoldEnv, EnvConfig, RolloutRecorder};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use worldmodel::{LstmState, MdrnnCell, sample_next};

use super::ExperimentError;
use super::agent::{Actuation, Brain, Memory, Perception, act_all, evaluate};
use super::engine::{Engine, Generation, RealBest, ask, best_index};
use crate::rundir::SeedState;
use crate::seeds;

/// How a dream runs: its length, M's temperature and when its done head ends an episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DreamSettings {
    /// Steps at most (the env's horizon).
    pub horizon: usize,
    /// Temperature of M's samples (`dream.temperature`; 0: the most likely mean).
    pub temperature: f32,
    /// Done probability that ends an episode (`dream.done_threshold`).
    pub done_threshold: f32,
}

/// One dream episode's outcome.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DreamOutcome {
    /// Sum of M's predicted rewards.
    pub episode_return: f64,
    /// Steps before M's done head (or the horizon) ended it.
    pub steps: usize,
}

/// The states the controller sees at the reset of each episode seed, as `perception`
/// encodes them (one reset per distinct variation).
pub fn start_states(
    env_config: &EnvConfig,
    perception: &Perception,
    seeds: &[u64],
) -> Result<Vec<Vec<f32>>, ExperimentError> {
    let mut env = ClothFoldEnv::new(env_config.clone())?;
    let count = env.variations().len() as u64;
    let mut cache: Vec<(u64, Vec<f32>)> = Vec::new();
    seeds
        .iter()
        .map(|&seed| {
            let key = if count == 0 { 0 } else { seed % count };
            if let Some((_, z)) = cache.iter().find(|(k, _)| *k == key) {
                return Ok(z.clone());
            }
            let (obs, _) = env.reset(seed)?;
            let z = perception.encode(std::slice::from_ref(&obs))?;
            cache.push((key, z.clone()));
            Ok(z)
        })
        .collect()
}

/// Runs one dream episode per entry of `starts` (each a start state), episode `i` with
/// C's parameters `params[i / per_candidate]` and M's samples drawn from `sample_seeds[i]`.
pub fn dream_evaluate(
    cell: &MdrnnCell,
    brain: &Brain,
    params: &[Vec<f32>],
    per_candidate: usize,
    starts: &[Vec<f32>],
    sample_seeds: &[u64],
    settings: DreamSettings,
) -> Result<Vec<DreamOutcome>, ExperimentError> {
    let n = starts.len();
    assert_eq!(sample_seeds.len(), n, "one sample seed per dream episode");
    let controllers = brain.controllers(params, per_candidate, n)?;
    let l = cell.arch().latent_dim;
    let mut z: Vec<f32> = starts.concat();
    if z.len() != n * l {
        return Err(ExperimentError::Config(format!(
            "dream start states have {} values, M expects {n} × {l}",
            z.len()
        )));
    }
    let mut rngs: Vec<ChaCha8Rng> = sample_seeds
        .iter()
        .map(|&s| ChaCha8Rng::seed_from_u64(s))
        .collect();
    let mut lstm = cell.initial_state(n);
    let mut outcomes = vec![
        DreamOutcome {
            episode_return: 0.0,
            steps: 0,
        };
        n
    ];
    let mut alive = vec![true; n];
    for _ in 0..settings.horizon {
        if !alive.iter().any(|&a| a) {
            break;
        }
        let actions = act_all(&controllers, per_candidate, n, &z, &lstm.h, |_| None)?;
        let (mixtures, next) = cell.step_par(&z, &actions, &lstm)?;
        z.par_chunks_mut(l)
            .zip(mixtures.par_iter())
            .zip(rngs.par_iter_mut())
            .zip(outcomes.par_iter_mut())
            .zip(alive.par_iter_mut())
            .for_each(|((((zi, mix), rng), out), live)| {
                if !*live {
                    return;
                }
                out.episode_return += f64::from(mix.reward);
                out.steps += 1;
                let done = 1.0 / (1.0 + (-mix.done_logit).exp());
                if done >= settings.done_threshold {
                    *live = false;
                }
                zi.copy_from_slice(&sample_next(mix, settings.temperature, rng));
            });
        lstm = next;
    }
    Ok(outcomes)
}

/// Scores CEM's action sequences (`n × h × ACTION_DIM`) in M: each starts from state `z`
/// and M's memory `memory` (batch 1), takes its actions, and scores the sum of M's
/// predicted rewards, its next states drawn at `temperature` (0: the most likely
/// component's mean, drawing nothing; above 0 sequence `i` draws from
/// `derive(sample_seed, [i])`). The sequences are stepped in one batch per thread; the
/// scores do not depend on the thread count (batching changes no bit of M's step).
pub fn score_in_model(
    cell: &MdrnnCell,
    z: &[f32],
    memory: &LstmState,
    seqs: &[f32],
    h: usize,
    temperature: f32,
    sample_seed: u64,
) -> Result<Vec<f64>, ExperimentError> {
    let per_seq = (h * ACTION_DIM).max(1);
    let n = seqs.len() / per_seq;
    let chunk = n.div_ceil(rayon::current_num_threads().max(1)).max(1);
    let l = z.len();
    // Sequences `first..` of the chunk `seqs`, stepped as one batch.
    let score_batch = |first: usize, seqs: &[f32]| -> Result<Vec<f64>, ExperimentError> {
        let n = seqs.len() / per_seq;
        let mut zb: Vec<f32> = z.repeat(n);
        let mut state = LstmState {
            h: memory.h.repeat(n),
            c: memory.c.repeat(n),
            batch: n,
        };
        let mut rngs: Vec<ChaCha8Rng> = (0..n)
            .map(|i| ChaCha8Rng::seed_from_u64(derive(sample_seed, &[(first + i) as u64])))
            .collect();
        let mut scores = vec![0.0f64; n];
        let mut actions = vec![0.0f32; n * ACTION_DIM];
        for t in 0..h {
            for (i, a) in actions.chunks_exact_mut(ACTION_DIM).enumerate() {
                let at = (i * h + t) * ACTION_DIM;
                a.copy_from_slice(&seqs[at..at + ACTION_DIM]);
            }
            let (mixtures, next) = cell.step(&zb, &actions, &state)?;
            for (((score, mix), zi), rng) in scores
                .iter_mut()
                .zip(&mixtures)
                .zip(zb.chunks_exact_mut(l))
                .zip(&mut rngs)
            {
                *score += f64::from(mix.reward);
                zi.copy_from_slice(&sample_next(mix, temperature, rng));
            }
            state = next;
        }
        Ok(scores)
    };
    let scores: Vec<Vec<f64>> = seqs
        .par_chunks(chunk * per_seq)
        .enumerate()
        .map(|(c, part)| score_batch(c * chunk, part))
        .collect::<Result<_, _>>()?;
    Ok(scores.concat())
}

/// One CMA-ES generation inside M: asks for candidates, runs
/// `dream.rollouts_per_candidate` dream episodes of each from the real start states of their
/// episode seeds (as a real generation would use), tells CMA-ES their mean dream returns.
/// With `real_rollout`, the generation's best candidate (by its dream return) then runs
/// once in the real env (recorded when the engine records): its real return and
/// performance are the generation's best.
pub(crate) fn dream_generation(
    engine: &Engine<'_>,
    state: &mut SeedState,
    real_rollout: bool,
) -> Result<Generation, ExperimentError> {
    let (config, env_config, models, seed) =
        (engine.config, engine.env, engine.models, engine.seed);
    let g = state.generations;
    let k = config.dream.rollouts_per_candidate;
    let Memory::Rnn(cell) = &models.memory else {
        return Err(ExperimentError::Config(
            "a dream variant needs a trained MDN-RNN".into(),
        ));
    };
    let asked = ask(state, models, seed, &engine.search)?;
    let params = &asked.params;
    let n = params.len() * k;
    let episode_seeds: Vec<u64> = (0..n)
        .map(|i| seeds::evaluation(seed, g, i / k, i % k))
        .collect();
    let sample_seeds: Vec<u64> = (0..n).map(|i| seeds::dream(seed, g, i)).collect();
    let starts = start_states(env_config, &models.perception, &episode_seeds)?;
    let settings = DreamSettings {
        horizon: env_config.horizon,
        temperature: config.dream.temperature as f32,
        done_threshold: config.dream.done_threshold as f32,
    };
    let dreams = dream_evaluate(
        cell,
        &models.brain,
        params,
        k,
        &starts,
        &sample_seeds,
        settings,
    )?;
    let returns: Vec<f64> = dreams
        .chunks(k)
        .map(|c| c.iter().map(|o| o.episode_return).sum::<f64>() / k as f64)
        .collect();
    state.es.tell(&asked.candidates, &returns)?;
    let best = best_index(&returns)?;
    let mut generation = Generation {
        real: None,
        env_steps: 0,
        model_steps: dreams.iter().map(|o| o.steps as u64).sum(),
        non_finite_positions: 0,
        restarts: asked.restarts,
        param_count: state.es.dim() as u64,
        dream_return: None,
        rollouts: Vec::new(),
        returns,
    };
    if real_rollout {
        let mut recorders = vec![engine.record_rollouts.then(RolloutRecorder::new)];
        let o = evaluate(
            env_config,
            &models.perception,
            &models.memory,
            &models.brain,
            &Actuation::Picker,
            &params[best..=best],
            1,
            &[seeds::evaluation(seed, g, best, 0)],
            &mut recorders,
        )?
        .remove(0);
        let norm = f64::from(o.final_normalized_performance);
        generation.real = Some(RealBest {
            episode_return: o.episode_return,
            normalized_performance: norm,
            normalized_performances: vec![norm],
            params: Some(params[best].clone()),
        });
        generation.env_steps = o.steps as u64;
        generation.non_finite_positions = o.non_finite_positions;
        generation.dream_return = Some(generation.returns[best]);
        generation.rollouts = recorders
            .into_iter()
            .flatten()
            .map(RolloutRecorder::into_rollout)
            .collect();
    }
    Ok(generation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use worldmodel::{LinearController, MdrnnArch};

    fn cell() -> MdrnnCell {
        let arch = MdrnnArch {
            latent_dim: 4,
            action_dim: ACTION_DIM,
            hidden_dim: 8,
            gaussians: 2,
            residual: true,
        };
        MdrnnCell::untrained(arch, 9).unwrap()
    }

    fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(f)
    }

    #[test]
    fn the_dream_follows_its_seeds_temperature_and_done_head() {
        let cell = cell();
        let brain = Brain::Linear { input_dim: 4 + 8 };
        let params: Vec<Vec<f32>> = (0..2)
            .map(|s| LinearController::random(12, s).params())
            .collect();
        let starts = vec![vec![0.1, -0.2, 0.3, 0.0]; 4];
        let run = |seeds: &[u64], temperature: f32, done_threshold: f32| {
            let settings = DreamSettings {
                horizon: 7,
                temperature,
                done_threshold,
            };
            dream_evaluate(&cell, &brain, &params, 2, &starts, seeds, settings).unwrap()
        };
        let a = run(&[1, 2, 3, 4], 1.15, 1.1);
        assert!(
            a.iter().all(|o| o.steps == 7),
            "never done: the horizon ends it"
        );
        assert_eq!(a, in_pool(1, || run(&[1, 2, 3, 4], 1.15, 1.1)));
        assert_ne!(
            a[0].episode_return,
            run(&[5, 2, 3, 4], 1.15, 1.1)[0].episode_return
        );
        // The two episodes of a candidate differ only by their samples.
        assert_ne!(a[0].episode_return, a[1].episode_return);
        // At τ = 0 nothing is drawn: the seeds do not matter.
        assert_eq!(run(&[1, 2, 3, 4], 0.0, 1.1), run(&[7, 8, 9, 10], 0.0, 1.1));
        // A done probability is always at least 0: every episode ends after one step.
        assert!(run(&[1, 2, 3, 4], 1.15, 0.0).iter().all(|o| o.steps == 1));
    }

    #[test]
    fn model_scores_are_reward_sums_whatever_the_threads() {
        let cell = cell();
        let z = [0.3, 0.1, -0.4, 0.2];
        let memory = cell.initial_state(1);
        let (n, h) = (5, 3);
        let seqs: Vec<f32> = (0..n * h * ACTION_DIM)
            .map(|i| ((i * 37) as f32 * 0.11).sin())
            .collect();
        let one = in_pool(1, || {
            score_in_model(&cell, &z, &memory, &seqs, h, 0.0, 0).unwrap()
        });
        let two = in_pool(2, || {
            score_in_model(&cell, &z, &memory, &seqs, h, 0.0, 0).unwrap()
        });
        assert_eq!(one, two);
        // Sequence 3 by hand: M's predicted rewards along its most likely means.
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let (mut zi, mut state, mut total) = (z.to_vec(), memory.clone(), 0.0f64);
        for t in 0..h {
            let a = &seqs[(3 * h + t) * ACTION_DIM..(3 * h + t + 1) * ACTION_DIM];
            let (mix, next) = cell.step(&zi, a, &state).unwrap();
            total += f64::from(mix[0].reward);
            zi = sample_next(&mix[0], 0.0, &mut rng);
            state = next;
        }
        assert_eq!(one[3], total);
        // Sampling: seeded per sequence, so the threads still do not matter.
        let hot = |threads| {
            in_pool(threads, || {
                score_in_model(&cell, &z, &memory, &seqs, h, 1.0, 4).unwrap()
            })
        };
        assert_eq!(hot(1), hot(2));
        assert_ne!(hot(1), one);
    }
}
