//! The ask/tell strategy: sampling, ranking, and the CMA-ES updates of Hansen's tutorial
//! ("The CMA Evolution Strategy: A Tutorial", arXiv:1604.00772, Table 1 / Appendix A).
//!
//! The mean moves by the positive weights of the μ = ⌊λ/2⌋ best. With
//! [`CmaesConfig::active`] (the default, as in pycma) the covariance update also gets the
//! tutorial's negative weights for the λ − μ worst (eq. 53, their sum limited by
//! min(α_μ⁻, α_μeff⁻, α_posdef⁻)), each such step rescaled by n / ‖C^{-1/2} y‖² (eq. 46),
//! in the full and in the separable model alike. Constants follow the tutorial except
//! c_μ, which carries pycma's 1/4 (see `Params::new`).

use std::collections::{HashSet, VecDeque};
use std::path::Path;

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::config::{CmaesConfig, CovarianceMode, Direction};
use crate::error::CmaesError;
use crate::stop::StopReason;

/// Strategy parameters derived from (n, λ, covariance model, active update). Never stored:
/// recomputed from the config so a saved state cannot disagree with them.
#[derive(Debug, Clone)]
pub(crate) struct Params {
    pub(crate) n: usize,
    pub(crate) lambda: usize,
    pub(crate) mu: usize,
    /// Recombination weights of all λ ranks (tutorial eq. 53): μ positive ones summing to 1,
    /// then λ − μ non-positive ones (all zero without the active update).
    pub(crate) weights: Vec<f64>,
    /// Σ of the negative weights (0 without the active update).
    pub(crate) negative_sum: f64,
    pub(crate) mu_eff: f64,
    pub(crate) cs: f64,
    pub(crate) ds: f64,
    pub(crate) cc: f64,
    pub(crate) c1: f64,
    pub(crate) cmu: f64,
    pub(crate) chi_n: f64,
    /// Evaluations between two eigendecompositions (tutorial: λ / ((c1 + cμ) n 10)).
    pub(crate) eigen_gap_evals: f64,
    /// Largest Mahalanobis length an injected step keeps: √n + 2n/(n + 2).
    pub(crate) clip_norm: f64,
    /// Generations of best-fitness history that TolFun looks at: 10 + ⌈30 n / λ⌉.
    pub(crate) history_len: usize,
    pub(crate) separable: bool,
}

impl Params {
    fn new(n: usize, lambda: usize, separable: bool, active: bool) -> Self {
        let nf = n as f64;
        let mu = lambda / 2;
        // Tutorial eq. 49: w'_i = ln((λ + 1)/2) − ln i for all i = 1..λ.
        let raw: Vec<f64> = (1..=lambda)
            .map(|i| ((lambda as f64 + 1.0) / 2.0).ln() - (i as f64).ln())
            .collect();
        let positive_sum: f64 = raw[..mu].iter().sum();
        let positive: Vec<f64> = raw[..mu].iter().map(|w| w / positive_sum).collect();
        let mu_eff = 1.0 / positive.iter().map(|w| w * w).sum::<f64>();
        let cs = (mu_eff + 2.0) / (nf + mu_eff + 5.0);
        let ds = 1.0 + 2.0 * (((mu_eff - 1.0) / (nf + 1.0)).sqrt() - 1.0).max(0.0) + cs;
        let cc = (4.0 + mu_eff / nf) / (nf + 4.0 + 2.0 * mu_eff / nf);
        let alpha_cov = 2.0;
        let mut c1 = alpha_cov / ((nf + 1.3).powi(2) + mu_eff);
        // The 1/4 added to μ_eff − 2 + 1/μ_eff is pycma's (`rankmu_offset`); it makes rank-μ
        // learning slightly faster (2–3 % fewer evaluations on the 1e6-ellipsoid and on
        // Rosenbrock, 100 seeds) and keeps c_μ > 0 for μ_eff = 1.
        let mut cmu = (1.0 - c1).min(
            alpha_cov * (0.25 + mu_eff - 2.0 + 1.0 / mu_eff)
                / ((nf + 2.0).powi(2) + alpha_cov * mu_eff / 2.0),
        );
        if separable {
            // Ros & Hansen 2008: a diagonal model has n instead of n²/2 free parameters and
            // can learn (n + 2) / 3 times faster.
            let speedup = (nf + 2.0) / 3.0;
            c1 = (c1 * speedup).min(1.0);
            cmu = (cmu * speedup).min(1.0 - c1);
        }
        // Tutorial eq. 53: the negative weights sum to −min(α_μ⁻, α_μeff⁻, α_posdef⁻).
        let negative_raw = &raw[mu..];
        let negative_abs: f64 = negative_raw.iter().map(|w| -w).sum();
        let mut weights = positive;
        if active && cmu > 0.0 && negative_abs > 0.0 {
            let mu_eff_minus =
                negative_abs.powi(2) / negative_raw.iter().map(|w| w * w).sum::<f64>();
            let alpha_mu = 1.0 + c1 / cmu;
            let alpha_mu_eff = 1.0 + 2.0 * mu_eff_minus / (mu_eff + 2.0);
            let alpha_posdef = (1.0 - c1 - cmu) / (nf * cmu);
            // α_posdef⁻ is 0 (up to rounding) when c1 + c_μ reaches 1: then no negative weights.
            let target = alpha_mu.min(alpha_mu_eff).min(alpha_posdef).max(0.0);
            weights.extend(negative_raw.iter().map(|w| w * target / negative_abs));
        } else {
            weights.extend(negative_raw.iter().map(|_| 0.0));
        }
        let negative_sum: f64 = weights[mu..].iter().sum();
        Self {
            n,
            lambda,
            mu,
            weights,
            negative_sum,
            mu_eff,
            cs,
            ds,
            cc,
            c1,
            cmu,
            chi_n: nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf)),
            eigen_gap_evals: lambda as f64 / ((c1 + cmu) * nf * 10.0),
            clip_norm: nf.sqrt() + 2.0 * nf / (nf + 2.0),
            history_len: 10 + (30.0 * nf / lambda as f64).ceil() as usize,
            separable,
        }
    }

    /// μ, the number of selected candidates.
    pub(crate) fn mu(&self) -> usize {
        self.mu
    }
}

