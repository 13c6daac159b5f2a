//! `metrics.jsonl` and `metrics.csv`: one [`GenerationRecord`] per CMA-ES generation,
//! appended as the run goes.
//!
//! Strictness when reading: a malformed line anywhere in `metrics.jsonl` is an error naming
//! the file and line, with one exception — a LAST line that does not parse and has no
//! terminating newline is taken to be a record cut off by a killed run: it is skipped and a
//! note says so. Unknown extra fields are ignored, so the pipeline may log more than the
//! report reads. A float field written as `null` (how serde_json writes NaN) is read as NaN;
//! a present field is still required — a missing one is an error.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{EVAL_JSONL, METRICS_CSV, METRICS_JSONL, RunDirError, write};

/// One CMA-ES generation of one variant and seed: one line of `metrics.jsonl`.
///
/// A dream variant's generation runs in M: its candidate returns, mean and interval are
/// returns in the dream, while `best_return` and the normalised performances are those of
/// the real rollout of its best candidate (`dream_return` is that candidate's dream
/// return), or the best so far in a generation without one. A planning variant's
/// "generation" is one real episode planned with M: a single candidate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GenerationRecord {
    /// Variant id; must match the directory.
    pub variant: String,
    /// Seed; must match the directory.
    pub seed: u64,
    /// Training iteration (or loop, for variants 5–7) this generation belongs to.
    pub iteration: u64,
    /// Generation number as written by the pipeline (informational: the report orders
    /// generations by line order).
    pub generation: u64,
    /// Each candidate's mean return over its rollouts.
    #[serde(deserialize_with = "vec_f64_or_null")]
    pub candidate_returns: Vec<f64>,
    /// Mean return over this generation's candidates.
    #[serde(deserialize_with = "f64_or_null")]
    pub mean_return: f64,
    /// Lower end of the 95% t-interval of `mean_return` over candidates.
    #[serde(deserialize_with = "f64_or_null")]
    pub ci95_low: f64,
    /// Upper end of the 95% t-interval of `mean_return` over candidates.
    #[serde(deserialize_with = "f64_or_null")]
    pub ci95_high: f64,
    /// Best candidate's return in this generation.
    #[serde(deserialize_with = "f64_or_null")]
    pub best_return: f64,
    /// Best return so far (never decreases).
    #[serde(deserialize_with = "f64_or_null")]
    pub best_so_far_return: f64,
    /// Normalised performance of this generation's best candidate.
    #[serde(deserialize_with = "f64_or_null")]
    pub best_normalized_performance: f64,
    /// Best normalised performance so far.
    #[serde(deserialize_with = "f64_or_null")]
    pub best_so_far_normalized_performance: f64,
    /// Cumulative real env steps, including the random-data rollouts before training.
    pub env_steps: u64,
    /// Cumulative wall time of this variant and seed, seconds.
    #[serde(deserialize_with = "f64_or_null")]
    pub wall_s: f64,
    /// The controller's parameter count.
    pub param_count: u64,
    /// Particle positions that came out of a physics substep NaN or infinite, summed over
    /// this generation's rollouts (each was put back where it was; 0 unless the simulation
    /// blew up). Runs written before it was recorded read as 0.
    #[serde(default)]
    pub non_finite_positions: u64,
    /// Restarts of the search before this generation (`study.max_restarts`): the
    /// generations of the k-th restarted run carry k. Runs written before restarts existed
    /// read as 0.
    #[serde(default)]
    pub restarts: u64,
    /// Steps taken inside M so far: every dream episode's (dream variants) or every
    /// sequence the planner scored (planning variants); 0 for the others, and not written.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub model_steps: u64,
    /// Dream variants: the dream return of the candidate that ran in the real env this
    /// generation, beside its real return `best_return`; none in other generations and
    /// variants.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dream_return: Option<f64>,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

/// A float that may be written as `null`: serde_json writes NaN and infinities as `null`, so
/// a diverged rollout's NaN return arrives as `null`. It is read back as NaN (the statistics
/// leave non-finite values out) instead of failing the whole run.
pub(super) fn f64_or_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// [`f64_or_null`] for each element of a list.
pub(super) fn vec_f64_or_null<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Option<f64>>::deserialize(d)?
        .into_iter()
        .map(|x| x.unwrap_or(f64::NAN))
        .collect())
}

/// The header of `metrics.csv`.
const CSV_HEADER: &str = "variant,seed,iteration,generation,mean_return,ci95_low,ci95_high,best_return,best_so_far_return,best_normalized_performance,best_so_far_normalized_performance,env_steps,wall_s,param_count,non_finite_positions,restarts,model_steps,dream_return,candidate_returns\n";

