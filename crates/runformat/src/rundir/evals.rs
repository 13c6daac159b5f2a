//! `eval.jsonl`: the held-out evaluation of one variant and seed, two [`EvalRecord`]s (the
//! best controller so far and the CMA-ES mean) after every iteration (or loop), appended as
//! the run goes and read with the rules of `metrics.jsonl` (see `records.rs`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::records::{append_json_line, f64_or_null, read_jsonl, read_seed_jsonl, vec_f64_or_null};
use super::{EVAL_JSONL, RunDirError, write};

/// Which controller an evaluation ran.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalController {
    /// The best candidate found so far (by training return).
    Best,
    /// The mean of the CMA-ES search distribution.
    Mean,
}

/// One controller of one variant and seed, run on the held-out cloths and on the training
/// start state after an iteration: one line of `eval.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRecord {
    /// Variant id; must match the directory.
    pub variant: String,
    /// Seed; must match the directory.
    pub seed: u64,
    /// The iteration (or loop) just finished.
    pub iteration: u64,
    /// Generations run so far.
    pub generations: u64,
    /// Real env steps of training so far (the evaluation's own steps are not counted).
    pub env_steps: u64,
    /// The controller evaluated.
    pub controller: EvalController,
    /// Return on the training start state (the episode seed of training's first rollout).
    #[serde(deserialize_with = "f64_or_null")]
    pub train_start_return: f64,
    /// Final normalised performance on the training start state.
    #[serde(deserialize_with = "f64_or_null")]
    pub train_start_normalized_performance: f64,
    /// Return on each held-out cloth variation.
    #[serde(deserialize_with = "vec_f64_or_null")]
    pub heldout_returns: Vec<f64>,
    /// Final normalised performance on each held-out cloth variation.
    #[serde(deserialize_with = "vec_f64_or_null")]
    pub heldout_normalized_performances: Vec<f64>,
    /// Mean of `heldout_normalized_performances`.
    #[serde(deserialize_with = "f64_or_null")]
    pub heldout_normalized_performance: f64,
}

/// Appends one evaluation to `eval.jsonl` in `dir`.
pub fn append_eval(dir: &Path, record: &EvalRecord) -> Result<(), RunDirError> {
    append_json_line(&dir.join(EVAL_JSONL), record)?;
    super::tensorboard::append_evaluation(dir, record)
}

/// Parses one `eval.jsonl` of `variant` and `seed`.
pub fn read_evals(
    path: &Path,
    variant: &str,
    seed: u64,
    notes: &mut Vec<String>,
) -> Result<Vec<EvalRecord>, RunDirError> {
    let owner: fn(&EvalRecord) -> (&str, u64) = |r| (&r.variant, r.seed);
    read_seed_jsonl(path, (variant, seed), "evaluation", owner, notes)
}

/// Keeps the evaluations of the first `iterations` iterations in `dir`'s `eval.jsonl`
/// (those of a later iteration were written after the last saved state and are redone by
/// a resumed run); removes the file when none is kept.
pub fn truncate_evals(dir: &Path, iterations: usize) -> Result<(), RunDirError> {
    let path = dir.join(EVAL_JSONL);
    if !path.exists() {
        return Ok(());
    }
    let mut notes = Vec::new();
    let kept: Vec<EvalRecord> = read_jsonl(&path, &mut notes, |_: &EvalRecord| None)?
        .into_iter()
        .filter(|r| r.iteration < iterations as u64)
        .collect();
    if kept.is_empty() {
        std::fs::remove_file(&path).map_err(|e| RunDirError::io(&path, e))?;
        return super::tensorboard::rewrite(dir);
    }
    let mut text = String::new();
    for r in &kept {
        let line = serde_json::to_string(r).map_err(|e| RunDirError::Json {
            path: path.clone(),
            message: e.to_string(),
        })?;
        text.push_str(&line);
        text.push('\n');
    }
    write(&path, text.as_bytes())?;
    super::tensorboard::rewrite(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(iteration: u64, controller: EvalController) -> EvalRecord {
        EvalRecord {
            variant: "kp-only".into(),
            seed: 2,
            iteration,
            generations: 5 * (iteration + 1),
            env_steps: 1000 * (iteration + 1),
            controller,
            train_start_return: -3.0,
            train_start_normalized_performance: 0.7,
            heldout_returns: vec![-5.0, f64::NAN],
            heldout_normalized_performances: vec![0.4, 0.2],
            heldout_normalized_performance: 0.3,
        }
    }

    #[test]
    fn evals_round_trip_and_resume_drops_unsaved_iterations() {
        let dir = tempfile::tempdir().unwrap();
        for it in 0..3 {
            append_eval(dir.path(), &record(it, EvalController::Best)).unwrap();
            append_eval(dir.path(), &record(it, EvalController::Mean)).unwrap();
        }
        let path = dir.path().join(EVAL_JSONL);
        let mut notes = Vec::new();
        let all = read_evals(&path, "kp-only", 2, &mut notes).unwrap();
        assert_eq!(all.len(), 6);
        assert!(
            all[0].heldout_returns[1].is_nan(),
            "NaN is written as null, read as NaN"
        );
        assert_eq!(all[3].controller, EvalController::Mean);
        assert_eq!(all[3].iteration, 1);

        truncate_evals(dir.path(), 2).unwrap();
        let kept = read_evals(&path, "kp-only", 2, &mut notes).unwrap();
        assert_eq!(kept.len(), 4);
        assert!(kept.iter().all(|r| r.iteration < 2));
        let key = |r: &EvalRecord| (r.iteration, r.controller, r.env_steps);
        assert_eq!(
            kept.iter().map(key).collect::<Vec<_>>(),
            all[..4].iter().map(key).collect::<Vec<_>>()
        );

        let err = read_evals(&path, "kp-wm", 2, &mut notes).unwrap_err();
        assert!(err.to_string().contains("kp-only"), "{err}");

        truncate_evals(dir.path(), 0).unwrap();
        assert!(!path.exists());
    }
}
