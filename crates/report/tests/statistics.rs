//! The report's statistics end to end: verdicts from the interval of a difference, seeds
//! needed, held-out columns, the budget-matched table and `summary.json`, each checked against
//! values computed here from the run's files.

use std::fs;

mod common;

use common::synthetic::{SyntheticSpec, write_synthetic_run_with};
use report::findings::SeedsNeeded;
use report::*;
use runformat::stats::{mean, t_quantile_975};
use serde_json::Value;

fn run_with(spec: &SyntheticSpec, seed: u64) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    write_synthetic_run_with(dir.path(), seed, spec).expect("synthetic run");
    dir
}

fn three_seeds() -> SyntheticSpec {
    SyntheticSpec {
        seeds: vec![0, 1, 2],
        ..SyntheticSpec::default()
    }
}

/// Makes every seed of `id` end with exactly the given best normalised performance (one
/// value per seed): each record's best-so-far is capped at the seed's value and the last
/// record set to it.
fn set_final_best(run: &mut RunData, id: &str, values: &[f64]) {
    let v = run
        .variants
        .iter_mut()
        .find(|v| v.info.id == id)
        .expect("variant in run");
    assert_eq!(v.seeds.len(), values.len());
    for (s, &val) in v.seeds.iter_mut().zip(values) {
        for r in &mut s.records {
            r.best_so_far_normalized_performance = r.best_so_far_normalized_performance.min(val);
        }
        if let Some(last) = s.records.last_mut() {
            last.best_so_far_normalized_performance = val;
        }
    }
}

