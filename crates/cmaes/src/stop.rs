//! Stopping criteria (Hansen's cmaes.m / pycma and the IPOP-CMA-ES paper).

use serde::{Deserialize, Serialize};

use crate::config::Direction;
use crate::strategy::{Cmaes, Covariance};

/// Why a run should stop. Checked in the order listed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// An update produced a non-finite mean, σ or covariance.
    NumericalBreakdown,
    /// The best-so-far reached `stop.target_fitness`.
    TargetFitness,
    /// `stop.max_evaluations` candidates were told (or a driver's budget is spent).
    MaxEvaluations,
    /// `stop.max_generations` generations were completed.
    MaxGenerations,
    /// The fitness range over the recent history and the latest generation is below
    /// `stop.tol_fun`.
    TolFun,
    /// The distribution is smaller than `stop.tol_x · σ0` in every coordinate.
    TolX,
    /// σ grew by more than `stop.tol_up_sigma` relative to σ0.
    TolUpSigma,
    /// The condition number of C exceeds `stop.max_condition`.
    ConditionNumber,
    /// A step along a principal axis no longer changes the mean.
    NoEffectAxis,
    /// A step along a coordinate no longer changes the mean.
    NoEffectCoord,
    /// The best-so-far has not improved by more than `stop.stagnation_tol` within the last
    /// `stop.stagnation_generations` generations.
    Stagnation,
}

impl StopReason {
    /// True for the criteria that mean "this run has converged or stalled" (a restart may
    /// help), false for budget and target criteria that end the whole optimisation.
    pub fn is_local(self) -> bool {
        !matches!(
            self,
            Self::TargetFitness | Self::MaxEvaluations | Self::NumericalBreakdown
        )
    }
}

/// The first criterion that holds for `es`.
pub(crate) fn check(es: &Cmaes) -> Option<StopReason> {
    let s = &es.config.stop;
    if es.breakdown {
        return Some(StopReason::NumericalBreakdown);
    }
    if let (Some(target), Some((_, best))) = (s.target_fitness, es.best()) {
        let reached = match es.config.direction {
            Direction::Minimize => best <= target,
            Direction::Maximize => best >= target,
        };
        if reached {
            return Some(StopReason::TargetFitness);
        }
    }
    if s.max_evaluations.is_some_and(|m| es.evaluations >= m) {
        return Some(StopReason::MaxEvaluations);
    }
    if s.max_generations.is_some_and(|m| es.generation >= m) {
        return Some(StopReason::MaxGenerations);
    }
    if es.best_history.len() >= es.params.history_len
        && let Some((low, high)) = es.last_range
    {
        let hist_max = es.best_history.iter().copied().fold(high, f64::max);
        let hist_min = es.best_history.iter().copied().fold(low, f64::min);
        if hist_max - hist_min < s.tol_fun {
            return Some(StopReason::TolFun);
        }
    }
    let std = es.cov.coordinate_std();
    let tol_x = s.tol_x * es.config.sigma0;
    if std
        .iter()
        .zip(es.pc.iter())
        .all(|(sd, pc)| es.sigma * sd.max(pc.abs()) < tol_x)
    {
        return Some(StopReason::TolX);
    }
    let axes = es.cov.axis_lengths();
    let (longest, shortest) = (axes.max(), axes.min());
    if es.sigma / es.config.sigma0 > s.tol_up_sigma * longest {
        return Some(StopReason::TolUpSigma);
    }
    if (longest / shortest).powi(2) > s.max_condition {
        return Some(StopReason::ConditionNumber);
    }
    if let Covariance::Full { b, d, .. } = &es.cov {
        let i = (es.generation % es.params.n as u64) as usize;
        let step = s.no_effect_axis * es.sigma * d[i];
        if es.generation > 0
            && es
                .mean
                .iter()
                .zip(b.column(i).iter())
                .all(|(m, bi)| m + step * bi == *m)
        {
            return Some(StopReason::NoEffectAxis);
        }
    }
    if es.generation > 0
        && es
            .mean
            .iter()
            .zip(std.iter())
            .any(|(m, sd)| m + s.no_effect_coord * es.sigma * sd == *m)
    {
        return Some(StopReason::NoEffectCoord);
    }
    if let (Some(window), Some((_, at))) = (s.stagnation_generations, es.progress)
        && es.generation - at >= window
    {
        return Some(StopReason::Stagnation);
    }
    None
}
