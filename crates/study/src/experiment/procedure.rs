//! One variant and one seed, as the study runs it: start afresh (V and M of iteration 0, C's
//! initial search state) or resume from `state.json`; then, for each iteration (or loop):
//! the iteration's models (train V → train M on its data), its generations (each recorded
//! and saved: CMA-ES in the real env, CMA-ES in M's dream with a real rollout now and then,
//! or one real episode planned in M), and the next iteration's training set (its rollouts
//! plus some drawn from all earlier, or all of them for the variants beyond the study);
//! finally the best controller's (or the planner's) rollout.

use std::path::{Path, PathBuf};
use std::time::Instant;

use foldenv::EnvConfig;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use worldmodel::Device;

use super::agent::{Actuation, Perception};
use super::heldout::evaluate_heldout;
use super::{
    Budget, Engine, ExperimentError, GenerationKind, Position, Progress, RolloutRunner, Schedule,
    Search, Shared, mdrnn_config, models, pictures, planner, vae_config,
};
use crate::assemble::{MemoryPart, Models};
use crate::config::Config;
use crate::rundir::{self, SeedState};
use crate::seeds;
use crate::variants::{MemoryKind, Procedure, StateKind, Variant};

/// Runs (or resumes) one variant and seed, its real rollouts on `runner`; returns the
/// generations run by this call.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_variant(
    config: &Config,
    variant: &Variant,
    seed: u64,
    shared: &Shared,
    out: &Path,
    device: &Device,
    progress: &dyn Progress,
    runner: &dyn RolloutRunner,
    budget: &Budget,
) -> Result<u64, ExperimentError> {
    let run = VariantSeed::new(config, variant, seed, shared, out, device, progress, runner)?;
    let loaded = SeedState::load(&run.dir)?;
    if let Some(st) = &loaded
        && st.finished
    {
        progress.advance(run.search_steps(st));
        return Ok(0);
    }
    let (mut state, mut models) = match loaded {
        Some(st) => (run.resume(st)?, None),
        None => {
            let (st, m) = run.start()?;
            (st, Some((0, m)))
        }
    };
    let mut generations_run = 0;
    while run.schedule.runs_iteration(Position::of(&state)) {
        run.ensure_models(&mut state, &mut models)?;
        let m = &models.as_ref().expect("models built above").1;
        if !run.generations(&mut state, m, budget, &mut generations_run)? {
            return Ok(generations_run);
        }
        run.evaluate_heldout(&state, m)?;
        run.end_iteration(&mut state)?;
    }
    run.record_best(&mut state, models.map(|(_, m)| m))?;
    Ok(generations_run)
}

/// How many of `earlier` rollouts (all before the iteration that ends) the next
/// iteration's training set keeps beside the iteration's own: up to
/// `study.carry_over_rollouts`, drawn at random, for the study's iterative variants; every
/// one for the variants beyond the study, which use M as a model, and a model is only as
/// good as its data.
pub(crate) fn carried_over(config: &Config, procedure: Procedure, earlier: usize) -> usize {
    match procedure {
        Procedure::Iterative => earlier.min(config.study.carry_over_rollouts),
        Procedure::OneShot | Procedure::Dream | Procedure::Plan => earlier,
    }
}

/// One variant and seed of a run: what every step reads.
struct VariantSeed<'a> {
    config: &'a Config,
    variant: &'a Variant,
    seed: u64,
    shared: &'a Shared,
    device: &'a Device,
    progress: &'a dyn Progress,
    runner: &'a dyn RolloutRunner,
    /// `RUN/VARIANT/seed-K`.
    dir: PathBuf,
    /// Its iterations (or loops) and generations.
    schedule: Schedule,
    /// The env, with the observations the variant reads.
    env_config: EnvConfig,
}

impl<'a> VariantSeed<'a> {
    #[allow(clippy::too_many_arguments)]
    fn new(
        config: &'a Config,
        variant: &'a Variant,
        seed: u64,
        shared: &'a Shared,
        out: &Path,
        device: &'a Device,
        progress: &'a dyn Progress,
        runner: &'a dyn RolloutRunner,
    ) -> Result<Self, ExperimentError> {
        let dir = rundir::seed_dir(out, variant.id, seed);
        std::fs::create_dir_all(&dir).map_err(|e| ExperimentError::io(&dir, e))?;
        let mut env_config: EnvConfig = config.env.clone();
        env_config.observation.mode = match variant.state {
            StateKind::Keypoints => foldenv::config::ObservationMode::Keypoints,
            _ => foldenv::config::ObservationMode::Both,
        };
        Ok(Self {
            config,
            variant,
            seed,
            shared,
            device,
            progress,
            runner,
            dir,
            schedule: Schedule::of(config, variant),
            env_config,
        })
    }

