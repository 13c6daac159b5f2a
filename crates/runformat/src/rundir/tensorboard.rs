//! `RUN/VARIANT/seed-K/events.out.tfevents.clothwm`: the seed's curves for TensorBoard
//! (`tensorboard --logdir RUN`), against real env steps, appended as the run goes beside
//! `metrics.jsonl` and `eval.jsonl`, and rewritten from them when a resumed run cuts those
//! back. V's and M's losses per epoch go to the same kind of file in each model's directory
//! ([`append_epoch`]), so TensorBoard lists every model of a run beside its seed.
//!
//! Tags: `train/best_return`, `train/mean_return`, `train/best_so_far_return`,
//! `train/best_normalized`, `train/best_so_far_normalized` and `train/restarts` for each
//! generation; `heldout/best_normalized`, `heldout/mean_normalized`,
//! `train_start/best_normalized` and `train_start/mean_normalized` for each evaluation of
//! the best controller and the CMA-ES mean; `NAME/train_loss`, `NAME/test_loss` and
//! `NAME/learning_rate` per epoch of a model (`NAME` is `vae` or `mdrnn`).

use std::path::Path;

use tfevents::{Event, EventWriter, What};

use super::evals::{EvalController, EvalRecord};
use super::records::{GenerationRecord, read_jsonl};
use super::{EVAL_JSONL, METRICS_JSONL, RunDirError, write};

/// The event file of a seed's or a model's directory.
pub fn events_path(dir: &Path) -> std::path::PathBuf {
    tfevents::event_file(dir)
}

/// A generation's scalars.
fn generation_scalars(r: &GenerationRecord) -> Vec<(String, f32)> {
    [
        ("train/best_return", r.best_return),
        ("train/mean_return", r.mean_return),
        ("train/best_so_far_return", r.best_so_far_return),
        ("train/best_normalized", r.best_normalized_performance),
        (
            "train/best_so_far_normalized",
            r.best_so_far_normalized_performance,
        ),
        ("train/restarts", r.restarts as f64),
    ]
    .into_iter()
    .map(|(tag, v)| (tag.to_string(), v as f32))
    .collect()
}

/// An evaluation's scalars.
fn eval_scalars(r: &EvalRecord) -> Vec<(String, f32)> {
    let who = match r.controller {
        EvalController::Best => "best",
        EvalController::Mean => "mean",
    };
    vec![
        (
            format!("heldout/{who}_normalized"),
            r.heldout_normalized_performance as f32,
        ),
        (
            format!("train_start/{who}_normalized"),
            r.train_start_normalized_performance as f32,
        ),
    ]
}

fn scalars_event(step: u64, wall_time: f64, values: Vec<(String, f32)>) -> Event {
    Event {
        wall_time,
        step: i64::try_from(step).unwrap_or(i64::MAX),
        what: What::Scalars(values),
    }
}

fn append_event(dir: &Path, event: &Event) -> Result<(), RunDirError> {
    let path = events_path(dir);
    EventWriter::append(&path)
        .and_then(|mut w| w.write(event))
        .map_err(|e| RunDirError::io(&path, e))
}

/// Appends a generation's scalars at its real env steps.
pub(super) fn append_generation(dir: &Path, r: &GenerationRecord) -> Result<(), RunDirError> {
    append_event(
        dir,
        &scalars_event(r.env_steps, tfevents::now(), generation_scalars(r)),
    )
}

/// Appends an evaluation's scalars at the real env steps of training it followed.
pub(super) fn append_evaluation(dir: &Path, r: &EvalRecord) -> Result<(), RunDirError> {
    append_event(
        dir,
        &scalars_event(r.env_steps, tfevents::now(), eval_scalars(r)),
    )
}

/// One epoch of a model's training, as [`append_epoch`] records it.
#[derive(Clone, Copy, Debug)]
pub struct EpochScalars {
    /// Epoch just finished, from 1 (the event's step).
    pub epoch: usize,
    /// Mean training loss of the epoch.
    pub train_loss: f64,
    /// Held-out loss after the epoch.
    pub test_loss: f64,
    /// Learning rate of the epoch.
    pub learning_rate: f64,
}

/// Appends one epoch of the model `name` (`vae`, `mdrnn`) to the event file of its
/// directory `dir`.
pub fn append_epoch(dir: &Path, name: &str, e: &EpochScalars) -> Result<(), RunDirError> {
    let values = vec![
        (format!("{name}/train_loss"), e.train_loss as f32),
        (format!("{name}/test_loss"), e.test_loss as f32),
        (format!("{name}/learning_rate"), e.learning_rate as f32),
    ];
    append_event(dir, &scalars_event(e.epoch as u64, tfevents::now(), values))
}