/// The covariance matrix and what sampling needs from it.
#[derive(Debug, Clone)]
pub(crate) enum Covariance {
    /// C = B D² Bᵀ; B and D are refreshed lazily, at most every `eigen_gap_evals` evaluations.
    Full {
        c: DMatrix<f64>,
        b: DMatrix<f64>,
        d: DVector<f64>,
        eigen_evaluations: u64,
    },
    /// C = diag(c).
    Diagonal { c: DVector<f64> },
}

impl Covariance {
    /// ‖C^{-1/2} y‖ with the current (possibly lagging) factorisation.
    fn mahalanobis_norm(&self, y: &DVector<f64>) -> f64 {
        match self {
            Self::Full { b, d, .. } => b.tr_mul(y).component_div(d).norm(),
            Self::Diagonal { c } => y.component_div(&c.map(f64::sqrt)).norm(),
        }
    }

    /// C^{-1/2} y.
    fn inv_sqrt_times(&self, y: &DVector<f64>) -> DVector<f64> {
        match self {
            Self::Full { b, d, .. } => b * b.tr_mul(y).component_div(d),
            Self::Diagonal { c } => y.component_div(&c.map(f64::sqrt)),
        }
    }

    /// Standard deviations √C_ii along the coordinates.
    pub(crate) fn coordinate_std(&self) -> DVector<f64> {
        match self {
            Self::Full { c, .. } => c.diagonal().map(f64::sqrt),
            Self::Diagonal { c } => c.map(f64::sqrt),
        }
    }

    /// Square roots of the eigenvalues of C (as of the last decomposition in full mode).
    pub(crate) fn axis_lengths(&self) -> DVector<f64> {
        match self {
            Self::Full { d, .. } => d.clone(),
            Self::Diagonal { c } => c.map(f64::sqrt),
        }
    }
}