    /// Variants 1–4 and those beyond the study record every rollout and retrain V and M
    /// on them.
    fn iterative(&self) -> bool {
        self.variant.procedure.retrains()
    }

    /// The real env steps a fresh start counts: the random data's, for the variants that
    /// use it.
    fn start_steps(&self) -> u64 {
        let uses_data = self.variant.state != StateKind::Pixels;
        if uses_data {
            self.shared.random_steps
        } else {
            0
        }
    }

    /// The real env steps of `state`'s search (the progress the plan counts for the
    /// variant's stage).
    fn search_steps(&self, state: &SeedState) -> u64 {
        state.env_steps.saturating_sub(self.start_steps())
    }

    /// A fresh start: the models of iteration 0 on the random data and C's initial search
    /// state, with the random data's env steps (variants that use it) and the models' time.
    fn start(&self) -> Result<(SeedState, Models), ExperimentError> {
        rundir::remove_records(&self.dir);
        let t_models = Instant::now();
        let m = self.models(0, &self.shared.random)?;
        let mut st = m.fresh_state(self.config, self.seed, None)?;
        st.env_steps = self.start_steps();
        st.wall_s = t_models.elapsed().as_secs_f64();
        st.training_data = self.shared.random.clone();
        st.all_data = self.shared.random.clone();
        Ok((st, m))
    }

    /// A resume: the metrics cut back to the generations `state` knows, the evaluations to
    /// its finished iterations.
    fn resume(&self, state: SeedState) -> Result<SeedState, ExperimentError> {
        rundir::truncate_records(&self.dir, state.generations)?;
        rundir::truncate_evals(&self.dir, state.iteration)?;
        self.progress.advance(self.search_steps(&state));
        Ok(state)
    }

    /// Makes `models` those of the current iteration (one-shot variants keep the models of
    /// iteration 0 for every loop), training them if needed.
    fn ensure_models(
        &self,
        state: &mut SeedState,
        models: &mut Option<(usize, Models)>,
    ) -> Result<(), ExperimentError> {
        let model_iter = if self.iterative() { state.iteration } else { 0 };
        if models.as_ref().is_none_or(|(i, _)| *i != model_iter) {
            let t_models = Instant::now();
            let m = self.models(model_iter, &state.training_data)?;
            let c_params = m.brain.num_params()?;
            if state.es.dim() != c_params {
                return Err(ExperimentError::Corrupt(
                    self.dir.join("state.json"),
                    format!(
                        "its search has {} parameters but this variant's C has {c_params} (a \
                         version of clothwm that gave C other inputs made it)",
                        state.es.dim()
                    ),
                ));
            }
            *models = Some((model_iter, m));
            // Training V and M is part of the variant's wall time (after a resume, loading
            // them is counted instead: a small understatement of that run's time).
            state.wall_s += t_models.elapsed().as_secs_f64();
        }
        Ok(())
    }

    /// The rest of the current iteration's generations, each run by the engine, saved and
    /// said; `false` when the budget stopped them first.
    fn generations(
        &self,
        state: &mut SeedState,
        m: &Models,
        budget: &Budget,
        generations_run: &mut u64,
    ) -> Result<bool, ExperimentError> {
        let (seed, variant) = (self.seed, self.variant);
        let mut search = Search::of(self.config)?;
        if variant.procedure == Procedure::Dream {
            search.ipop.max_restarts = self.config.dream.max_restarts;
        }
        let engine = Engine {
            config: self.config,
            env: &self.env_config,
            models: m,
            seed,
            search,
            runner: self.runner,
            dir: &self.dir,
            variant: variant.id,
            record_rollouts: self.iterative(),
        };
        while self.schedule.runs_generation(Position::of(state)) {
            if !budget.spend() {
                return Ok(false);
            }
            let (g, restarts, steps) = (state.generations, state.restarts, state.env_steps);
            let kind = GenerationKind::of(
                self.config,
                variant.procedure,
                state.generation_in_iteration,
            );
            let record = engine.step(state, kind)?;
            state.save(&self.dir)?;
            *generations_run += 1;
            self.progress.advance(state.env_steps - steps);
            // A blow-up is said on the line of the generation it happened in.
            let blew_up = match record.non_finite_positions {
                0 => String::new(),
                n => format!("  NON-FINITE POSITIONS {n}"),
            };
            // A dream generation's mean is the dream's; its real rollout, if any, is shown.
            let (mean_label, real) = match record.dream_return {
                Some(d) => (
                    "dream mean",
                    format!("  dream {d:>8.3} real {:>8.3}", record.best_return),
                ),
                None if variant.procedure == Procedure::Dream => ("dream mean", String::new()),
                None => ("mean", String::new()),
            };
            self.progress.line(&format!(
                "{:<18} seed {seed}  gen {:>4}  best {:>9.3}  {mean_label} {:>9.3}{real}  norm {:>6.3}  env steps {:>9}  {:>7.1} s{blew_up}",
                variant.id, g, state.best_return, record.mean_return, state.best_normalized_performance, state.env_steps, state.wall_s
            ));
            if state.restarts > restarts {
                self.progress.line(&format!(
                    "{:<18} seed {seed}  gen {g:>4} began restart {} of the search (the last had stopped), λ = {}, σ = {}",
                    variant.id,
                    state.restarts,
                    state.es.popsize(),
                    state.es.sigma()
                ));
            }
        }
        Ok(true)
    }

