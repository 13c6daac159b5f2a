//! The generation engine. A generation of C's search — CMA-ES with every candidate in the
//! real env, CMA-ES inside M's dream with the best candidate run for real now and then, or
//! one real episode planned with CEM in M — comes back as a [`Generation`], and
//! [`Engine::step`] folds it into the seed's [`SeedState`] in one place: the best
//! controller so far, the real and model step counters, the time, the recorded rollouts
//! and the generation's line of `metrics.jsonl`. The study's procedure and `clothwm train
//! controller` both drive it, each walking its [`Schedule`](super::Schedule).

use std::path::Path;
use std::time::Instant;

use dataset::Rollout;
use foldenv::EnvConfig;

use super::{
    Evaluation, ExperimentError, RolloutRunner, Search, agent, dream, planner, restart_if_stopped,
};
use crate::assemble::Models;
use crate::config::Config;
use crate::rundir::{self, GenerationRecord, SeedState};
use crate::seeds;
use crate::stats::mean_ci95;
use crate::variants::Procedure;

/// Which generation to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GenerationKind {
    /// CMA-ES, every candidate run `search.rollouts_per_candidate` times in the real env.
    Real,
    /// CMA-ES inside M (`[dream]`); with `real_rollout`, the generation's best candidate by
    /// its dream return then runs once in the real env.
    Dream {
        /// Whether the best candidate runs in the real env.
        real_rollout: bool,
    },
    /// One real episode planned with CEM in M (`[plan]`, `[policy.cem]`).
    Plan,
}

impl GenerationKind {
    /// The kind of generation `g` (0-based) of an iteration of a variant run by
    /// `procedure`.
    pub fn of(config: &Config, procedure: Procedure, g: usize) -> Self {
        match procedure {
            Procedure::Iterative | Procedure::OneShot => Self::Real,
            Procedure::Dream => Self::Dream {
                real_rollout: config.dream.real_rollout_after(g),
            },
            Procedure::Plan => Self::Plan,
        }
    }

    /// The real rollouts the generation runs when CMA-ES asks for `popsize` candidates and
    /// runs each `rollouts_per_candidate` times.
    pub fn real_rollouts(self, popsize: u64, rollouts_per_candidate: u64) -> u64 {
        match self {
            Self::Real => popsize * rollouts_per_candidate,
            Self::Dream { real_rollout } => u64::from(real_rollout),
            Self::Plan => 1,
        }
    }
}

/// What one generation did, whatever its kind, before it is folded into the seed's state.
pub(crate) struct Generation {
    /// The candidates' returns, as told to CMA-ES (a dream generation's are dream returns;
    /// a planned episode is a single candidate).
    pub returns: Vec<f64>,
    /// The generation's best in the real env; `None` when nothing ran there.
    pub real: Option<RealBest>,
    /// Real env steps taken.
    pub env_steps: u64,
    /// Steps inside M taken.
    pub model_steps: u64,
    /// Non-finite positions of the generation's real rollouts.
    pub non_finite_positions: u64,
    /// Restarts of the search before the generation.
    pub restarts: u64,
    /// C's parameter count (0 for a planner).
    pub param_count: u64,
    /// The dream return of the candidate run in the real env, if any.
    pub dream_return: Option<f64>,
    /// The real rollouts, when recorded.
    pub rollouts: Vec<Rollout>,
}

/// The best of a generation's real rollouts (a candidate's mean over its rollouts).
pub(crate) struct RealBest {
    /// Its return.
    pub episode_return: f64,
    /// Its final normalised performance.
    pub normalized_performance: f64,
    /// The normalised performance of every candidate run in the real env (the best so far
    /// is the highest of any, whichever return it came with).
    pub normalized_performances: Vec<f64>,
    /// C's parameters (`None` for a planner, which has none).
    pub params: Option<Vec<f32>>,
}

/// What a generation needs besides the seed's state: the env, the agent, the search and
/// where its rollouts run and its records go.
pub struct Engine<'a> {
    /// The config (the dream's and the planner's settings).
    pub config: &'a Config,
    /// The env, with the observations the agent reads.
    pub env: &'a EnvConfig,
    /// V, M and C.
    pub models: &'a Models,
    /// The seed of the run.
    pub seed: u64,
    /// How C's search samples and restarts.
    pub search: Search,
    /// Where the real generations' rollouts run.
    pub runner: &'a dyn RolloutRunner,
    /// The directory of `metrics.jsonl` (a variant and seed's).
    pub dir: &'a Path,
    /// The variant id the records carry.
    pub variant: &'a str,
    /// Whether the real rollouts are recorded, written under `dir` and added to
    /// `state.all_data` (M's next data).
    pub record_rollouts: bool,
}