/// An ask/tell CMA-ES. See the crate docs for the algorithm and its conventions.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(into = "CmaesState", try_from = "CmaesState")]
pub struct Cmaes {
    pub(crate) config: CmaesConfig,
    pub(crate) params: Params,
    pub(crate) mean: DVector<f64>,
    pub(crate) sigma: f64,
    pub(crate) ps: DVector<f64>,
    pub(crate) pc: DVector<f64>,
    pub(crate) cov: Covariance,
    pub(crate) generation: u64,
    pub(crate) evaluations: u64,
    /// Best finite candidate so far and its fitness, in the caller's sign.
    pub(crate) best: Option<(Vec<f64>, f64)>,
    /// Best cost (minimisation sign) of each of the latest generations, for TolFun.
    pub(crate) best_history: VecDeque<f64>,
    /// (min, max) cost of the finite fitness values of the latest generation.
    pub(crate) last_range: Option<(f64, f64)>,
    /// The best cost when it last improved by more than `stop.stagnation_tol`, and the
    /// number of generations completed then, for the stagnation criterion.
    pub(crate) progress: Option<(f64, u64)>,
    /// Set when an update produced a non-finite mean, σ or covariance.
    pub(crate) breakdown: bool,
    /// What `ask` returned for `generation` (not saved: it is a pure function of the state).
    asked: Option<(u64, Vec<Vec<f64>>)>,
}

impl Cmaes {
    /// Starts a run at mean `x0` with step size `config.sigma0` and C = I.
    ///
    /// Errors: empty or non-finite `x0`, σ0 ≤ 0 or not finite, λ < 2, negative or NaN
    /// tolerances.
    pub fn new(x0: &[f64], config: CmaesConfig) -> Result<Self, CmaesError> {
        Self::with_stds(x0, &vec![1.0; x0.len()], config)
    }