    /// Runs the best controller and the CMA-ES mean on the held-out cloths and the training
    /// start state, and appends the results to `eval.jsonl`.
    fn evaluate_heldout(&self, state: &SeedState, m: &Models) -> Result<(), ExperimentError> {
        let (id, seed, it) = (self.variant.id, self.seed, state.iteration);
        self.progress.status(&format!(
            "{id} seed {seed}: held-out evaluation of iteration {it}"
        ));
        let records = evaluate_heldout(
            self.config,
            &self.env_config,
            m,
            state,
            seed,
            (id, it),
            self.runner,
            self.variant.procedure == Procedure::Plan,
        )?;
        for r in &records {
            rundir::append_eval(&self.dir, r)?;
        }
        match &records[..] {
            [best, mean] => self.progress.line(&format!(
                "{id:<18} seed {seed}  iteration {it} held-out norm: best {:.3}  mean {:.3}  (best on the training start {:.3})",
                best.heldout_normalized_performance,
                mean.heldout_normalized_performance,
                best.train_start_normalized_performance
            )),
            [planned] => self.progress.line(&format!(
                "{id:<18} seed {seed}  iteration {it} held-out norm: planner {:.3}  (on the training start {:.3})",
                planned.heldout_normalized_performance, planned.train_start_normalized_performance
            )),
            _ => {}
        }
        Ok(())
    }

    /// Closes the current iteration: the next one's training set (this iteration's rollouts
    /// plus some drawn from all earlier), saved.
    fn end_iteration(&self, state: &mut SeedState) -> Result<(), ExperimentError> {
        let it = state.iteration;
        if self.iterative() {
            let rollout_dir = rundir::rollouts_dir(&self.dir, it);
            let new: Vec<PathBuf> = state
                .all_data
                .iter()
                .filter(|p| p.starts_with(&rollout_dir))
                .cloned()
                .collect();
            let mut earlier: Vec<PathBuf> = state
                .all_data
                .iter()
                .filter(|p| !p.starts_with(&rollout_dir))
                .cloned()
                .collect();
            if self.variant.procedure == Procedure::Iterative {
                let mut rng = ChaCha8Rng::seed_from_u64(seeds::carry_over(self.seed, it));
                earlier.shuffle(&mut rng);
            }
            earlier.truncate(carried_over(
                self.config,
                self.variant.procedure,
                earlier.len(),
            ));
            state.training_data = new.into_iter().chain(earlier).collect();
        }
        state.iteration += 1;
        state.generation_in_iteration = 0;
        state.save(&self.dir).map_err(ExperimentError::from)
    }

    /// Runs the best controller once more for its pictures, and marks the variant finished.
    fn record_best(
        &self,
        state: &mut SeedState,
        models: Option<Models>,
    ) -> Result<(), ExperimentError> {
        self.progress.status(&format!(
            "{} seed {}: recording the best controller",
            self.variant.id, self.seed
        ));
        let m = match models {
            Some(m) => m,
            // The models of the last iteration run (fewer than the schedule's when
            // `max_env_steps` ended the search early).
            None => self.models(state.iteration.saturating_sub(1), &state.training_data)?,
        };
        let planner = match self.variant.procedure {
            Procedure::Plan => Some(planner::Planner::of(self.config, &m)?),
            _ => None,
        };
        pictures::best_rollout(
            self.config,
            &self.env_config,
            &m,
            &state.best_params,
            planner,
            self.seed,
            &rundir::best_dir(&self.dir),
        )?;
        state.finished = true;
        state.save(&self.dir)?;
        Ok(())
    }

