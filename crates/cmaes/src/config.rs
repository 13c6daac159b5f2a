//! Configuration: every number the strategy uses that a user may want to change.

use serde::{Deserialize, Serialize};

/// Which covariance model the strategy adapts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CovarianceMode {
    /// Full n × n covariance (Hansen's tutorial). Memory O(n²), an O(n³) eigendecomposition
    /// every few generations; learns arbitrary correlations but needs O(n²) evaluations to do so.
    Full,
    /// Diagonal covariance: sep-CMA-ES (Ros & Hansen 2008, "A simple modification in CMA-ES
    /// achieving linear time and space complexity") with its learning rates multiplied by
    /// (n + 2) / 3. Memory and time O(n) per sample, no eigendecomposition.
    Separable,
    /// `Separable` when the dimension exceeds [`CmaesConfig::separable_above_dim`], else `Full`.
    #[default]
    Auto,
}

/// Whether larger or smaller fitness values are better. Stated explicitly, never guessed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Larger is better (default: the study maximises the controller's return).
    #[default]
    Maximize,
    /// Smaller is better (classic test functions).
    Minimize,
}

/// Stopping criteria, checked by [`crate::Cmaes::should_stop`]. Defaults follow Hansen's
/// reference implementations (cmaes.m / pycma) and the IPOP-CMA-ES paper
/// (Auger & Hansen 2005).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StopConfig {
    /// Stop after this many generations (default: none).
    pub max_generations: Option<u64>,
    /// Stop once this many candidates have been told (default: none).
    pub max_evaluations: Option<u64>,
    /// Stop once the best-so-far fitness reaches this value, in the configured direction
    /// (default: none).
    pub target_fitness: Option<f64>,
    /// TolFun: stop when the range of the best fitness over the last
    /// `10 + ceil(30 n / λ)` generations, together with all fitness values of the latest
    /// generation, is below this (default 1e-12).
    pub tol_fun: f64,
    /// TolX, relative to σ0: stop when σ · max(√C_ii, |p_c,i|) < `tol_x · σ0` for every
    /// coordinate (default 1e-12, as in the IPOP paper).
    pub tol_x: f64,
    /// TolUpSigma: stop when σ / σ0 > `tol_up_sigma` · √(largest eigenvalue of C), a sign
    /// of divergence or a far too small σ0 (default 1e20).
    pub tol_up_sigma: f64,
    /// Stop when the condition number of C exceeds this (default 1e14).
    pub max_condition: f64,
    /// NoEffectAxis: stop when adding `no_effect_axis · σ · d_i b_i` (a principal axis,
    /// cycled through one per generation) to the mean leaves it unchanged (default 0.1;
    /// full covariance only).
    pub no_effect_axis: f64,
    /// NoEffectCoord: stop when adding `no_effect_coord · σ · √C_ii` to a coordinate of the
    /// mean leaves it unchanged (default 0.2).
    pub no_effect_coord: f64,
    /// Stagnation: stop when the best-so-far fitness has not improved by more than
    /// `stagnation_tol` within the last `stagnation_generations` generations (default:
    /// none). TolFun cannot see a plateau whose generations also hold much worse
    /// candidates (a controller that never touches the cloth scores the same every
    /// generation, its neighbours that drag it score worse); this can, and a restart
    /// strategy restarts on it.
    pub stagnation_generations: Option<u64>,
    /// Improvement of the best-so-far, in fitness units, that counts as progress for
    /// `stagnation_generations` (default 0: any improvement).
    pub stagnation_tol: f64,
}

impl Default for StopConfig {
    fn default() -> Self {
        Self {
            max_generations: None,
            max_evaluations: None,
            target_fitness: None,
            tol_fun: 1e-12,
            tol_x: 1e-12,
            tol_up_sigma: 1e20,
            max_condition: 1e14,
            no_effect_axis: 0.1,
            no_effect_coord: 0.2,
            stagnation_generations: None,
            stagnation_tol: 0.0,
        }
    }
}

