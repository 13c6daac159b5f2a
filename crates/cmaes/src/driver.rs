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
    optimize(f, x0, config.towards(Direction::Minimize), max_evals)
}

/// [`optimize`] with `Direction::Maximize`.
pub fn maximize<F: FnMut(&[f64]) -> f64>(
    f: F,
    x0: &[f64],
    config: CmaesConfig,
    max_evals: u64,
) -> Result<Outcome, CmaesError> {
    optimize(f, x0, config.towards(Direction::Maximize), max_evals)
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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

impl IpopConfig {
    /// Why the run `es`, after `restarts` restarts, is to be replaced by a new one: it has
    /// met a local stopping criterion (TolFun, TolX, condition, no effect,
    /// `stop.max_generations`) and restarts are left. `None` while it goes on, and once it
    /// has stopped for good. For callers that drive the strategy themselves (ask/tell), as
    /// [`ipop`] does.
    pub fn restart_reason(&self, es: &Cmaes, restarts: usize) -> Option<StopReason> {
        if restarts >= self.max_restarts {
            return None;
        }
        es.should_stop().filter(|r| r.is_local())
    }

    /// λ of the run that replaces one of λ = `popsize`: `popsize × popsize_factor`, rounded.
    pub fn next_popsize(&self, popsize: usize) -> usize {
        (popsize as f64 * self.popsize_factor).round() as usize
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
        popsize = Some(ipop.next_popsize(es.popsize()));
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

#[cfg(test)]
mod tests {
    //! Convergence to f < 1e-8 within budgets a little above the usual figures for
    //! (μ/μ_w, λ)-CMA-ES with default λ and above the largest count measured over 30 seeds
    //! before the active update existed (`crates/cmaes/README.md`); the active default needs
    //! fewer. Start points: x0 = 1 (sphere, ellipsoid), x0 = 0 (Rosenbrock), σ0 = 0.5.
    use super::*;
    use crate::config::{CovarianceMode, StopConfig};
    use crate::functions::{rastrigin, rosenbrock, sphere};

    fn config(seed: u64, sigma0: f64, elitism: bool) -> CmaesConfig {
        CmaesConfig {
            sigma0,
            elitism,
            seed,
            mode: CovarianceMode::Full,
            stop: StopConfig {
                target_fitness: Some(1e-8),
                ..Default::default()
            },
            ..Default::default()
        }
    }

    /// Ellipsoid with precomputed axis weights (the test function in `functions` recomputes
    /// them on every call).
    fn ellipsoid(n: usize, condition: f64) -> impl Fn(&[f64]) -> f64 {
        let scales: Vec<f64> = (0..n)
            .map(|i| condition.powf(i as f64 / (n - 1) as f64))
            .collect();
        move |x| x.iter().zip(&scales).map(|(v, s)| s * v * v).sum()
    }

    /// Minimises `f` from `x0` for seeds 0..`seeds`, with and without elitism; every run must
    /// hit 1e-8 within `budget` evaluations, except runs that `local_minimum` accepts (they
    /// must end by a local criterion, not by running out of budget).
    fn assert_solves(
        name: &str,
        f: impl Fn(&[f64]) -> f64,
        x0: &[f64],
        budget: u64,
        seeds: u64,
        local_minimum: impl Fn(f64) -> bool,
    ) {
        for elitism in [false, true] {
            let mut evals = Vec::new();
            let mut trapped = 0;
            for seed in 0..seeds {
                let out = minimize(&f, x0, config(seed, 0.5, elitism), budget).unwrap();
                assert!(out.evaluations <= budget);
                if out.best_f >= 1e-8 && local_minimum(out.best_f) && out.stop.is_local() {
                    trapped += 1;
                    continue;
                }
                assert!(
                    out.best_f < 1e-8,
                    "{name} n={} seed {seed} elitism {elitism}: f = {:e} after {} evals ({:?})",
                    x0.len(),
                    out.best_f,
                    out.evaluations,
                    out.stop
                );
                assert_eq!(out.stop, StopReason::TargetFitness);
                evals.push(out.evaluations);
            }
            assert!(
                trapped <= 1,
                "{name}: {trapped} of {seeds} runs in a local minimum"
            );
            println!(
                "{name} n={} elitism={elitism}: evaluations {evals:?}, {trapped} in the local \
                 minimum (budget {budget})",
                x0.len()
            );
        }
    }

    /// Unimodal functions have no local minimum to accept.
    fn unimodal(_: f64) -> bool {
        false
    }

    /// Rosenbrock in n ≥ 4 has a local minimum near (−1, 1, …, 1) with f ≈ 3.98; default
    /// CMA-ES ends there in some runs (about 10 % here from x0 = 3, 4 % for pycma 4.6; one of
    /// the four 10-D runs below, with and without elitism).
    fn rosenbrock_local(f: f64) -> bool {
        (3.9..4.0).contains(&f)
    }

    #[test]
    fn sphere_10_and_30() {
        assert_solves("sphere", sphere, &[1.0; 10], 1_600, 3, unimodal);
        assert_solves("sphere", sphere, &[1.0; 30], 4_500, 3, unimodal);
    }

    #[test]
    fn ellipsoid_condition_1e6_10_and_30() {
        let (e10, e30) = (ellipsoid(10, 1e6), ellipsoid(30, 1e6));
        assert_solves("ellipsoid", e10, &[1.0; 10], 7_000, 3, unimodal);
        assert_solves("ellipsoid", e30, &[1.0; 30], 46_000, 3, unimodal);
    }

    #[test]
    fn rosenbrock_10_and_30() {
        assert_solves(
            "rosenbrock",
            rosenbrock,
            &[0.0; 10],
            9_000,
            4,
            rosenbrock_local,
        );
        assert_solves(
            "rosenbrock",
            rosenbrock,
            &[0.0; 30],
            60_000,
            4,
            rosenbrock_local,
        );
    }

    #[test]
    fn separable_solves_1000d_ellipsoid() {
        let n = 1000;
        let config = CmaesConfig {
            mode: CovarianceMode::Auto,
            separable_above_dim: 500,
            elitism: false,
            ..config(0, 0.5, false)
        };
        let budget = 450_000;
        let out = minimize(ellipsoid(n, 1e6), &vec![1.0; n], config, budget).unwrap();
        println!(
            "sep ellipsoid n={n}: {} evaluations (budget {budget})",
            out.evaluations
        );
        assert!(out.best_f < 1e-8, "f = {:e} ({:?})", out.best_f, out.stop);
    }

    #[test]
    fn ipop_solves_rastrigin() {
        // σ0 = 2 from x0 = 2.5 (the basin landscape spans [-5, 5]); default λ doubles per
        // restart. A single default-λ run ends in a local minimum.
        let ipop_config = IpopConfig::default();
        for (n, budget) in [(10, 200_000), (30, 1_000_000)] {
            let config = CmaesConfig {
                direction: Direction::Minimize,
                ..config(0, 2.0, false)
            };
            let single = minimize(rastrigin, &vec![2.5; n], config.clone(), budget).unwrap();
            assert!(
                single.best_f > 0.5,
                "n={n}: plain CMA-ES should get stuck here"
            );
            let out = ipop(rastrigin, &vec![2.5; n], config, &ipop_config, budget).unwrap();
            println!(
                "rastrigin n={n}: {} evaluations, popsizes {:?} (budget {budget})",
                out.evaluations, out.popsizes
            );
            assert!(out.best_f < 1e-8, "n={n}: f = {:e}", out.best_f);
            assert!(out.evaluations <= budget);
        }
    }

    #[test]
    fn budget_is_never_exceeded_and_errors_propagate() {
        let out = minimize(sphere, &[1.0; 4], config(0, 0.5, true), 25).unwrap();
        assert!(out.evaluations <= 25 && out.evaluations > 0);
        assert_eq!(out.stop, StopReason::MaxEvaluations);
        assert!(minimize(sphere, &[], config(0, 0.5, true), 100).is_err());
        assert!(matches!(
            minimize(|_| f64::NAN, &[1.0], config(0, 0.5, true), 100),
            Err(CmaesError::NoFiniteFitness)
        ));
        let bad = IpopConfig {
            popsize_factor: 0.5,
            ..Default::default()
        };
        assert!(ipop(sphere, &[1.0], config(0, 0.5, true), &bad, 100).is_err());
    }
}

#[cfg(test)]
mod study_tests {
    use super::*;

    /// The study's setting: 2 680 parameters, λ = 3, elitism, σ0 = 0.1, maximisation, 200
    /// generations (20 iterations × 10). On a sphere whose optimum is at distance R = σ0 n
    /// (normalised step size σ n / R = 1, where a (1, 3)-ES progresses) the mean must improve
    /// and σ stay sane (no blow-up through the re-injected elite). With the optimum much
    /// closer, σ0 = 0.1 is far too large for n = 2 680, and CSA (c_σ ≈ 1e-3) cannot shrink it
    /// appreciably within 200 generations.
    #[test]
    fn study_setting_makes_progress_on_a_shifted_sphere() {
        let n = 2680;
        let shift = 0.1 * (n as f64).sqrt();
        let f = |x: &[f64]| -x.iter().map(|v| (v - shift).powi(2)).sum::<f64>();
        let config = CmaesConfig {
            popsize: Some(3),
            stop: crate::StopConfig {
                max_generations: Some(200),
                ..Default::default()
            },
            ..Default::default()
        };
        let mut es = Cmaes::new(&vec![0.0; n], config).unwrap();
        assert!(es.is_separable());
        let f0 = f(es.mean());
        let mut sigmas = Vec::new();
        while es.should_stop().is_none() {
            let candidates = es.ask();
            let fitness: Vec<f64> = candidates.iter().map(|x| f(x)).collect();
            es.tell(&candidates, &fitness).unwrap();
            sigmas.push(es.sigma());
        }
        let (_, best) = es.best().unwrap();
        let f_mean = f(es.mean());
        println!(
            "study setting: f(mean) {f0} -> {f_mean}, best sample {best}, sigma {:?}",
            (sigmas[0], sigmas[199])
        );
        assert_eq!(es.generation(), 200);
        assert!(f_mean > f0 && best > f0, "no progress");
        assert!(
            sigmas.iter().all(|s| (0.05..0.2).contains(s)),
            "sigma ran away"
        );
    }
}