/// Appends one generation to `metrics.jsonl` and `metrics.csv` in `dir` (the CSV starts
/// afresh, header first, at generation 0).
pub fn append_record(dir: &Path, record: &GenerationRecord) -> Result<(), RunDirError> {
    append_json_line(&dir.join(METRICS_JSONL), record)?;
    super::tensorboard::append_generation(dir, record)?;
    let csv = dir.join(METRICS_CSV);
    if !csv.exists() || record.generation == 0 {
        write(&csv, CSV_HEADER.as_bytes())?;
    }
    let r = record;
    let cands: Vec<String> = r.candidate_returns.iter().map(|c| format!("{c}")).collect();
    let row = format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{},{},{},{},{},{}\n",
        r.variant,
        r.seed,
        r.iteration,
        r.generation,
        r.mean_return,
        r.ci95_low,
        r.ci95_high,
        r.best_return,
        r.best_so_far_return,
        r.best_normalized_performance,
        r.best_so_far_normalized_performance,
        r.env_steps,
        r.wall_s,
        r.param_count,
        r.non_finite_positions,
        r.restarts,
        r.model_steps,
        r.dream_return.map_or(String::new(), |d| d.to_string()),
        cands.join(";")
    );
    append(&csv, row.as_bytes())
}

/// Keeps the first `generations` records of the metrics files in `dir` (drops generations
/// written after the last saved state, so a resumed run neither loses nor repeats one).
pub fn truncate_records(dir: &Path, generations: usize) -> Result<(), RunDirError> {
    truncate_lines(&dir.join(METRICS_JSONL), generations)?;
    truncate_lines(&dir.join(METRICS_CSV), generations + 1)?;
    super::tensorboard::rewrite(dir)
}

/// Keeps the first `n` lines of `path`, rewriting it whole when that drops any.
pub fn truncate_lines(path: &Path, n: usize) -> Result<(), RunDirError> {
    if !path.exists() {
        return Ok(());
    }
    let text = std::fs::read_to_string(path).map_err(|e| RunDirError::io(path, e))?;
    let kept: String = text.split_inclusive('\n').take(n).collect();
    if kept.len() != text.len() {
        write(path, kept.as_bytes())?;
    }
    Ok(())
}

/// Removes the metrics, evaluation and TensorBoard files of `dir`, for a variant and seed that starts
/// afresh.
pub fn remove_records(dir: &Path) {
    let _ = std::fs::remove_file(dir.join(METRICS_JSONL));
    let _ = std::fs::remove_file(dir.join(METRICS_CSV));
    let _ = std::fs::remove_file(dir.join(EVAL_JSONL));
    let _ = std::fs::remove_file(super::tensorboard::events_path(dir));
}

/// Appends `record` to the JSON-lines file at `path`, as one line.
pub(super) fn append_json_line<T: Serialize>(path: &Path, record: &T) -> Result<(), RunDirError> {
    let mut line = serde_json::to_string(record).map_err(|e| RunDirError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    line.push('\n');
    append(path, line.as_bytes())
}

pub(super) fn append(path: &Path, bytes: &[u8]) -> Result<(), RunDirError> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| RunDirError::io(path, e))?;
    f.write_all(bytes).map_err(|e| RunDirError::io(path, e))
}

/// Parses one `metrics.jsonl` of `variant` and `seed`. Blank lines are ignored; see the
/// module docs for the truncated last line rule (its note goes to `notes`).
pub fn read_metrics(
    path: &Path,
    variant: &str,
    seed: u64,
    notes: &mut Vec<String>,
) -> Result<Vec<GenerationRecord>, RunDirError> {
    let owner: fn(&GenerationRecord) -> (&str, u64) = |r| (&r.variant, r.seed);
    read_seed_jsonl(path, (variant, seed), "record", owner, notes)
}

/// [`read_jsonl`] of a file of `variant` and `seed`, whose every record (a `what`) must be
/// theirs; `owner` gives a record's variant and seed.
pub(super) fn read_seed_jsonl<T: for<'de> Deserialize<'de>>(
    path: &Path,
    (variant, seed): (&str, u64),
    what: &str,
    owner: fn(&T) -> (&str, u64),
    notes: &mut Vec<String>,
) -> Result<Vec<T>, RunDirError> {
    read_jsonl(path, notes, |r: &T| {
        let (v, s) = owner(r);
        (v != variant || s != seed).then(|| {
            format!("{what} is for variant `{v}` seed {s}, but the file is under `{variant}/seed-{seed}`")
        })
    })
}

/// Parses a JSON-lines file of `T` with the rules of the module docs; `wrong` says what is
/// wrong with a record that parses but does not belong in this file.
pub(super) fn read_jsonl<T: for<'de> Deserialize<'de>>(
    path: &Path,
    notes: &mut Vec<String>,
    wrong: impl Fn(&T) -> Option<String>,
) -> Result<Vec<T>, RunDirError> {
    let text = std::fs::read_to_string(path).map_err(|e| RunDirError::io(path, e))?;
    let ends_with_newline = text.ends_with('\n');
    let lines: Vec<&str> = text.lines().collect();
    let mut records = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let bad = |message: String| RunDirError::MetricsLine {
            path: path.to_path_buf(),
            line: line_no,
            message,
        };
        let record: T = match serde_json::from_str(line) {
            Ok(r) => r,
            Err(e) if i + 1 == lines.len() && !ends_with_newline => {
                notes.push(format!(
                    "{}:{line_no}: truncated last record skipped (a killed run?): {e}",
                    path.display()
                ));
                break;
            }
            Err(e) => return Err(bad(e.to_string())),
        };
        if let Some(message) = wrong(&record) {
            return Err(bad(message));
        }
        records.push(record);
    }
    Ok(records)
}