    /// Starts a run at mean `x0` with step size `config.sigma0` and C = diag(`stds`²), so
    /// coordinate i is first sampled with standard deviation σ0 · `stds[i]` (pycma's
    /// `CMA_stds`): for parameters whose natural scales differ. All ones is [`Cmaes::new`].
    ///
    /// Errors: those of [`Cmaes::new`], and `stds` of another length than `x0` or with a
    /// value that is not positive and finite.
    pub fn with_stds(x0: &[f64], stds: &[f64], config: CmaesConfig) -> Result<Self, CmaesError> {
        if x0.is_empty() {
            return Err(CmaesError::EmptyStart);
        }
        if let Some((index, &value)) = x0.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(CmaesError::NonFiniteStart { index, value });
        }
        if stds.len() != x0.len() {
            return Err(CmaesError::InvalidConfig(format!(
                "{} initial standard deviations for {} coordinates",
                stds.len(),
                x0.len()
            )));
        }
        if let Some((i, s)) = stds
            .iter()
            .enumerate()
            .find(|(_, s)| !(s.is_finite() && **s > 0.0))
        {
            return Err(CmaesError::InvalidConfig(format!(
                "initial standard deviation {i} = {s} must be positive and finite"
            )));
        }
        let params = validated_params(&config, x0.len())?;
        let d = DVector::from_column_slice(stds);
        let cov = if params.separable {
            Covariance::Diagonal {
                c: d.component_mul(&d),
            }
        } else {
            Covariance::Full {
                c: DMatrix::from_diagonal(&d.component_mul(&d)),
                b: DMatrix::identity(x0.len(), x0.len()),
                d,
                eigen_evaluations: 0,
            }
        };
        let n = x0.len();
        Ok(Self {
            sigma: config.sigma0,
            config,
            params,
            mean: DVector::from_column_slice(x0),
            ps: DVector::zeros(n),
            pc: DVector::zeros(n),
            cov,
            generation: 0,
            evaluations: 0,
            best: None,
            best_history: VecDeque::new(),
            last_range: None,
            progress: None,
            breakdown: false,
            asked: None,
        })
    }

    /// The λ candidates of the current generation. Calling it again before `tell` returns the
    /// same candidates. With elitism, from generation 1 on the last candidate is the best
    /// candidate so far.
    pub fn ask(&mut self) -> Vec<Vec<f64>> {
        if let Some((generation, candidates)) = &self.asked
            && *generation == self.generation
        {
            return candidates.clone();
        }
        let mut candidates = self.sample();
        if let (Some(slot), Some((x, _))) = (self.elite_slot(), &self.best) {
            candidates[slot] = x.clone();
        }
        self.asked = Some((self.generation, candidates.clone()));
        candidates
    }

    /// Which candidate index carries the elite this generation, if any.
    fn elite_slot(&self) -> Option<usize> {
        (self.config.elitism && self.generation > 0 && self.best.is_some())
            .then_some(self.params.lambda - 1)
    }

    /// λ samples m + σ B D z, z ~ N(0, I), from the generation's own random stream.
    fn sample(&self) -> Vec<Vec<f64>> {
        let (n, lambda) = (self.params.n, self.params.lambda);
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed);
        rng.set_stream(self.generation);
        let mut z = DMatrix::<f64>::zeros(n, lambda);
        for value in z.iter_mut() {
            *value = StandardNormal.sample(&mut rng);
        }
        let y = match &self.cov {
            Covariance::Full { b, d, .. } => {
                for mut column in z.column_iter_mut() {
                    column.component_mul_assign(d);
                }
                b * z
            }
            Covariance::Diagonal { c } => {
                let std = c.map(f64::sqrt);
                for mut column in z.column_iter_mut() {
                    column.component_mul_assign(&std);
                }
                z
            }
        };
        y.column_iter()
            .map(|yk| {
                yk.iter()
                    .zip(self.mean.iter())
                    .map(|(y, m)| m + self.sigma * y)
                    .collect()
            })
            .collect()
    }

    /// Fitness in minimisation sign; non-finite values become +∞ (the worst rank).
    fn cost(&self, fitness: f64) -> f64 {
        if !fitness.is_finite() {
            return f64::INFINITY;
        }
        match self.config.direction {
            Direction::Minimize => fitness,
            Direction::Maximize => -fitness,
        }
    }

    /// Updates the distribution from the evaluated generation.
    ///
    /// `candidates` must be λ vectors of dimension n with finite coordinates, normally the
    /// ones `ask` returned (in any order); `fitness[i]` belongs to `candidates[i]`.
    /// Candidates that are not what `ask` sampled (the elite, or anything the caller changed
    /// or supplied) are treated as injected solutions and their steps are clipped (see
    /// [`CmaesConfig::elitism`]).
    ///
    /// Non-finite fitness (NaN, ±∞) marks a candidate infeasible: it ranks below every finite
    /// value (ties broken by index) and never becomes the best. No error, so one failed
    /// rollout does not end a run; if every value is non-finite, selection is by index.
    pub fn tell(&mut self, candidates: &[Vec<f64>], fitness: &[f64]) -> Result<(), CmaesError> {
        let (n, lambda) = (self.params.n, self.params.lambda);
        if candidates.len() != lambda {
            return Err(CmaesError::CandidateCount {
                expected: lambda,
                got: candidates.len(),
            });
        }
        if fitness.len() != candidates.len() {
            return Err(CmaesError::FitnessCount {
                candidates: candidates.len(),
                fitness: fitness.len(),
            });
        }
        for (index, x) in candidates.iter().enumerate() {
            if x.len() != n {
                return Err(CmaesError::CandidateDimension {
                    index,
                    expected: n,
                    got: x.len(),
                });
            }
            if x.iter().any(|v| !v.is_finite()) {
                return Err(CmaesError::NonFiniteCandidate { index });
            }
        }
        // A candidate counts as sampled if it is bit for bit one of this generation's own
        // samples (in any position); everything else is an injected solution.
        let asked = self.ask();
        let elite_slot = self.elite_slot();
        let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<u64>>();
        let sampled: HashSet<Vec<u64>> = asked
            .iter()
            .enumerate()
            .filter(|(i, _)| Some(*i) != elite_slot)
            .map(|(_, x)| bits(x))
            .collect();
        let injected: Vec<bool> = candidates
            .iter()
            .map(|x| !sampled.contains(&bits(x)))
            .collect();

        let costs: Vec<f64> = fitness.iter().map(|&f| self.cost(f)).collect();
        let mut order: Vec<usize> = (0..lambda).collect();
        // No NaN among the costs, so partial_cmp is total; unlike total_cmp it ties 0 and −0.
        order.sort_by(|&a, &b| {
            let by_cost = costs[a].partial_cmp(&costs[b]);
            by_cost.unwrap_or(std::cmp::Ordering::Equal).then(a.cmp(&b))
        });
        self.record_fitness(candidates, fitness, &costs, order[0]);

        // Steps y_i = (x_i − m)/σ of all λ candidates in rank order, injected ones clipped.
        let p = &self.params;
        let mu = p.mu();
        let mut y_all = DMatrix::<f64>::zeros(n, lambda);
        for (k, &i) in order.iter().enumerate() {
            let mut y = (DVector::from_column_slice(&candidates[i]) - &self.mean) / self.sigma;
            if injected[i] {
                let norm = self.cov.mahalanobis_norm(&y);
                if norm > p.clip_norm {
                    y *= p.clip_norm / norm;
                }
            }
            y_all.set_column(k, &y);
        }
        let y_sel = y_all.columns(0, mu);
        let w = DVector::from_column_slice(&p.weights[..mu]);
        let y_w = y_sel * &w;

        // Covariance weights w°_i (tutorial eq. 46): the positive ones as they are; a negative
        // one times n / ‖C^{-1/2} y_i‖², so that no direction can shrink by more than the
        // weight allows. Injected candidates get no negative weight (as in pycma).
        let cov_weights: Vec<f64> = (0..lambda)
            .map(|k| {
                let wk = p.weights[k];
                if wk >= 0.0 {
                    wk
                } else if injected[order[k]] {
                    0.0
                } else {
                    let norm = self.cov.mahalanobis_norm(&y_all.column(k).into_owned());
                    wk * n as f64 / (norm + 1e-9).powi(2)
                }
            })
            .collect();
        let active_ranks = if p.negative_sum < 0.0 { lambda } else { mu };

        // Mean, evolution paths (tutorial eqs. 41–45).
        self.mean += self.sigma * &y_w;
        let ps_gain = (p.cs * (2.0 - p.cs) * p.mu_eff).sqrt();
        self.ps = (1.0 - p.cs) * &self.ps + ps_gain * self.cov.inv_sqrt_times(&y_w);
        let ps_norm = self.ps.norm();
        let bias = (1.0 - (1.0 - p.cs).powf(2.0 * (self.generation as f64 + 1.0))).sqrt();
        let h_sigma = ps_norm / bias / p.chi_n < 1.4 + 2.0 / (n as f64 + 1.0);
        let pc_gain = if h_sigma {
            (p.cc * (2.0 - p.cc) * p.mu_eff).sqrt()
        } else {
            0.0
        };
        self.pc = (1.0 - p.cc) * &self.pc + pc_gain * &y_w;

        // Covariance: rank-one + rank-μ (eq. 47, with Σ w_j = 1 + Σ w⁻), with the h_σ
        // correction δ(h_σ).
        let delta_h = if h_sigma { 0.0 } else { p.cc * (2.0 - p.cc) };
        let decay = 1.0 - p.c1 - p.cmu * (1.0 + p.negative_sum) + p.c1 * delta_h;
        let (c1, cmu) = (p.c1, p.cmu);
        let y_cov = y_all.columns(0, active_ranks);
        match &mut self.cov {
            Covariance::Full { c, .. } => {
                c.ger(c1, &self.pc, &self.pc, decay);
                let mut weighted = y_cov.into_owned();
                for (mut col, wk) in weighted.column_iter_mut().zip(cov_weights.iter()) {
                    col *= *wk;
                }
                c.gemm(cmu, &weighted, &y_cov.transpose(), 1.0);
            }
            Covariance::Diagonal { c } => {
                for i in 0..n {
                    let rank_mu: f64 = (0..active_ranks)
                        .map(|k| cov_weights[k] * y_cov[(i, k)].powi(2))
                        .sum();
                    c[i] = decay * c[i] + c1 * self.pc[i] * self.pc[i] + cmu * rank_mu;
                }
            }
        }

        // Step size (CSA, eq. 44), plus the flat-fitness escape.
        self.sigma *= ((p.cs / p.ds) * (ps_norm / p.chi_n - 1.0)).exp();
        let quantile = ((0.7 * lambda as f64).ceil() as usize).clamp(1, lambda) - 1;
        let flat = costs[order[0]].is_finite() && costs[order[0]] == costs[order[quantile]];
        if flat && self.config.flat_fitness_escape {
            self.sigma *= (0.2 + p.cs / p.ds).exp();
        }

        self.generation += 1;
        self.evaluations += lambda as u64;
        self.update_eigen_if_due();
        self.breakdown |= !self.sigma.is_finite()
            || self.sigma <= 0.0
            || self.mean.iter().any(|v| !v.is_finite())
            || self.cov.coordinate_std().iter().any(|v| !v.is_finite());
        Ok(())
    }

    /// Best-so-far, per-generation history and fitness range bookkeeping.
    fn record_fitness(
        &mut self,
        candidates: &[Vec<f64>],
        fitness: &[f64],
        costs: &[f64],
        top: usize,
    ) {
        if !costs[top].is_finite() {
            self.last_range = None;
            return;
        }
        let improves = match &self.best {
            None => true,
            Some((_, f)) => costs[top] < self.cost(*f),
        };
        if improves {
            self.best = Some((candidates[top].clone(), fitness[top]));
        }
        let tol = self.config.stop.stagnation_tol;
        if self
            .progress
            .is_none_or(|(cost, _)| costs[top] < cost - tol)
        {
            self.progress = Some((costs[top], self.generation + 1));
        }
        let finite = costs.iter().copied().filter(|c| c.is_finite());
        let max = finite.fold(f64::NEG_INFINITY, f64::max);
        self.last_range = Some((costs[top], max));
        self.best_history.push_back(costs[top]);
        while self.best_history.len() > self.params.history_len {
            self.best_history.pop_front();
        }
    }

    /// Re-factorises C = B D² Bᵀ once enough evaluations have passed since the last time.
    fn update_eigen_if_due(&mut self) {
        let gap = self.params.eigen_gap_evals;
        let Covariance::Full {
            c,
            b,
            d,
            eigen_evaluations,
        } = &mut self.cov
        else {
            return;
        };
        if ((self.evaluations - *eigen_evaluations) as f64) <= gap {
            return;
        }
        *eigen_evaluations = self.evaluations;
        let n = c.nrows();
        for j in 0..n {
            for i in (j + 1)..n {
                let v = 0.5 * (c[(i, j)] + c[(j, i)]);
                c[(i, j)] = v;
                c[(j, i)] = v;
            }
        }
        if c.iter().any(|v| !v.is_finite()) {
            self.breakdown = true;
            return;
        }
        let Some(eigen) = SymmetricEigen::try_new(c.clone(), f64::EPSILON, 0) else {
            self.breakdown = true;
            return;
        };
        let largest = eigen.eigenvalues.max();
        // Non-positive eigenvalues (rounding) are floored; the condition-number criterion
        // then reports the degeneracy.
        let floor = largest * f64::EPSILON * f64::EPSILON;
        *d = eigen.eigenvalues.map(|v| v.max(floor).sqrt());
        *b = eigen.eigenvectors;
    }

    /// The first stopping criterion that holds, if any (see [`StopReason`]).
    pub fn should_stop(&self) -> Option<StopReason> {
        crate::stop::check(self)
    }

    /// Best candidate told so far and its fitness (caller's sign); `None` before the first
    /// `tell` with a finite fitness.
    pub fn best(&self) -> Option<(&[f64], f64)> {
        self.best.as_ref().map(|(x, f)| (x.as_slice(), *f))
    }

    /// Mean of the search distribution (the current estimate of the optimum).
    pub fn mean(&self) -> &[f64] {
        self.mean.as_slice()
    }

    /// Current overall step size σ.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// Number of completed `tell`s.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Number of candidates told so far (λ per generation).
    pub fn evaluations(&self) -> u64 {
        self.evaluations
    }

    /// Population size λ.
    pub fn popsize(&self) -> usize {
        self.params.lambda
    }

    /// Dimension n.
    pub fn dim(&self) -> usize {
        self.params.n
    }

    /// Whether the diagonal (sep-CMA-ES) model is in use.
    pub fn is_separable(&self) -> bool {
        self.params.separable
    }

    /// The configuration the run was started with.
    pub fn config(&self) -> &CmaesConfig {
        &self.config
    }

    /// Standard deviation σ √C_ii of the search distribution along each coordinate.
    pub fn coordinate_std(&self) -> Vec<f64> {
        self.cov
            .coordinate_std()
            .iter()
            .map(|s| s * self.sigma)
            .collect()
    }

    /// A serialisable snapshot of the whole run.
    pub fn state(&self) -> CmaesState {
        CmaesState::from(self.clone())
    }

    /// Rebuilds a run from a snapshot; its future trajectory equals the original's.
    pub fn from_state(state: CmaesState) -> Result<Self, CmaesError> {
        Self::try_from(state)
    }

    /// The state as JSON (f64 values round-trip exactly).
    pub fn to_json(&self) -> Result<String, CmaesError> {
        Ok(serde_json::to_string(self)?)
    }

    /// Parses a state written by [`Cmaes::to_json`].
    pub fn from_json(json: &str) -> Result<Self, CmaesError> {
        Ok(serde_json::from_str(json)?)
    }

    /// Writes the state as JSON to `path` (via a temporary file and a rename, so a crash
    /// never leaves a half-written state).
    pub fn save(&self, path: &Path) -> Result<(), CmaesError> {
        atomicio::write(path, self.to_json()?).map_err(|source| CmaesError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads a state written by [`Cmaes::save`].
    pub fn load(path: &Path) -> Result<Self, CmaesError> {
        let json = std::fs::read_to_string(path).map_err(|source| CmaesError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&json)
    }
}

/// Checks the config and derives the strategy parameters for dimension `n`.
fn validated_params(config: &CmaesConfig, n: usize) -> Result<Params, CmaesError> {
    let bad = |msg: String| Err(CmaesError::InvalidConfig(msg));
    if !(config.sigma0.is_finite() && config.sigma0 > 0.0) {
        return bad(format!(
            "sigma0 = {} must be positive and finite",
            config.sigma0
        ));
    }
    let lambda = config.popsize_for(n);
    if lambda < 2 {
        return bad(format!("popsize = {lambda} must be at least 2"));
    }
    let s = &config.stop;
    for (name, v) in [
        ("stop.tol_fun", s.tol_fun),
        ("stop.tol_x", s.tol_x),
        ("stop.tol_up_sigma", s.tol_up_sigma),
        ("stop.max_condition", s.max_condition),
        ("stop.no_effect_axis", s.no_effect_axis),
        ("stop.no_effect_coord", s.no_effect_coord),
        ("stop.stagnation_tol", s.stagnation_tol),
    ] {
        if v.is_nan() || v < 0.0 {
            return bad(format!("{name} = {v} must be a non-negative number"));
        }
    }
    if s.target_fitness.is_some_and(f64::is_nan) {
        return bad("stop.target_fitness is NaN".into());
    }
    if s.stagnation_generations == Some(0) {
        return bad("stop.stagnation_generations = 0 must be at least 1 (or left out)".into());
    }
    let separable = match config.mode {
        CovarianceMode::Full => false,
        CovarianceMode::Separable => true,
        CovarianceMode::Auto => n > config.separable_above_dim,
    };
    Ok(Params::new(n, lambda, separable, config.active))
}

/// The saved form of a run: plain vectors (matrices column-major), enough to continue it
/// exactly. Strategy constants are not saved; they are recomputed from `config`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CmaesState {
    /// Format version of this struct (currently 1).
    pub version: u32,
    /// The run's configuration.
    pub config: CmaesConfig,
    /// Distribution mean.
    pub mean: Vec<f64>,
    /// Step size σ.
    pub sigma: f64,
    /// Conjugate evolution path p_σ.
    pub ps: Vec<f64>,
    /// Evolution path p_c.
    pub pc: Vec<f64>,
    /// Covariance and its factorisation.
    pub covariance: CovarianceState,
    /// Completed generations.
    pub generation: u64,
    /// Candidates told.
    pub evaluations: u64,
    /// Best candidate so far.
    pub best_x: Option<Vec<f64>>,
    /// Its fitness (caller's sign).
    pub best_fitness: Option<f64>,
    /// Best cost (minimisation sign) of the latest generations, oldest first.
    pub best_history: Vec<f64>,
    /// (min, max) cost of the latest generation.
    pub last_range: Option<(f64, f64)>,
    /// Best cost at the last improvement beyond `stop.stagnation_tol`, and the generations
    /// completed then (states saved before the stagnation criterion existed load without
    /// it, and restart the count).
    #[serde(default)]
    pub progress: Option<(f64, u64)>,
    /// Whether the run broke down numerically.
    pub breakdown: bool,
}