    /// V, M and C of `iteration`, trained on `training_data` (or loaded when a resumed run
    /// trained them already); V of iteration 0 is the shared one.
    fn models(
        &self,
        iteration: usize,
        training_data: &[PathBuf],
    ) -> Result<Models, ExperimentError> {
        let (config, variant, seed) = (self.config, self.variant, self.seed);
        let (shared, device, progress) = (self.shared, self.device, self.progress);
        let dir = self.dir.as_path();
        let iter_dir = rundir::models_dir(dir, iteration);
        let tag = format!("{} seed {seed} iteration {iteration}", variant.id);
        let retrain = variant.procedure.retrains() && iteration > 0;
        let needs_data =
            variant.memory == MemoryKind::Trained || (variant.state == StateKind::Vae && retrain);
        // V and M read the training data from the files; eight rollouts spread over it stay
        // in memory for the pictures.
        let rollouts = if needs_data {
            let (n, k) = (training_data.len(), training_data.len().min(8));
            let picks: Vec<PathBuf> = (0..k)
                .map(|i| training_data[if k > 1 { i * (n - 1) / (k - 1) } else { 0 }].clone())
                .collect();
            models::load_rollouts(&picks)?
        } else {
            Vec::new()
        };
        let holdout = config.study.holdout_fraction;
        let perception = match variant.state {
            StateKind::Keypoints => Perception::Keypoints(shared.standardizer.clone()),
            StateKind::Pixels => Perception::Pixels,
            StateKind::Vae => {
                let vae = if retrain {
                    progress.status(&format!("{tag}: training V"));
                    models::train_or_load_vae_from_files(
                        &vae_config(config, seed, iteration),
                        training_data,
                        holdout,
                        device,
                        &rundir::vae_dir(&iter_dir),
                        progress,
                        &tag,
                    )?
                } else {
                    worldmodel::load_vae(
                        &shared.vae0_dir,
                        rundir::VAE_CHECKPOINT,
                        Some(config.vae.latent_dim),
                        device,
                    )?
                    .0
                };
                Perception::vae(vae)?
            }
        };
        let zd = perception.state_dim();
        let memory = match variant.memory {
            MemoryKind::None => MemoryPart::None,
            MemoryKind::Untrained => MemoryPart::Untrained,
            MemoryKind::Trained => {
                progress.status(&format!("{tag}: training M"));
                let vae = match &perception {
                    Perception::Vae(v, _) => Some(v.as_ref()),
                    _ => None,
                };
                progress.status(&format!(
                    "{tag}: reading {} rollouts for M",
                    training_data.len()
                ));
                let eps = models::episodes_from_files(training_data, vae, &shared.standardizer)?;
                let cfg = mdrnn_config(config, variant.procedure, seed, iteration, zd);
                let mdir = rundir::mdrnn_dir(&iter_dir);
                let m = models::train_or_load_mdrnn(
                    &cfg, &eps, holdout, device, &mdir, progress, &tag,
                )?;
                models::write_open_loop_errors(
                    &m,
                    &eps,
                    holdout,
                    &cfg,
                    config,
                    &mdir.join(rundir::OPEN_LOOP_JSON),
                )?;
                if iteration + 1 == self.schedule.iterations
                    || !rundir::mdrnn_dir(dir)
                        .join(rundir::PREDICTIONS_PNG)
                        .exists()
                {
                    pictures::mdrnn_predictions(
                        &m,
                        vae,
                        &shared.standardizer,
                        &rollouts,
                        config,
                        &rundir::mdrnn_dir(dir),
                    )?;
                }
                MemoryPart::Trained(m.to_cell(foldenv::ACTION_DIM)?)
            }
        };
        if let Perception::Vae(vae, _) = &perception {
            let imgs = if rollouts.is_empty() {
                models::load_rollouts(&shared.random[..shared.random.len().min(8)])?
            } else {
                rollouts
            };
            pictures::vae_reconstructions(vae, &imgs, &rundir::vae_dir(dir))?;
        }
        Ok(Models::assemble(config, seed, perception, memory)?
            .with_actuation(config, Actuation::for_procedure(config, variant.procedure)))
    }
}