impl Engine<'_> {
    /// Runs one generation of `kind` and folds it into `state`: the bests, the step
    /// counters and the time; the recorded rollouts written to `rollouts/` and listed in
    /// `state.all_data`; the record appended to `metrics.jsonl`; the generation counters
    /// advanced. Saving `state` is the caller's (after what it keeps beside it). Returns
    /// the record.
    pub fn step(
        &self,
        state: &mut SeedState,
        kind: GenerationKind,
    ) -> Result<GenerationRecord, ExperimentError> {
        let t0 = Instant::now();
        let mut generation = match kind {
            GenerationKind::Real => self.real(state)?,
            GenerationKind::Dream { real_rollout } => {
                dream::dream_generation(self, state, real_rollout)?
            }
            GenerationKind::Plan => planner::planned_generation(self, state)?,
        };
        let rollouts = std::mem::take(&mut generation.rollouts);
        let record = self.fold(generation, state, t0);
        if self.record_rollouts {
            let dir = rundir::rollouts_dir(self.dir, state.iteration);
            std::fs::create_dir_all(&dir).map_err(|e| ExperimentError::io(&dir, e))?;
            for (i, rollout) in rollouts.iter().enumerate() {
                let path = rundir::rollout_file(&dir, record.generation as usize, i);
                rollout.write_npz(&path)?;
                state.all_data.push(path);
            }
        }
        rundir::append_record(self.dir, &record)?;
        state.generations += 1;
        state.generation_in_iteration += 1;
        Ok(record)
    }
}

/// The episode seeds of generation `g`'s `popsize × k` rollouts, candidate-major: from
/// (generation, candidate, rollout), or, when the candidates share their start states, from
/// (generation, rollout) alone.
fn episode_seeds(seed: u64, g: usize, popsize: usize, k: usize, common: bool) -> Vec<u64> {
    let candidate = |i: usize| if common { 0 } else { i / k };
    (0..popsize * k)
        .map(|i| seeds::evaluation(seed, g, candidate(i), i % k))
        .collect()
}