/// Saved covariance: full matrix with its eigen-factorisation, or the diagonal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum CovarianceState {
    /// Full model, all matrices n × n column-major.
    Full {
        /// C.
        c: Vec<f64>,
        /// Eigenvectors B (columns).
        b: Vec<f64>,
        /// √eigenvalues D.
        d: Vec<f64>,
        /// Evaluation count at the last decomposition.
        eigen_evaluations: u64,
    },
    /// Diagonal model: C_ii.
    Diagonal {
        /// C_ii.
        c: Vec<f64>,
    },
}

const STATE_VERSION: u32 = 1;

impl From<Cmaes> for CmaesState {
    fn from(s: Cmaes) -> Self {
        let covariance = match s.cov {
            Covariance::Full {
                c,
                b,
                d,
                eigen_evaluations,
            } => CovarianceState::Full {
                c: c.as_slice().to_vec(),
                b: b.as_slice().to_vec(),
                d: d.as_slice().to_vec(),
                eigen_evaluations,
            },
            Covariance::Diagonal { c } => CovarianceState::Diagonal {
                c: c.as_slice().to_vec(),
            },
        };
        let (best_x, best_fitness) = s.best.map_or((None, None), |(x, f)| (Some(x), Some(f)));
        Self {
            version: STATE_VERSION,
            config: s.config,
            mean: s.mean.as_slice().to_vec(),
            sigma: s.sigma,
            ps: s.ps.as_slice().to_vec(),
            pc: s.pc.as_slice().to_vec(),
            covariance,
            generation: s.generation,
            evaluations: s.evaluations,
            best_x,
            best_fitness,
            best_history: s.best_history.into(),
            last_range: s.last_range,
            progress: s.progress,
            breakdown: s.breakdown,
        }
    }
}

