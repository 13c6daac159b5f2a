//! Convenience loops around ask/tell: a single run, and IPOP restarts for multimodal problems.

use serde::{Deserialize, Serialize};

use crate::config::{CmaesConfig, Direction};
use crate::error::CmaesError;
use crate::stop::StopReason;
use crate::strategy::Cmaes;

/// Result of a driver loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Best candidate found.
    pub best_x: Vec<f64>,
    /// Its fitness (caller's sign).
    pub best_f: f64,
    /// Evaluations spent (never more than the budget).
    pub evaluations: u64,
    /// Generations run (summed over restarts for IPOP).
    pub generations: u64,
    /// Why the (last) run ended.
    pub stop: StopReason,
    /// Population size of each run, in order (one entry without restarts).
    pub popsizes: Vec<usize>,
}

/// Runs ask/tell on `f` until a stopping criterion holds or the next generation would exceed
/// `max_evals` evaluations; `config.direction` decides whether `f` is minimised or maximised.
pub fn optimize<F: FnMut(&[f64]) -> f64>(
    mut f: F,
    x0: &[f64],
    config: CmaesConfig,
    max_evals: u64,
) -> Result<Outcome, CmaesError> {
    let mut es = Cmaes::new(x0, config)?;
    let stop = run(&mut es, &mut f, max_evals);
    let (x, fx) = es.best().ok_or(CmaesError::NoFiniteFitness)?;
    Ok(Outcome {
        best_x: x.to_vec(),
        best_f: fx,
        evaluations: es.evaluations(),
        generations: es.generation(),
        stop,
        popsizes: vec![es.popsize()],
    })
}

/// [`optimize`] with `Direction::Minimize`.
pub fn minimize<F: FnMut(&[f64]) -> f64>(
    f: F,
    x0: &[f64],
    config: CmaesConfig,
    max_evals: u64,
) -> Result<Outcome, CmaesError> {
    let config = CmaesConfig {
        direction: Direction::Minimize,
        ..config
    };
    optimize(f, x0, config, max_evals)
}

/// [`optimize`] with `Direction::Maximize`.
pub fn maximize<F: FnMut(&[f64]) -> f64>(
    f: F,
    x0: &[f64],
    config: CmaesConfig,
    max_evals: u64,
) -> Result<Outcome, CmaesError> {
    let config = CmaesConfig {
        direction: Direction::Maximize,
        ..config
    };
    optimize(f, x0, config, max_evals)
}

/// Steps `es` until it stops or the budget (counted from its current evaluations) is spent.
fn run<F: FnMut(&[f64]) -> f64>(es: &mut Cmaes, f: &mut F, max_evals: u64) -> StopReason {
    loop {
        if let Some(reason) = es.should_stop() {
            return reason;
        }
        if es.evaluations() + es.popsize() as u64 > max_evals {
            return StopReason::MaxEvaluations;
        }
        let candidates = es.ask();
        let fitness: Vec<f64> = candidates.iter().map(|x| f(x)).collect();
        if es.tell(&candidates, &fitness).is_err() {
            // Unreachable: the candidates are the strategy's own.
            return StopReason::NumericalBreakdown;
        }
    }
}

/// IPOP-CMA-ES settings (Auger & Hansen 2005, "A restart CMA evolution strategy with
/// increasing population size").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpopConfig {
    /// Restarts after the first run (default 9, the paper's).
    pub max_restarts: usize,
    /// Population growth per restart (default 2.0, the paper's).
    pub popsize_factor: f64,
}

impl Default for IpopConfig {
    fn default() -> Self {
        Self {
            max_restarts: 9,
            popsize_factor: 2.0,
        }
    }
}

/// IPOP-CMA-ES: runs [`optimize`]-style loops from `x0`, restarting with the population
/// multiplied by `ipop.popsize_factor` whenever a run stops for a local reason (TolFun, TolX,
/// condition, no effect, `stop.max_generations`), until the target is reached, `max_evals`
/// evaluations are spent in total, or the restarts run out. Restart k uses seed
/// `config.seed ^ (k · 0x9E37_79B9_7F4A_7C15)`; `stop.max_evaluations` is ignored in favour of
/// `max_evals`.
pub fn ipop<F: FnMut(&[f64]) -> f64>(
    mut f: F,
    x0: &[f64],
    config: CmaesConfig,
    ipop: &IpopConfig,
    max_evals: u64,
) -> Result<Outcome, CmaesError> {
    if !(ipop.popsize_factor.is_finite() && ipop.popsize_factor >= 1.0) {
        return Err(CmaesError::InvalidConfig(format!(
            "ipop.popsize_factor = {} must be at least 1",
            ipop.popsize_factor
        )));
    }
    let mut best: Option<(Vec<f64>, f64)> = None;
    let (mut evaluations, mut generations) = (0, 0);
    let mut popsizes = Vec::new();
    let mut popsize = config.popsize;
    let mut stop = StopReason::MaxEvaluations;
    for restart in 0..=ipop.max_restarts {
        let mut run_config = config.clone();
        run_config.popsize = popsize;
        run_config.seed = config.seed ^ (restart as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        run_config.stop.max_evaluations = None;
        let mut es = Cmaes::new(x0, run_config)?;
        popsizes.push(es.popsize());
        stop = run(&mut es, &mut f, max_evals - evaluations);
        evaluations += es.evaluations();
        generations += es.generation();
        if let Some((x, fx)) = es.best() {
            let better = match (&best, config.direction) {
                (None, _) => true,
                (Some((_, b)), Direction::Minimize) => fx < *b,
                (Some((_, b)), Direction::Maximize) => fx > *b,
            };
            if better {
                best = Some((x.to_vec(), fx));
            }
        }
        if !stop.is_local() {
            break;
        }
        popsize = Some((es.popsize() as f64 * ipop.popsize_factor).round() as usize);
    }
    let (best_x, best_f) = best.ok_or(CmaesError::NoFiniteFitness)?;
    Ok(Outcome {
        best_x,
        best_f,
        evaluations,
        generations,
        stop,
        popsizes,
    })
}
