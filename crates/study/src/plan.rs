//! What a run will do, before it does it: per seed, the real env steps of every stage, the
//! images V trains on, the MDN-RNN windows M trains on, and an estimate of each stage's wall
//! time from a few seconds of calibration on this machine (`clothwm experiment --plan`, and
//! the head of every run).
//!
//! The counts are exact for what the procedure runs: they walk the procedure's own schedule
//! ([`Schedule::walk`]), generation kinds and carry-over rule, and count M's windows and
//! V's and M's splits with the functions their training uses; training counts are upper
//! bounds where early stopping may end V or M sooner. The times are estimates: throughputs
//! measured on small synthetic work, multiplied out.

use std::fmt;
use std::time::Instant;

use foldenv::config::ObservationMode;
use foldenv::{ACTION_DIM, ClothFoldEnv, EnvConfig};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use worldmodel::{BenchConfig, LinearController, holdout_split};

use crate::assemble::mdrnn_config_for;
use crate::config::Config;
use crate::experiment::agent::Actuation;
use crate::experiment::{ExperimentError, GenerationKind, Schedule, carried_over};
use crate::variants::{MemoryKind, Procedure, StateKind, Variant};

/// The work of one stage of one seed.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Stage {
    /// What the stage is, e.g. `kp-wm` or `random data`.
    pub name: String,
    /// Real env steps the stage counts (the budget the study compares at).
    pub env_steps: u64,
    /// Real env steps of the random data that a variant's count starts from (0 for the
    /// other stages and for a variant that does not use the random data): a variant's
    /// metrics end at `data_env_steps + env_steps`.
    pub data_env_steps: u64,
    /// Env steps of the held-out evaluation (not counted as training).
    pub eval_steps: u64,
    /// Whether the env renders the RGB observation in these steps.
    pub rendered: bool,
    /// CMA-ES generations and population, when the stage trains C.
    pub generations: u64,
    /// Candidates per generation.
    pub popsize: u64,
    /// C's parameter count.
    pub params: u64,
    /// Images V is trained on, summed over epochs and retrainings (an upper bound: early
    /// stopping may end sooner).
    pub vae_images: u64,
    /// MDN-RNN windows M is trained on, summed over epochs and iterations (an upper bound).
    pub mdrnn_windows: u64,
    /// Observations V encodes while C is searched.
    pub encoded_images: u64,
    /// MDN-RNN steps taken while C is searched.
    pub rnn_steps: u64,
    /// CNN controller steps.
    pub cnn_steps: u64,
    /// Estimated wall time, seconds (0 until [`Plan::estimate`]).
    pub est_s: f64,
}

/// Throughputs measured on this machine, the basis of the estimates.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Calibration {
    /// Rayon threads.
    pub threads: usize,
    /// Env steps per second with keypoint observations, one env per thread.
    pub env_steps_per_s: f64,
    /// Env steps per second with the RGB observation rendered, one env per thread.
    pub rendered_env_steps_per_s: f64,
    /// The models' benchmark (V training and encoding, M training, one LSTM step, CNN step).
    pub models: worldmodel::BenchReport,
    /// Seconds the calibration took.
    pub wall_s: f64,
}

/// The whole run's plan.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Plan {
    /// Preset or config file name.
    pub preset: String,
    /// Seeds of the run.
    pub seeds: usize,
    /// The stages of one seed, in the order they run.
    pub stages: Vec<Stage>,
    /// The calibration behind the estimates, when made.
    pub calibration: Option<Calibration>,
    /// What the counts leave out (e.g. how restarts of C's search change them).
    pub notes: Vec<String>,
    /// With `--until-decided`: the most seeds a variant may get
    /// (`study.until_decided.max_seeds`), so the longest the run may take.
    pub max_seeds: Option<usize>,
}

impl Plan {
    /// Counts the work of `variants` under `config` (no calibration, no estimates yet).
    pub fn new(
        config: &Config,
        preset: &str,
        variants: &[Variant],
        seeds: usize,
    ) -> Result<Self, ExperimentError> {
        let s = &config.study;
        let h = config.env.horizon as u64;
        let mut stages = vec![Stage {
            name: "random data".into(),
            env_steps: s.random_rollouts as u64 * h,
            rendered: true,
            ..Stage::default()
        }];
        if variants.iter().any(|v| v.state == StateKind::Vae) {
            stages.push(Stage {
                name: "V on the random data".into(),
                vae_images: vae_images(config, s.random_rollouts as u64),
                ..Stage::default()
            });
        }
        for v in variants {
            stages.push(variant_stage(config, v)?);
        }
        let mut notes: Vec<String> = restart_note(config).into_iter().collect();
        if variants
            .iter()
            .any(|v| matches!(v.procedure, Procedure::Dream | Procedure::Plan))
        {
            let c = &config.policy.cem;
            notes.push(format!(
                "the CEM dynamics oracle runs once before the variants: one episode planned by {} refits × {} sequences of {} steps, {} simulated env steps (not in the estimate)",
                c.iterations,
                c.population,
                c.horizon,
                c.episode_model_steps(config.env.horizon)
            ));
        }
        Ok(Self {
            preset: preset.to_string(),
            seeds,
            stages,
            calibration: None,
            notes,
            max_seeds: None,
        })
    }