/// The JSON lines of `file` of seed `seed` of variant `id`.
fn seed_lines(run_dir: &std::path::Path, id: &str, seed: u64, file: &str) -> Vec<Value> {
    let text = fs::read_to_string(run_dir.join(format!("{id}/seed-{seed}/{file}"))).unwrap();
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Each seed's final best normalised performance, read from its metrics.jsonl.
fn finals_from_files(run_dir: &std::path::Path, id: &str, seeds: &[u64]) -> Vec<f64> {
    seeds
        .iter()
        .map(|&s| {
            seed_lines(run_dir, id, s, "metrics.jsonl")
                .iter()
                .map(|v| v["best_so_far_normalized_performance"].as_f64().unwrap())
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .collect()
}

/// Each seed's last `best` evaluation, held-out mean, read from its eval.jsonl.
fn heldout_from_files(run_dir: &std::path::Path, id: &str, seeds: &[u64]) -> Vec<f64> {
    seeds
        .iter()
        .map(|&s| {
            seed_lines(run_dir, id, s, "eval.jsonl")
                .into_iter()
                .rfind(|v| v["controller"] == "best")
                .unwrap()["heldout_normalized_performance"]
                .as_f64()
                .unwrap()
        })
        .collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn verdicts_follow_the_interval_of_the_difference() {
    let dir = run_with(&three_seeds(), 31);
    let base = load_run(dir.path()).unwrap();
    // The rules on the training numbers, which the test sets per seed.
    let cfg = ReportConfig {
        findings_on: FindingsBasis::Training,
        ..ReportConfig::default()
    };

    // Finding 3, supported: both pairs differ by about nothing, with small spreads.
    let mut run = base.clone();
    set_final_best(&mut run, "kp-wm", &[0.60, 0.61, 0.62]);
    set_final_best(&mut run, "kp-rnn-untrained", &[0.61, 0.60, 0.62]);
    set_final_best(&mut run, "rgb-wm", &[0.40, 0.42, 0.41]);
    set_final_best(&mut run, "rgb-rnn-untrained", &[0.41, 0.40, 0.43]);
    // Finding 1: kp-wm far above rgb-wm (supported) but kp-only far below vae-only (not
    // supported), so the finding is not supported.
    set_final_best(&mut run, "kp-only", &[0.20, 0.21, 0.22]);
    set_final_best(&mut run, "vae-only", &[0.50, 0.51, 0.52]);
    set_final_best(&mut run, "cnn", &[0.10, 0.11, 0.12]);
    let f = evaluate_findings(&analyse(&run, &cfg));
    assert_eq!(f[2].verdict, Verdict::Supported, "{:?}", f[2].comparisons);
    assert_eq!(f[0].comparisons[0].verdict, Verdict::Supported);
    assert_eq!(f[0].comparisons[1].verdict, Verdict::NotSupported);
    assert_eq!(f[0].comparisons[2].verdict, Verdict::Supported);
    assert_eq!(f[0].verdict, Verdict::NotSupported);
    assert_eq!(f[1].verdict, Verdict::Supported);
    // The difference is A − B, absolute: kp-wm − rgb-wm = 0.61 − 0.41.
    let d = f[0].comparisons[0].diff.unwrap();
    assert!(close(d.diff, 0.20), "{d:?}");
    assert!(f[0].comparisons.iter().all(|c| c.seeds_needed.is_none()));

    // Finding 3, not supported: kp-wm well above kp-rnn-untrained, beyond the margin.
    let mut run = base.clone();
    set_final_best(&mut run, "kp-wm", &[0.80, 0.81, 0.82]);
    set_final_best(&mut run, "kp-rnn-untrained", &[0.50, 0.51, 0.52]);
    let f = evaluate_findings(&analyse(&run, &cfg));
    assert_eq!(f[2].comparisons[0].verdict, Verdict::NotSupported);
    assert_eq!(f[2].verdict, Verdict::NotSupported);

    // Finding 3, inconclusive: a small difference in a large spread; the seeds needed follow
    // from the observed difference and the pooled sd.
    let (a, b) = ([0.50, 0.70, 0.60], [0.55, 0.65, 0.45]);
    let mut run = base.clone();
    set_final_best(&mut run, "kp-wm", &a);
    set_final_best(&mut run, "kp-rnn-untrained", &b);
    let f = evaluate_findings(&analyse(&run, &cfg));
    let c = &f[2].comparisons[0];
    assert_eq!(c.verdict, Verdict::Inconclusive, "{:?}", c.diff);
    // d = 0.05; both sample sds are 0.1, so the pooled sd is 0.1; the gap to the margin
    // 0.1 is 0.05: the smallest n with t(2n − 2) · 0.1 · √(2/n) < 0.05.
    let d = mean(&a).unwrap() - mean(&b).unwrap();
    assert!(close(d, 0.05));
    let expected = (2..1000)
        .find(|&n: &usize| {
            t_quantile_975(2 * n - 2).unwrap() * 0.1 * (2.0 / n as f64).sqrt() < 0.1 - d.abs()
        })
        .unwrap();
    assert_eq!(c.seeds_needed, Some(SeedsNeeded::Seeds(expected)));
    // And the report says so.
    let out = write_report(dir.path()).unwrap();
    let md = fs::read_to_string(&out.report_md).unwrap();
    assert!(md.contains("seeds for a decisive answer"));
    assert!(!md.contains("(A − B) / |B|"));
}

#[test]
fn findings_rest_on_heldout_cloths_with_training_beside() {
    let spec = three_seeds();
    let dir = run_with(&spec, 36);
    let run = load_run(dir.path()).unwrap();
    let f = evaluate_findings(&analyse(&run, &ReportConfig::default()));
    let welch = |values: &dyn Fn(&str) -> Vec<f64>, a: &str, b: &str| {
        runformat::stats::welch_diff_ci95(&values(a), &values(b)).unwrap()
    };
    let heldout = |id: &str| heldout_from_files(dir.path(), id, &spec.seeds);
    let training = |id: &str| finals_from_files(dir.path(), id, &spec.seeds);
    for finding in &f {
        assert_eq!(finding.basis, FindingsBasis::Heldout);
        assert_eq!(finding.beside.len(), finding.comparisons.len());
        for (c, t) in finding.comparisons.iter().zip(&finding.beside) {
            assert_eq!(
                (c.basis, t.basis),
                (FindingsBasis::Heldout, FindingsBasis::Training)
            );
            assert_eq!((c.a, c.b), (t.a, t.b));
            let (dc, dt) = (c.diff.unwrap(), t.diff.unwrap());
            let (wc, wt) = (welch(&heldout, c.a, c.b), welch(&training, c.a, c.b));
            assert!(close(dc.diff, wc.diff) && close(dc.low, wc.low), "{c:?}");
            assert!(close(dt.diff, wt.diff) && close(dt.high, wt.high), "{t:?}");
        }
    }
    // The synthetic run's held-out numbers differ from its training ones, so a verdict on
    // the one is not the other's.
    assert!(f.iter().any(|x| x.comparisons[0].diff != x.beside[0].diff));
    let md = fs::read_to_string(&write_report(dir.path()).unwrap().report_md).unwrap();
    assert!(md.contains("on held-out cloths (best controller)"), "{md}");
    assert!(md.contains("beside: "), "{md}");

    // Without held-out evaluations the findings fall back to training, and say so.
    let spec = SyntheticSpec {
        heldout_variations: 0,
        ..three_seeds()
    };
    let dir = run_with(&spec, 37);
    let f = evaluate_findings(&analyse(
        &load_run(dir.path()).unwrap(),
        &ReportConfig::default(),
    ));
    for finding in &f {
        assert_eq!(finding.basis, FindingsBasis::Training);
        assert!(finding.beside.is_empty());
        assert!(finding.context[0].contains("none of its variants was evaluated"));
    }
}

#[test]
fn single_seeds_are_inconclusive_and_need_an_unknown_number() {
    let spec = SyntheticSpec {
        seeds: vec![0],
        ..SyntheticSpec::default()
    };
    let dir = run_with(&spec, 32);
    let mut run = load_run(dir.path()).unwrap();
    set_final_best(&mut run, "kp-wm", &[0.9]);
    set_final_best(&mut run, "rgb-wm", &[0.1]);
    let f = evaluate_findings(&analyse(&run, &ReportConfig::default()));
    let c = &f[0].comparisons[0];
    assert_eq!(c.verdict, Verdict::Inconclusive);
    assert!(c.diff.is_none());
    assert_eq!(c.seeds_needed, Some(SeedsNeeded::Unknown));
}

#[test]
fn report_has_no_relative_percentages() {
    let dir = run_with(&three_seeds(), 33);
    let out = write_report(dir.path()).unwrap();
    let md = fs::read_to_string(&out.report_md).unwrap();
    // The only percentages left are the convergence threshold ("90% of final best") and the
    // confidence level ("95%").
    for (i, _) in md.match_indices('%') {
        let before: String = md[..i]
            .chars()
            .rev()
            .take_while(|c| c.is_ascii_digit())
            .collect();
        assert!(
            before == "59" || before == "09",
            "a percentage other than 95% or 90%: …{}…",
            &md[i.saturating_sub(60)..i + 1]
        );
    }
    assert!(!md.contains("Relative difference"));
}

#[test]
fn summary_json_has_the_schema_and_the_runs_numbers() {
    let spec = three_seeds();
    let dir = run_with(&spec, 34);
    let out = write_report(dir.path()).unwrap();
    assert_eq!(out.summary_json, out.dir.join("summary.json"));
    let v: Value = serde_json::from_str(&fs::read_to_string(&out.summary_json).unwrap()).unwrap();
    let top: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    let mut expect_top = vec!["preset", "seeds", "wall_s", "variants", "findings"];
    expect_top.sort();
    let mut top_sorted = top.clone();
    top_sorted.sort();
    assert_eq!(top_sorted, expect_top);
    assert_eq!(v["preset"], "synthetic");
    assert_eq!(v["seeds"], serde_json::json!([0, 1, 2]));
    assert_eq!(v["wall_s"].as_f64(), Some(3600.0));

    let variants = v["variants"].as_object().unwrap();
    assert_eq!(variants.len(), 7);
    for id in &spec.variants {
        let entry = &variants[id.as_str()];
        let keys: Vec<&String> = entry.as_object().unwrap().keys().collect();
        assert_eq!(keys.len(), 2, "{id}: {keys:?}");
        for (key, values) in [
            (
                "best_normalized_performance",
                finals_from_files(dir.path(), id, &spec.seeds),
            ),
            (
                "heldout_normalized_performance",
                heldout_from_files(dir.path(), id, &spec.seeds),
            ),
        ] {
            let stat = &entry[key];
            assert_eq!(stat.as_object().unwrap().len(), 3, "{id} {key}");
            let per_seed: Vec<f64> = stat["per_seed"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            assert_eq!(per_seed.len(), values.len());
            for (got, want) in per_seed.iter().zip(&values) {
                assert!(close(*got, *want), "{id} {key}: {got} vs {want}");
            }
            // Mean and 95% t-interval over three seeds: t(0.975, 2) = 4.302653.
            let m = values.iter().sum::<f64>() / 3.0;
            let sd = (values.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 2.0).sqrt();
            let half = 4.302_653 * sd / 3f64.sqrt();
            assert!(close(stat["mean"].as_f64().unwrap(), m), "{id} {key}");
            let ci = stat["ci95"].as_array().unwrap();
            assert!((ci[0].as_f64().unwrap() - (m - half)).abs() < 1e-5);
            assert!((ci[1].as_f64().unwrap() - (m + half)).abs() < 1e-5);
        }
    }
    let findings = v["findings"].as_array().unwrap();
    assert_eq!(findings.len(), 3);
    for (i, f) in findings.iter().enumerate() {
        assert_eq!(f["id"].as_u64(), Some(i as u64 + 1));
        assert_eq!(f.as_object().unwrap().len(), 5);
        assert_eq!(f["judged_on"], "heldout");
        assert_eq!(f["beside"]["on"], "training");
        assert_eq!(
            f["beside"]["verdict"],
            out.findings[i].beside_verdict().json_label()
        );
        // Every variant of the finding, with the seeds its held-out number rests on.
        for c in &out.findings[i].comparisons {
            assert_eq!(f["seeds"][c.a].as_u64(), Some(3), "{}", c.a);
            assert_eq!(f["seeds"][c.b].as_u64(), Some(3), "{}", c.b);
        }
        let verdict = f["verdict"].as_str().unwrap();
        assert!(
            ["supported", "not supported", "inconclusive", "not tested"].contains(&verdict),
            "{verdict}"
        );
        assert_eq!(verdict, out.findings[i].verdict.json_label());
    }
}

#[test]
fn runs_without_evaluations_show_dashes_and_nulls() {
    let spec = SyntheticSpec {
        variants: vec!["kp-only".into(), "cnn".into()],
        heldout_variations: 0,
        finished: false,
        ..SyntheticSpec::default()
    };
    let dir = run_with(&spec, 35);
    let out = write_report(dir.path()).unwrap();
    assert!(
        out.notes
            .iter()
            .any(|n| n.contains("no seed has an eval.jsonl")),
        "{:?}",
        out.notes
    );
    let v: Value = serde_json::from_str(&fs::read_to_string(&out.summary_json).unwrap()).unwrap();
    let h = &v["variants"]["cnn"]["heldout_normalized_performance"];
    assert!(h["mean"].is_null());
    assert_eq!(h["ci95"], serde_json::json!([null, null]));
    assert_eq!(h["per_seed"], serde_json::json!([null, null]));
    // Not finished: the wall time is the sum of every seed's last wall_s.
    let run = load_run(dir.path()).unwrap();
    let sum: f64 = run
        .variants
        .iter()
        .flat_map(|v| &v.seeds)
        .map(|s| s.records.last().unwrap().wall_s)
        .sum();
    assert!(close(v["wall_s"].as_f64().unwrap(), sum));
    assert_eq!(v["findings"][2]["verdict"], "not tested");
    let md = fs::read_to_string(&out.report_md).unwrap();
    let row = md
        .lines()
        .find(|l| l.starts_with("| cnn ("))
        .expect("summary row of cnn");
    // best normalised performance, then three held-out columns of dashes.
    let cells: Vec<&str> = row.split(" | ").collect();
    assert_eq!(&cells[5..8], &["—", "—", "—"], "{row}");
}

#[test]
fn heldout_columns_hold_the_last_evaluations() {
    let spec = SyntheticSpec {
        variants: vec!["rgb-wm".into()],
        ..SyntheticSpec::default()
    };
    let dir = run_with(&spec, 36);
    let run = load_run(dir.path()).unwrap();
    let a = analyse(&run, &ReportConfig::default());
    let s = a.summary("rgb-wm").unwrap();
    let want = heldout_from_files(dir.path(), "rgb-wm", &spec.seeds);
    assert!(close(s.heldout_best.mean, (want[0] + want[1]) / 2.0));
    // The CMA-ES mean's and the training start state's, from the last records too.
    for (seed_summary, seed) in s.seeds.iter().zip(&run.variants[0].seeds) {
        let last = |c| {
            seed.evals
                .iter()
                .rev()
                .find(|e| e.controller == c)
                .unwrap()
                .clone()
        };
        let best = last(runformat::rundir::EvalController::Best);
        let mean = last(runformat::rundir::EvalController::Mean);
        assert_eq!(
            seed_summary.heldout_mean,
            mean.heldout_normalized_performance
        );
        assert_eq!(
            seed_summary.train_start_best,
            best.train_start_normalized_performance
        );
        assert_eq!(best.iteration, u64::from(spec.iterations) - 1);
    }
    assert_eq!(s.heldout_mean.n, 2);
    assert_eq!(s.train_start_best.n, 2);
    let out = write_report(dir.path()).unwrap();
    let md = fs::read_to_string(&out.report_md).unwrap();
    assert!(md.contains("found by luck on one start state"));
}

/// The best-so-far at a budget, from the records: the running maximum over the records with
/// env_steps ≤ budget; `None` if the seed stopped short or had none by then.
fn at_budget_from_records(records: &[GenerationRecord], budget: u64) -> Option<f64> {
    if records.last()?.env_steps < budget {
        return None;
    }
    let within: Vec<f64> = records
        .iter()
        .filter(|r| r.env_steps <= budget)
        .map(|r| r.best_so_far_normalized_performance)
        .collect();
    (!within.is_empty()).then(|| within.iter().copied().fold(f64::NEG_INFINITY, f64::max))
}

#[test]
fn budget_matched_values_on_a_constructed_run() {
    // 6 candidates × 4 rollouts × 100 steps = 2 400 steps a generation; kp-only starts at 0,
    // rgb-wm after 300 × 100 = 30 000 random-data steps; 30 generations each.
    let spec = SyntheticSpec {
        variants: vec!["kp-only".into(), "rgb-wm".into()],
        ..SyntheticSpec::default()
    };
    let dir = run_with(&spec, 37);
    let run = load_run(dir.path()).unwrap();
    let a = analyse(&run, &ReportConfig::default());
    let full = 30 * 2_400;
    assert_eq!(
        a.budgets
            .iter()
            .map(|b| (b.steps, b.full))
            .collect::<Vec<_>>(),
        vec![(10_000, false), (50_000, false), (full, true)]
    );
    for id in ["kp-only", "rgb-wm"] {
        let v = run.variant(id).unwrap();
        let s = a.summary(id).unwrap();
        for (b, got) in a.budgets.iter().zip(&s.at_budget) {
            let per_seed: Option<Vec<f64>> = v
                .seeds
                .iter()
                .map(|x| at_budget_from_records(&x.records, b.steps))
                .collect();
            match (per_seed, got) {
                (Some(xs), Some(ci)) => {
                    assert!(close(ci.mean, mean(&xs).unwrap()), "{id} at {}", b.steps);
                    assert_eq!(ci.n, xs.len());
                }
                (None, None) => {}
                (want, got) => panic!("{id} at {}: want {want:?}, got {got:?}", b.steps),
            }
        }
    }
    // kp-only has a value at 10k (its 4th generation, 9 600 steps); rgb-wm has spent 30k steps
    // on random data before its first generation, so none.
    let kp = a.summary("kp-only").unwrap();
    let rgb = a.summary("rgb-wm").unwrap();
    assert!(kp.at_budget[0].is_some());
    assert!(rgb.at_budget[0].is_none());
    let at_generation = |variant: &str, g: usize| -> Vec<f64> {
        run.variant(variant)
            .unwrap()
            .seeds
            .iter()
            .map(|s| s.records[g].best_so_far_normalized_performance)
            .collect()
    };
    let g3 = at_generation("kp-only", 3);
    assert!(close(kp.at_budget[0].unwrap().mean, mean(&g3).unwrap()));
    // At the full budget (72k) rgb-wm is at generation (72 000 − 30 000) / 2 400 − 1 = 16.5 → 16.
    let g16 = at_generation("rgb-wm", 16);
    assert!(close(rgb.at_budget[2].unwrap().mean, mean(&g16).unwrap()));

    // A seed killed early lowers the full budget and blanks the budgets it did not reach.
    common::keep_lines(&dir.path().join("kp-only/seed-1/metrics.jsonl"), 3);
    let run = load_run(dir.path()).unwrap();
    let a = analyse(&run, &ReportConfig::default());
    assert_eq!(
        a.budgets[2],
        analysis::Budget {
            steps: 7_200,
            full: true
        }
    );
    let kp = a.summary("kp-only").unwrap();
    assert!(kp.at_budget[0].is_none() && kp.at_budget[1].is_none());
    assert!(kp.at_budget[2].is_some());
    let out = write_report(dir.path()).unwrap();
    let md = fs::read_to_string(&out.report_md).unwrap();
    assert!(md.contains("full budget (7.2k steps)"), "budget header");
}

#[test]
fn bad_report_settings_are_rejected() {
    let dir = run_with(&SyntheticSpec::default(), 38);
    for cfg in [
        ReportConfig {
            equivalence_margin: 0.0,
            ..ReportConfig::default()
        },
        ReportConfig {
            equivalence_margin: f64::NAN,
            ..ReportConfig::default()
        },
        ReportConfig {
            budget_steps: vec![0],
            ..ReportConfig::default()
        },
    ] {
        let err = write_report_with(dir.path(), &cfg).unwrap_err().to_string();
        assert!(
            err.contains("equivalence_margin") || err.contains("budget_steps"),
            "{err}"
        );
    }
    // The margin is part of the rule printed with finding 3.
    let cfg = ReportConfig {
        equivalence_margin: 0.25,
        ..ReportConfig::default()
    };
    let out = write_report_with(dir.path(), &cfg).unwrap();
    assert!(out.findings[2].rule.contains("δ = 0.25"));
}

#[test]
fn one_pick_and_place_per_episode_leaves_the_memory_finding_untested() {
    let dir = run_with(&three_seeds(), 37);
    let mut run = load_run(dir.path()).unwrap();
    // Per finding: whether the caveat is there, and the verdicts of the finding and its
    // pairs.
    let judged = |run: &RunData| {
        let f = evaluate_findings(&analyse(run, &ReportConfig::default()));
        f.map(|f| {
            let caveat = f.context.iter().any(|c| c.contains("by construction"));
            let pairs: Vec<Verdict> = f.comparisons.iter().map(|c| c.verdict).collect();
            (caveat, f.verdict, pairs)
        })
    };
    let picker = judged(&run);
    assert!(
        picker.iter().all(|(caveat, ..)| !caveat),
        "picker moves: no caveat"
    );
    assert!(
        picker[2].2.iter().all(|v| *v != Verdict::NotTested),
        "picker moves: finding 3 is judged: {:?}",
        picker[2]
    );
    run.meta.config_toml = "[study]\naction_mode = \"pick-place\"\n".into();
    assert_eq!(run.meta.pick_place_motions(), Some(1));
    let one = judged(&run);
    assert_eq!(
        (&one[0].1, &one[0].2, &one[1]),
        (&picker[0].1, &picker[0].2, &picker[1]),
        "the verdicts of findings 1 and 2 do not depend on the motions"
    );
    assert!(one[0].0, "finding 1 says its first pair repeats its second");
    assert!(one[2].0);
    assert_eq!(one[2].1, Verdict::NotTested);
    assert!(
        one[2].2.iter().all(|v| *v == Verdict::NotTested),
        "{:?}",
        one[2]
    );
    run.meta.config_toml =
        "[study]\naction_mode = \"pick-place\"\n[study.pick_place]\nmotions = 2\n".into();
    assert_eq!(run.meta.pick_place_motions(), Some(2));
    assert_eq!(judged(&run), picker, "two motions: M has a role");
}