/// Everything that defines a CMA-ES run apart from the start point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CmaesConfig {
    /// Initial step size σ0, in the units of the parameters (default 0.1, the study's).
    pub sigma0: f64,
    /// Population size λ. `None` (default) = 4 + floor(3 ln n), Hansen's default;
    /// the study used 3. Must be at least 2.
    pub popsize: Option<usize>,
    /// Full, separable (diagonal) or automatic covariance model (default `Auto`).
    pub mode: CovarianceMode,
    /// `Auto` switches to the separable model for dimensions above this (default 1000).
    /// Measured by `examples/cmaes_bench.rs` (README): at n = 1 000 a full generation costs
    /// ~16 ms plus a 1.3 s eigendecomposition every ~8 generations (λ = 24), at n = 2 680
    /// ~100 ms plus 27 s every ~21 generations, against 0.4 ms and 1.3 ms separable. The
    /// study's controllers (2 312 and 2 680 parameters) therefore run separable; there a full
    /// matrix is 43–57 MB and its learning rate c1 ≈ 2/n² too small to learn anything within
    /// the study's few hundred evaluations.
    pub separable_above_dim: usize,
    /// Elitism (default true): from the second generation on, the last candidate of each
    /// generation is replaced by the best candidate found so far. It enters the update as an
    /// injected solution (Hansen 2011, "Injecting external solutions into CMA-ES"): its step
    /// y = (x − m)/σ is shortened to Mahalanobis length at most √n + 2n/(n + 2), so an
    /// old elite far from the current mean cannot blow up σ or the evolution paths.
    pub elitism: bool,
    /// Active covariance update (default true, as in pycma): the λ − μ worst candidates get
    /// negative recombination weights in the covariance update (Hansen's tutorial, eqs. 46–53;
    /// Jastrebski & Arnold 2006), scaled to sum to −min(α_μ⁻, α_μeff⁻, α_posdef⁻), and each
    /// such step y is rescaled by n / ‖C^{-1/2} y‖². The mean still moves by the μ best only,
    /// and injected candidates (see `elitism`) never get a negative weight. Applies to both
    /// covariance models: α_posdef⁻ keeps C, and every variance of the separable diagonal,
    /// positive. Off: the positive-weights-only update (w_i = 0 for i > μ). Configs and
    /// states saved before this field existed load with the default.
    pub active: bool,
    /// Whether larger or smaller fitness is better (default `Maximize`, the study's).
    pub direction: Direction,
    /// Flat-fitness escape (default true, as in Hansen's reference code): when the best
    /// fitness of a generation equals the ⌈0.7 λ⌉-th best (for λ = 3: all three equal, e.g.
    /// controllers that never touch the cloth), σ is multiplied by exp(0.2 + c_σ/d_σ) so the
    /// search can leave the plateau instead of drifting on index order.
    pub flat_fitness_escape: bool,
    /// Seed of the sampler (default 0). Generation g draws from a `ChaCha8Rng` seeded with
    /// `seed` on stream g, so sampling is a pure function of (seed, generation, state).
    pub seed: u64,
    /// Stopping criteria.
    pub stop: StopConfig,
}

impl CmaesConfig {
    /// This config with `direction` in place of its own.
    pub fn towards(self, direction: Direction) -> Self {
        Self { direction, ..self }
    }
}

impl Default for CmaesConfig {
    fn default() -> Self {
        Self {
            sigma0: 0.1,
            popsize: None,
            mode: CovarianceMode::Auto,
            separable_above_dim: 1000,
            elitism: true,
            active: true,
            direction: Direction::Maximize,
            flat_fitness_escape: true,
            seed: 0,
            stop: StopConfig::default(),
        }
    }
}

impl CmaesConfig {
    /// The population size λ of a run in `n` dimensions: `popsize` if set, else Hansen's
    /// default 4 + ⌊3 ln n⌋.
    pub fn popsize_for(&self, n: usize) -> usize {
        self.popsize
            .unwrap_or(4 + (3.0 * (n as f64).ln()).floor() as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_fill_missing_fields_and_unknown_fields_are_rejected() {
        let c: CmaesConfig = serde_json::from_str(r#"{"popsize": 3, "direction": "minimize"}"#)
            .expect("partial config parses");
        assert_eq!(c.popsize, Some(3));
        assert_eq!(c.direction, Direction::Minimize);
        assert_eq!(c.sigma0, 0.1);
        assert!(c.elitism);
        assert!(c.active, "configs written before the active update get it");
        assert!(serde_json::from_str::<CmaesConfig>(r#"{"sigma": 1.0}"#).is_err());
        assert!(serde_json::from_str::<StopConfig>(r#"{"tolfun": 1.0}"#).is_err());
    }
}