    /// Fills in every stage's estimated time from `calibration`.
    pub fn estimate(&mut self, calibration: Calibration) {
        let c = &calibration;
        let m = &c.models;
        let threads = c.threads.max(1) as f64;
        for st in &mut self.stages {
            let rate = if st.rendered {
                c.rendered_env_steps_per_s
            } else {
                c.env_steps_per_s
            };
            st.est_s = (st.env_steps + st.eval_steps) as f64 / rate
                + st.encoded_images as f64 / m.vae_encode_img_per_s
                + st.rnn_steps as f64 * m.lstm_step_us * 1e-6 / threads
                + st.cnn_steps as f64 * m.cnn_controller_step_us * 1e-6 / threads
                + st.vae_images as f64 / m.vae_train_img_per_s
                + st.mdrnn_windows as f64 / m.mdrnn_train_seq_per_s;
        }
        self.calibration = Some(calibration);
    }

    /// Estimated seconds of one seed.
    pub fn seed_s(&self) -> f64 {
        self.stages.iter().map(|s| s.est_s).sum()
    }

    /// Estimated seconds of the whole run.
    pub fn total_s(&self) -> f64 {
        self.seed_s() * self.seeds as f64
    }

    /// Estimated seconds of the longest the run may take: [`Plan::total_s`], or with
    /// `--until-decided` every variant at its most seeds.
    pub fn longest_s(&self) -> f64 {
        self.seed_s() * self.max_seeds.unwrap_or(self.seeds).max(self.seeds) as f64
    }

    /// Real env steps of one seed, all stages.
    pub fn seed_env_steps(&self) -> u64 {
        self.stages.iter().map(|s| s.env_steps).sum()
    }
}

/// Images V trains on when trained on `rollouts` rollouts of the horizon's length: every
/// observation of the rollouts its split trains on, each epoch.
fn vae_images(config: &Config, rollouts: u64) -> u64 {
    let train = train_split(config, rollouts);
    train * (config.env.horizon as u64 + 1) * config.vae.max_epochs as u64
}

/// MDN-RNN windows M (with its settings `mdrnn`) trains on over `rollouts` episodes of the
/// horizon's length, all epochs.
fn mdrnn_windows(config: &Config, mdrnn: &worldmodel::MdrnnConfig, rollouts: u64) -> u64 {
    // Windows of `seq_len` steps start every `window_stride` steps of an episode (M's
    // training, `worldmodel::train_mdrnn`).
    let (h, t, stride) = (
        config.env.horizon,
        mdrnn.seq_len,
        mdrnn.window_stride.max(1),
    );
    let per_episode = if h >= t { (h - t) / stride + 1 } else { 0 } as u64;
    train_split(config, rollouts) * per_episode * mdrnn.max_epochs as u64
}

/// Rollouts of `rollouts` that V's and M's split trains on (`study.holdout_fraction` held
/// out).
fn train_split(config: &Config, rollouts: u64) -> u64 {
    holdout_split(rollouts as usize, config.study.holdout_fraction, 0)
        .0
        .len() as u64
}