impl Engine<'_> {
    /// CMA-ES in the real env: asks for candidates, runs `search.rollouts_per_candidate`
    /// rollouts of each (seeded from (generation, candidate, rollout), or from (generation,
    /// rollout) when the candidates share their start states) on the runner and tells the
    /// candidates' mean returns.
    fn real(&self, state: &mut SeedState) -> Result<Generation, ExperimentError> {
        let (g, k) = (state.generations, self.search.rollouts_per_candidate);
        let asked = ask(state, self.models, self.seed, &self.search)?;
        let params = &asked.params;
        let seeds_g = episode_seeds(
            self.seed,
            g,
            params.len(),
            k,
            self.search.common_start_states,
        );
        let episodes = self.runner.evaluate(&Evaluation {
            env: self.env,
            models: self.models,
            params,
            per_candidate: k,
            seeds: &seeds_g,
            record: self.record_rollouts,
        })?;
        let (outcomes, rollouts): (Vec<agent::EpisodeOutcome>, Vec<Option<Rollout>>) =
            episodes.into_iter().map(|e| (e.outcome, e.rollout)).unzip();
        let mean_of = |f: &dyn Fn(&agent::EpisodeOutcome) -> f64| -> Vec<f64> {
            outcomes
                .chunks(k)
                .map(|c| c.iter().map(f).sum::<f64>() / k as f64)
                .collect()
        };
        let returns = mean_of(&|o| o.episode_return);
        let norms = mean_of(&|o| f64::from(o.final_normalized_performance));
        state.es.tell(&asked.candidates, &returns)?;
        let best = best_index(&returns)?;
        Ok(Generation {
            real: Some(RealBest {
                episode_return: returns[best],
                normalized_performance: norms[best],
                normalized_performances: norms,
                params: Some(asked.params[best].clone()),
            }),
            returns,
            env_steps: outcomes.iter().map(|o| o.steps as u64).sum(),
            model_steps: 0,
            non_finite_positions: outcomes.iter().map(|o| o.non_finite_positions).sum(),
            restarts: asked.restarts,
            param_count: state.es.dim() as u64,
            dream_return: None,
            rollouts: rollouts.into_iter().flatten().collect(),
        })
    }

    /// Folds `generation` (begun at `t0`) into `state` and returns its record: a better
    /// real return becomes the best controller so far, the best normalised performance so
    /// far is the highest of any real rollout, the steps and the time add up.
    fn fold(&self, generation: Generation, state: &mut SeedState, t0: Instant) -> GenerationRecord {
        let g = generation;
        if let Some(real) = &g.real {
            if real.episode_return > state.best_return {
                state.best_return = real.episode_return;
                if let Some(p) = &real.params {
                    state.best_params = p.clone();
                }
            }
            state.best_normalized_performance = real
                .normalized_performances
                .iter()
                .copied()
                .fold(state.best_normalized_performance, f64::max);
        }
        state.env_steps += g.env_steps;
        state.model_steps += g.model_steps;
        state.wall_s += t0.elapsed().as_secs_f64();
        // A generation with nothing in the real env shows the best so far.
        let (best_return, best_normalized_performance) = match &g.real {
            Some(r) => (r.episode_return, r.normalized_performance),
            None => (state.best_return, state.best_normalized_performance),
        };
        let ci = mean_ci95(&g.returns);
        GenerationRecord {
            variant: self.variant.to_string(),
            seed: self.seed,
            iteration: state.iteration as u64,
            generation: state.generations as u64,
            mean_return: ci.as_ref().map_or(f64::NAN, |c| c.mean),
            ci95_low: ci.as_ref().map_or(f64::NAN, |c| c.low),
            ci95_high: ci.as_ref().map_or(f64::NAN, |c| c.high),
            candidate_returns: g.returns,
            best_return,
            best_so_far_return: state.best_return,
            best_normalized_performance,
            best_so_far_normalized_performance: state.best_normalized_performance,
            env_steps: state.env_steps,
            wall_s: state.wall_s,
            param_count: g.param_count,
            non_finite_positions: g.non_finite_positions,
            restarts: g.restarts,
            model_steps: state.model_steps,
            dream_return: g.dream_return,
        }
    }
}

/// The candidates of a CMA-ES generation.
pub(crate) struct Asked {
    /// Restarts of the search so far.
    pub restarts: u64,
    /// CMA-ES's candidates.
    pub candidates: Vec<Vec<f64>>,
    /// C's parameters of each.
    pub params: Vec<Vec<f32>>,
}

/// The candidates of the next generation, after restarting the search if it has stopped
/// ([`restart_if_stopped`]; restarting here rather than after the last generation's tell
/// leaves a finished search's state, and its held-out evaluation of the mean, with the run
/// that stopped).
pub(crate) fn ask(
    state: &mut SeedState,
    models: &Models,
    seed: u64,
    search: &Search,
) -> Result<Asked, ExperimentError> {
    restart_if_stopped(state, models, seed, search)?;
    let candidates = state.es.ask();
    let params = candidates
        .iter()
        .map(|c| c.iter().map(|&v| v as f32).collect())
        .collect();
    Ok(Asked {
        restarts: state.restarts as u64,
        candidates,
        params,
    })
}

/// The candidate with the best return.
pub(crate) fn best_index(returns: &[f64]) -> Result<usize, ExperimentError> {
    (0..returns.len())
        .max_by(|&a, &b| returns[a].total_cmp(&returns[b]))
        .ok_or_else(|| ExperimentError::Config("CMA-ES proposed no candidates".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_share_start_states_only_when_asked() {
        let own = episode_seeds(7, 3, 4, 2, false);
        let shared = episode_seeds(7, 3, 4, 2, true);
        assert_eq!(own.len(), 8);
        // Each rollout its own start state ...
        let mut distinct = own.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert_eq!(distinct.len(), 8);
        // ... or every candidate the first candidate's two.
        for c in shared.chunks(2) {
            assert_eq!(c, &own[..2]);
        }
        assert_ne!(shared[0], shared[1]);
        // A new generation draws new ones.
        assert_ne!(episode_seeds(7, 4, 4, 2, true)[..2], shared[..2]);
    }
}