/// Writes the event file of a seed's directory afresh from its `metrics.jsonl` and
/// `eval.jsonl` (after a resumed run cut them back), or removes it when both are gone.
/// Events keep their spacing in time: each generation is stamped `wall_s` after the run's
/// start, which is put at now minus the last generation's `wall_s`.
pub(super) fn rewrite(dir: &Path) -> Result<(), RunDirError> {
    fn lines<T: for<'de> serde::Deserialize<'de>>(path: &Path) -> Result<Vec<T>, RunDirError> {
        if !path.exists() {
            return Ok(Vec::new());
        }
        read_jsonl(path, &mut Vec::new(), |_: &T| None)
    }
    let records: Vec<GenerationRecord> = lines(&dir.join(METRICS_JSONL))?;
    let evals: Vec<EvalRecord> = lines(&dir.join(EVAL_JSONL))?;
    let path = events_path(dir);
    if records.is_empty() && evals.is_empty() {
        return match std::fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(RunDirError::io(&path, e)),
            _ => Ok(()),
        };
    }
    let now = tfevents::now();
    let start = now - records.last().map_or(0.0, |r| r.wall_s);
    let mut bytes = tfevents::record(&tfevents::encode(&Event {
        wall_time: start,
        step: 0,
        what: What::FileVersion(tfevents::FILE_VERSION.into()),
    }));
    for r in &records {
        let event = scalars_event(r.env_steps, start + r.wall_s, generation_scalars(r));
        bytes.extend(tfevents::record(&tfevents::encode(&event)));
    }
    for r in &evals {
        let event = scalars_event(r.env_steps, now, eval_scalars(r));
        bytes.extend(tfevents::record(&tfevents::encode(&event)));
    }
    write(&path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::super::{append_eval, append_record, truncate_evals, truncate_records};
    use super::*;

    fn generation(g: u64) -> GenerationRecord {
        GenerationRecord {
            variant: "kp-only".into(),
            seed: 0,
            iteration: g / 2,
            generation: g,
            candidate_returns: vec![-3.0, -2.0],
            mean_return: -2.5,
            ci95_low: -3.0,
            ci95_high: -2.0,
            best_return: -2.0 + g as f64,
            best_so_far_return: -2.0 + g as f64,
            best_normalized_performance: 0.1 * g as f64,
            best_so_far_normalized_performance: 0.1 * g as f64,
            env_steps: 100 * (g + 1),
            wall_s: g as f64,
            param_count: 632,
            non_finite_positions: 0,
            restarts: 0,
            model_steps: 0,
            dream_return: None,
        }
    }

    fn evaluation(iteration: u64, controller: EvalController) -> EvalRecord {
        EvalRecord {
            variant: "kp-only".into(),
            seed: 0,
            iteration,
            generations: 2 * (iteration + 1),
            env_steps: 200 * (iteration + 1),
            controller,
            train_start_return: -1.0,
            train_start_normalized_performance: 0.5,
            heldout_returns: vec![-2.0, -3.0],
            heldout_normalized_performances: vec![0.25, 0.75],
            heldout_normalized_performance: 0.5 + iteration as f64,
        }
    }

    #[test]
    fn the_seeds_curves_are_in_its_event_file_and_a_resume_cuts_them_back() {
        let dir = tempfile::tempdir().unwrap();
        for g in 0..4 {
            append_record(dir.path(), &generation(g)).unwrap();
            if g % 2 == 1 {
                append_eval(dir.path(), &evaluation(g / 2, EvalController::Best)).unwrap();
            }
        }
        let events = tfevents::read(&events_path(dir.path())).unwrap();
        assert_eq!(
            tfevents::scalars_of(&events, "train/best_so_far_normalized"),
            vec![(100, 0.0), (200, 0.1), (300, 0.2), (400, 0.3)]
        );
        assert_eq!(
            tfevents::scalars_of(&events, "heldout/best_normalized"),
            vec![(200, 0.5), (400, 1.5)]
        );
        // A resume from generation 2 (iteration 1) keeps what metrics.jsonl and eval.jsonl keep.
        truncate_records(dir.path(), 2).unwrap();
        truncate_evals(dir.path(), 1).unwrap();
        let events = tfevents::read(&events_path(dir.path())).unwrap();
        assert_eq!(
            tfevents::scalars_of(&events, "train/best_return"),
            vec![(100, -2.0), (200, -1.0)]
        );
        assert_eq!(
            tfevents::scalars_of(&events, "heldout/best_normalized"),
            vec![(200, 0.5)]
        );
        // ... and appending goes on from there.
        append_record(dir.path(), &generation(2)).unwrap();
        let events = tfevents::read(&events_path(dir.path())).unwrap();
        assert_eq!(tfevents::scalars_of(&events, "train/best_return").len(), 3);
        // Starting afresh removes it.
        super::super::remove_records(dir.path());
        assert!(!events_path(dir.path()).exists());
    }

    #[test]
    fn a_models_epochs_are_in_its_directorys_event_file() {
        let dir = tempfile::tempdir().unwrap();
        for epoch in 1..=3 {
            let e = EpochScalars {
                epoch,
                train_loss: 10.0 / epoch as f64,
                test_loss: 12.0 / epoch as f64,
                learning_rate: 1e-3,
            };
            append_epoch(dir.path(), "vae", &e).unwrap();
        }
        let events = tfevents::read(&events_path(dir.path())).unwrap();
        assert_eq!(
            tfevents::scalars_of(&events, "vae/test_loss"),
            vec![(1, 12.0), (2, 6.0), (3, 4.0)]
        );
    }
}