/// The stage of one variant, counted by walking its schedule as the procedure does
/// ([`Schedule::walk`]): each generation's real rollouts by its kind
/// ([`GenerationKind::of`]), the search ending at `study.max_env_steps`, each iteration's
/// training set kept as the procedure keeps it ([`carried_over`]), V retrained after
/// iteration 0 and M in every iteration where the variant retrains, the held-out
/// evaluation after every iteration begun, and the steps inside M (the dream's episodes,
/// every sequence the planner scores) counted as LSTM steps.
fn variant_stage(config: &Config, v: &Variant) -> Result<Stage, ExperimentError> {
    let s = &config.study;
    let h = config.env.horizon as u64;
    let k = s.rollouts_per_candidate as u64;
    let mdrnn = config.mdrnn_for(v.procedure);
    let keypoint_dim = {
        let mut env = config.env.clone();
        env.observation.mode = ObservationMode::Keypoints;
        let space = ClothFoldEnv::new(env)?.observation_space();
        space.keypoints().map_or(0, |b| b.dim())
    };
    let zd = match v.state {
        StateKind::Keypoints => keypoint_dim,
        StateKind::Vae => config.vae.latent_dim,
        StateKind::Pixels => 0,
    };
    let hd = match v.memory {
        MemoryKind::None => 0,
        _ if !Actuation::for_procedure(config, v.procedure).reads_memory() => 0,
        _ => mdrnn_config_for(&mdrnn, zd).hidden_dim,
    };
    let params = match v.state {
        StateKind::Pixels => config.cnn.num_params()?,
        _ => LinearController::num_params_for(zd + hd),
    };
    let popsize = config.cmaes.popsize_for(params) as u64;
    let rollouts_of =
        |g: usize| GenerationKind::of(config, v.procedure, g).real_rollouts(popsize, k);
    let random = s.random_rollouts as u64;
    let data_steps = if v.state == StateKind::Pixels {
        0
    } else {
        random * h
    };
    let iterations = Schedule::of(config, v).walk(data_steps, |g| rollouts_of(g) * h);
    let outer = iterations.len() as u64;
    let generations: u64 = iterations.iter().map(|&n| n as u64).sum();
    // The rollouts each iteration records, and the sets each iteration's models train on:
    // the random data first, then the last iteration's rollouts and those kept of earlier.
    let recorded: Vec<u64> = iterations
        .iter()
        .map(|&n| (0..n).map(rollouts_of).sum())
        .collect();
    let steps = recorded.iter().sum::<u64>() * h;
    let mut training_sets = vec![random];
    for it in 1..iterations.len() {
        let earlier = random + recorded[..it - 1].iter().sum::<u64>();
        let kept = carried_over(config, v.procedure, earlier as usize) as u64;
        training_sets.push(recorded[it - 1] + kept);
    }
    let retrains = v.procedure.retrains();
    let vae_images_total = if v.state == StateKind::Vae && retrains {
        training_sets[1..]
            .iter()
            .map(|&n| vae_images(config, n))
            .sum()
    } else {
        0
    };
    let mdrnn_total = if v.memory == MemoryKind::Trained {
        let sets = if retrains {
            &training_sets[..]
        } else {
            &training_sets[..1]
        };
        sets.iter().map(|&n| mdrnn_windows(config, &mdrnn, n)).sum()
    } else {
        0
    };
    // The held-out evaluation: the best controller and CMA-ES's mean, or the planner.
    let eval_episodes = match v.procedure {
        Procedure::Plan => s.heldout_variations as u64 + 1,
        _ => 2 * (s.heldout_variations as u64 + 1),
    };
    let eval_steps = if s.heldout_variations > 0 {
        outer * eval_episodes * h
    } else {
        0
    };
    let plan_steps = config.policy.cem.episode_model_steps(config.env.horizon);
    let model_steps = match v.procedure {
        Procedure::Dream => generations * popsize * config.dream.rollouts_per_candidate as u64 * h,
        Procedure::Plan => (generations + outer * eval_episodes) * plan_steps,
        Procedure::Iterative | Procedure::OneShot => 0,
    };
    let searched = steps + eval_steps;
    let plans = v.procedure == Procedure::Plan;
    Ok(Stage {
        name: v.id.to_string(),
        env_steps: steps,
        data_env_steps: data_steps,
        eval_steps,
        rendered: v.state != StateKind::Keypoints,
        generations,
        popsize: if plans { 1 } else { popsize },
        params: if plans { 0 } else { params as u64 },
        vae_images: vae_images_total,
        mdrnn_windows: mdrnn_total,
        encoded_images: if v.state == StateKind::Vae {
            searched
        } else {
            0
        },
        rnn_steps: if hd == 0 {
            0 // no memory, or none that C reads: M is not stepped
        } else {
            model_steps + searched
        },
        cnn_steps: if v.state == StateKind::Pixels {
            searched
        } else {
            0
        },
        est_s: 0.0,
    })
}