impl TryFrom<CmaesState> for Cmaes {
    type Error = CmaesError;

    fn try_from(s: CmaesState) -> Result<Self, CmaesError> {
        let bad = |msg: &str| Err(CmaesError::InvalidState(msg.to_string()));
        if s.version != STATE_VERSION {
            return bad("unsupported state version");
        }
        let n = s.mean.len();
        if n == 0 {
            return bad("empty mean");
        }
        let params = validated_params(&s.config, n)?;
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if s.ps.len() != n || s.pc.len() != n {
            return bad("evolution path length differs from the mean's");
        }
        if !(finite(&s.mean) && finite(&s.ps) && finite(&s.pc) && s.sigma.is_finite()) {
            return bad("non-finite mean, sigma or evolution path");
        }
        if s.sigma <= 0.0 {
            return bad("sigma must be positive");
        }
        let cov = match s.covariance {
            CovarianceState::Full {
                c,
                b,
                d,
                eigen_evaluations,
            } => {
                if params.separable {
                    return bad("full covariance saved but the config selects separable");
                }
                if c.len() != n * n || b.len() != n * n || d.len() != n {
                    return bad("covariance dimensions differ from the mean's");
                }
                if !(finite(&c) && finite(&b) && finite(&d)) || d.iter().any(|&v| v <= 0.0) {
                    return bad("non-finite covariance or non-positive axis length");
                }
                Covariance::Full {
                    c: DMatrix::from_vec(n, n, c),
                    b: DMatrix::from_vec(n, n, b),
                    d: DVector::from_vec(d),
                    eigen_evaluations,
                }
            }
            CovarianceState::Diagonal { c } => {
                if !params.separable {
                    return bad("diagonal covariance saved but the config selects full");
                }
                if c.len() != n {
                    return bad("covariance dimensions differ from the mean's");
                }
                if !finite(&c) || c.iter().any(|&v| v <= 0.0) {
                    return bad("non-finite or non-positive variance");
                }
                Covariance::Diagonal {
                    c: DVector::from_vec(c),
                }
            }
        };
        let best = match (s.best_x, s.best_fitness) {
            (Some(x), Some(f)) if x.len() == n && finite(&x) && f.is_finite() => Some((x, f)),
            (None, None) => None,
            _ => return bad("inconsistent best candidate"),
        };
        if !finite(&s.best_history) {
            return bad("non-finite fitness history");
        }
        if s.progress
            .is_some_and(|(cost, at)| !cost.is_finite() || at > s.generation)
        {
            return bad("non-finite or future stagnation record");
        }
        Ok(Self {
            config: s.config,
            params,
            mean: DVector::from_vec(s.mean),
            sigma: s.sigma,
            ps: DVector::from_vec(s.ps),
            pc: DVector::from_vec(s.pc),
            cov,
            generation: s.generation,
            evaluations: s.evaluations,
            best,
            best_history: s.best_history.into(),
            last_range: s.last_range,
            progress: s.progress,
            breakdown: s.breakdown,
            asked: None,
        })
    }
}

#[cfg(test)]
mod tests;