/// Measures this machine's throughputs on small work shaped like `config`'s: a few env
/// steps per thread with and without rendering, and the models' benchmark with few batches.
/// Takes a few seconds, on the config's `study.device`.
pub fn calibrate(config: &Config) -> Result<Calibration, ExperimentError> {
    let t0 = Instant::now();
    let device = worldmodel::parse_device(&config.study.device)?;
    let threads = rayon::current_num_threads();
    let mut env = config.env.clone();
    env.observation.mode = ObservationMode::Keypoints;
    let env_steps_per_s = env_rate(&env, threads, 40)?;
    env.observation.mode = ObservationMode::Both;
    let rendered_env_steps_per_s = env_rate(&env, threads, 20)?;
    let bench = BenchConfig {
        vae_train_batches: 2,
        vae_batch_size: config.vae.batch_size,
        vae_encode_images: 64,
        mdrnn_train_batches: 2,
        mdrnn: mdrnn_config_for(&config.mdrnn, 32),
        lstm_steps: 200,
        controller_steps: 1000,
        cnn_controller_steps: 20,
        seed: 0,
    };
    let models = worldmodel::bench_models(&bench, &device)?;
    Ok(Calibration {
        threads,
        env_steps_per_s,
        rendered_env_steps_per_s,
        models,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// Env steps per second of `threads` envs stepping random actions in parallel (building and
/// resetting them is not timed; an env that ends its episode is reset, as in a rollout).
fn env_rate(env: &EnvConfig, threads: usize, steps: usize) -> Result<f64, ExperimentError> {
    let n = threads.max(1);
    let mut envs: Vec<(ClothFoldEnv, ChaCha8Rng)> = (0..n)
        .map(|i| -> Result<_, ExperimentError> {
            let mut e = ClothFoldEnv::new(env.clone())?;
            e.reset(i as u64)?;
            Ok((e, ChaCha8Rng::seed_from_u64(i as u64)))
        })
        .collect::<Result<_, _>>()?;
    let run = |(e, rng): &mut (ClothFoldEnv, ChaCha8Rng), steps: usize| {
        for _ in 0..steps {
            let a: [f32; ACTION_DIM] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let step = e.step(&a)?;
            if step.terminated || step.truncated {
                e.reset(0)?;
            }
        }
        Ok::<(), ExperimentError>(())
    };
    run(&mut envs[0], 2)?; // warm-up
    let t0 = Instant::now();
    envs.par_iter_mut()
        .map(|e| run(e, steps))
        .collect::<Result<Vec<()>, _>>()?;
    Ok((n * steps) as f64 / t0.elapsed().as_secs_f64().max(1e-9))
}

pub use runformat::durations::{duration_unit, fmt_duration};

/// Thousands separated by thin spaces: 2 500 000.
fn fmt_count(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(' ');
        }
        out.push(c);
    }
    out
}

/// How `study.max_restarts` bends the counts, if C's search restarts.
fn restart_note(config: &Config) -> Option<String> {
    let s = &config.study;
    if s.max_restarts == 0 {
        return None;
    }
    let factor = s.restart_popsize_factor;
    let steps = match (factor > 1.0, s.max_env_steps) {
        (false, _) => "the counts hold",
        (true, Some(_)) => {
            "generations are counted at the first λ, env steps end at study.max_env_steps"
        }
        (true, None) => "generations are counted at the first λ, so env steps may be more",
    };
    let how = match s.local_restart_sigma_factor {
        Some(f) => format!(
            "from the best controller with σ0 × {f} once it folds {} or more, else afresh with λ × {factor}",
            s.local_restart_above
        ),
        None => format!("λ × {factor} each time"),
    };
    Some(format!(
        "C's search restarts when it stalls, up to {} times, {how}: {steps}",
        s.max_restarts
    ))
}

impl fmt::Display for Plan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "plan ({}, {} seed{}): per seed, in order",
            self.preset,
            self.seeds,
            if self.seeds == 1 { "" } else { "s" }
        )?;
        writeln!(
            f,
            "  {:<22} {:>12} {:>10} {:>22} {:>12} {:>12} {:>10}",
            "stage", "env steps", "eval steps", "C search", "V images", "M windows", "est. time"
        )?;
        let dash = |n: u64| {
            if n == 0 {
                "—".to_string()
            } else {
                fmt_count(n)
            }
        };
        for st in &self.stages {
            let search = if st.generations > 0 {
                format!(
                    "{} gen × λ {} ({} p)",
                    st.generations, st.popsize, st.params
                )
            } else {
                "—".into()
            };
            let est = if self.calibration.is_some() {
                fmt_duration(st.est_s)
            } else {
                "?".into()
            };
            writeln!(
                f,
                "  {:<22} {:>12} {:>10} {:>22} {:>12} {:>12} {:>10}",
                st.name,
                dash(st.env_steps),
                dash(st.eval_steps),
                search,
                dash(st.vae_images),
                dash(st.mdrnn_windows),
                est
            )?;
        }
        writeln!(
            f,
            "  real env steps per seed: {} (the random data counts for every variant that uses it)",
            fmt_count(self.seed_env_steps())
        )?;
        for note in &self.notes {
            writeln!(f, "  {note}")?;
        }
        if let Some(c) = &self.calibration {
            write!(
                f,
                "  estimated: {} per seed, {} in all",
                fmt_duration(self.seed_s()),
                fmt_duration(self.total_s())
            )?;
            match self.max_seeds {
                Some(n) => writeln!(
                    f,
                    "; with --until-decided at most {} ({n} seeds of every variant; only the variants of undecided pairs get more seeds)",
                    fmt_duration(self.longest_s())
                )?,
                None => writeln!(f)?,
            }
            write!(
                f,
                "  calibrated in {:.1} s on {} threads: {:.0} env steps/s ({:.0} rendered), V trains {:.0} images/s and encodes {:.0}/s, M trains {:.0} windows/s",
                c.wall_s,
                c.threads,
                c.env_steps_per_s,
                c.rendered_env_steps_per_s,
                c.models.vae_train_img_per_s,
                c.models.vae_encode_img_per_s,
                c.models.mdrnn_train_seq_per_s
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::variants::VARIANTS;

    #[test]
    fn restarts_say_how_they_bend_the_counts() {
        let mut config = Config::preset("smoke").unwrap();
        let notes = |c: &Config| Plan::new(c, "smoke", &VARIANTS[4..5], 1).unwrap().notes;
        assert!(notes(&config).is_empty(), "no restarts, nothing to say");
        config.study.max_restarts = 3;
        config.study.restart_popsize_factor = 1.0;
        assert!(
            notes(&config)[0].ends_with("the counts hold"),
            "{:?}",
            notes(&config)
        );
        config.study.restart_popsize_factor = 2.0;
        assert!(notes(&config)[0].contains("may be more"));
        config.study.max_env_steps = Some(10_000);
        let n = notes(&config);
        assert!(
            n[0].contains("up to 3 times, λ × 2") && n[0].contains("max_env_steps"),
            "{n:?}"
        );
        let plan = Plan::new(&config, "smoke", &VARIANTS[4..5], 1).unwrap();
        assert!(plan.to_string().contains(&n[0]), "the note is printed");
        config.study.local_restart_sigma_factor = Some(0.2);
        let n = notes(&config);
        assert!(
            n[0].contains("from the best controller with σ0 × 0.2 once it folds 0.1")
                && n[0].contains("else afresh with λ × 2"),
            "{n:?}"
        );
    }

    #[test]
    fn estimates_scale_with_the_measured_rates() {
        let config = Config::preset("smoke").unwrap();
        let mut plan = Plan::new(&config, "smoke", &VARIANTS[4..5], 2).unwrap();
        let calib = Calibration {
            threads: 2,
            env_steps_per_s: 100.0,
            rendered_env_steps_per_s: 50.0,
            models: worldmodel::BenchReport {
                device: "cpu".into(),
                threads: 2,
                vae_train_img_per_s: 10.0,
                vae_encode_img_per_s: 100.0,
                mdrnn_train_seq_per_s: 10.0,
                lstm_step_us: 100.0,
                controller_step_us: 1.0,
                cnn_controller_step_us: 1000.0,
                linear_controller_params: 0,
                cnn_controller_params: 0,
            },
            wall_s: 0.0,
        };
        plan.estimate(calib);
        let random = &plan.stages[0];
        assert!((random.est_s - random.env_steps as f64 / 50.0).abs() < 1e-9);
        let kp = &plan.stages[1];
        assert!((kp.est_s - (kp.env_steps + kp.eval_steps) as f64 / 100.0).abs() < 1e-9);
        assert!((plan.total_s() - 2.0 * (random.est_s + kp.est_s)).abs() < 1e-9);
        let text = plan.to_string();
        assert!(
            text.contains("kp-only") && text.contains("estimated"),
            "{text}"
        );
    }

    #[test]
    fn counts_are_grouped_and_durations_readable() {
        assert_eq!(fmt_count(2_500_000), "2 500 000");
        assert_eq!(fmt_count(999), "999");
        assert_eq!(fmt_duration(42.0), "42 s");
        assert_eq!(fmt_duration(750.0), "12.5 min");
        assert_eq!(fmt_duration(11_520.0), "3.2 h");
        assert_eq!(fmt_duration(360_000.0), "4.2 days");
    }
}
