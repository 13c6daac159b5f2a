//! End-to-end tests of the report on synthetic runs.

use std::fs;
use std::path::Path;

mod common;

use common::synthetic::{SyntheticSpec, write_synthetic_run, write_synthetic_run_with};
use report::*;
use runformat::rundir::RunDirError;
use runformat::variants;

fn synthetic(seed: u64) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    write_synthetic_run(dir.path(), seed).expect("synthetic run");
    dir
}

#[test]
fn load_run_reads_every_record() {
    let dir = synthetic(7);
    let run = load_run(dir.path()).unwrap();
    let spec = SyntheticSpec::default();
    assert_eq!(run.variants.len(), 7);
    let per_seed = (spec.iterations * spec.generations_per_iteration) as usize;
    for v in &run.variants {
        assert_eq!(
            v.seeds.iter().map(|s| s.seed).collect::<Vec<_>>(),
            spec.seeds
        );
        for s in &v.seeds {
            assert_eq!(s.records.len(), per_seed, "{} seed {}", v.info.id, s.seed);
            // Every line of the file became a record, in order.
            let text = fs::read_to_string(s.dir.join("metrics.jsonl")).unwrap();
            assert_eq!(text.lines().count(), s.records.len());
            let gens: Vec<u64> = s.records.iter().map(|r| r.generation).collect();
            let expect: Vec<u64> = (0..spec.iterations)
                .flat_map(|_| 0..u64::from(spec.generations_per_iteration))
                .collect();
            assert_eq!(gens, expect);
            assert!(
                s.records
                    .iter()
                    .all(|r| r.candidate_returns.len() == spec.population as usize)
            );
            assert!(s.best_final_png.is_some() && s.best_gif.is_some());
        }
    }
    assert!(run.oracle.as_ref().unwrap().final_png.is_some());
    assert!(
        run.variant("rgb-wm").unwrap().seeds[0]
            .vae_reconstructions
            .is_some()
    );
    assert!(
        run.variant("kp-wm").unwrap().seeds[0]
            .mdrnn_predictions
            .is_some()
    );
    assert!(run.notes.is_empty(), "{:?}", run.notes);
    // The synthetic run records no best rollout's score; one written beside it is read.
    assert!(
        run.variants
            .iter()
            .flat_map(|v| &v.seeds)
            .all(|s| s.best_rollout_normalized_performance.is_none())
    );
    let params = dir.path().join("kp-only/seed-0/best/params.json");
    fs::write(
        &params,
        r#"{"final_normalized_performance": -0.25, "params": [0.5]}"#,
    )
    .unwrap();
    let run = load_run(dir.path()).unwrap();
    let seed = &run.variant("kp-only").unwrap().seeds[0];
    assert_eq!(seed.best_rollout_normalized_performance, Some(-0.25));
}

#[test]
fn synthetic_run_is_deterministic_per_seed() {
    let (a, b, c) = (synthetic(3), synthetic(3), synthetic(4));
    let read =
        |d: &tempfile::TempDir| fs::read(d.path().join("kp-wm/seed-1/metrics.jsonl")).unwrap();
    assert_eq!(read(&a), read(&b));
    assert_ne!(read(&a), read(&c));
}

#[test]
fn best_so_far_never_decreases_in_figure_data() {
    let dir = synthetic(11);
    let mut run = load_run(dir.path()).unwrap();
    // Make one record's best-so-far drop, as a buggy pipeline might: the curve must not.
    let rec = &mut run.variants[0].seeds[0].records[5];
    rec.best_so_far_return -= 100.0;
    rec.best_so_far_normalized_performance -= 1.0;
    let analysis = analyse(&run, &ReportConfig::default());
    assert!(analysis.notes.iter().any(|n| n.contains("decreases")));
    for c in &analysis.curves {
        let mono = |xs: &[f64]| xs.windows(2).all(|w| w[1] >= w[0]);
        for s in &c.seeds {
            assert!(mono(&s.best_so_far_return), "{}", c.info.id);
            assert!(mono(&s.best_so_far_norm), "{}", c.info.id);
        }
        let means =
            |pts: &[analysis::CurvePoint]| pts.iter().map(|p| p.value.mean).collect::<Vec<_>>();
        assert!(mono(&means(&c.best_so_far_return)));
        assert!(mono(&means(&c.best_so_far_norm)));
    }
}

#[test]
fn write_report_writes_every_file() {
    let dir = synthetic(1);
    let out = write_report(dir.path()).unwrap();
    // 7 learning curves, 2 groups × 2 axes, the summary, 1 montage.
    assert_eq!(out.figures.len(), 7 + 4 + 1 + 1);
    for f in &out.figures {
        for p in [&f.png, &f.svg] {
            let len = fs::metadata(p).map(|m| m.len()).unwrap_or(0);
            assert!(len > 1000, "{} is {len} bytes", p.display());
        }
        let png = image::open(&f.png).unwrap();
        assert!(png.width() > 100 && png.height() > 100);
        let svg = fs::read_to_string(&f.svg).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{}",
            f.name
        );
    }
    for p in [&out.report_md, &out.index_html] {
        assert!(fs::metadata(p).unwrap().len() > 1000, "{}", p.display());
    }
    // No temporary files left behind.
    for e in fs::read_dir(&out.dir).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.contains(".tmp-"), "{name}");
    }
    let md = fs::read_to_string(&out.report_md).unwrap();
    for v in &variants::VARIANTS[..variants::STUDY_VARIANTS] {
        assert!(md.contains(&format!("learning_curve_{}.png", v.id)));
        assert!(md.contains(v.id));
    }
    assert!(md.contains("scripted oracle"));
}

#[test]
fn index_html_is_self_contained() {
    let dir = synthetic(2);
    let out = write_report(dir.path()).unwrap();
    let html = fs::read_to_string(&out.index_html).unwrap();
    assert!(!html.contains("src=\"http"));
    assert!(!html.contains("href=\"http"));
    assert!(!html.contains("url("));
    let srcs: Vec<&str> = html.split("src=\"").skip(1).collect();
    // 13 figures + 7 variant GIFs + the oracle GIF + 3 VAE + 2 MDN-RNN images.
    assert_eq!(srcs.len(), 13 + 8 + 5);
    for s in &srcs {
        assert!(
            s.starts_with("data:image/"),
            "not embedded: {}",
            &s[..40.min(s.len())]
        );
    }
    assert_eq!(html.matches("data:image/gif;base64,").count(), 8);
}

/// Writes `lines` to `path`, each ending in a newline.
fn write_lines(path: &Path, lines: &[impl std::fmt::Display]) {
    let body: String = lines.iter().map(|l| format!("{l}\n")).collect();
    fs::write(path, body).unwrap();
}

/// Asserts that reading the run in `dir` fails at line `line` of a metrics file.
fn assert_bad_metrics_line(dir: &Path, line: usize) {
    let got = load_run(dir);
    assert!(
        matches!(got, Err(RunDirError::MetricsLine { line: l, .. }) if l == line),
        "{got:?}"
    );
}

#[test]
fn malformed_metrics_line_names_file_and_line() {
    let dir = synthetic(5);
    let path = dir.path().join("cnn/seed-1/metrics.jsonl");
    let text = fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[2] = lines[2].replace("\"mean_return\"", "\"mean_retrun\"");
    write_lines(&path, &lines);
    match load_run(dir.path()) {
        Err(RunDirError::MetricsLine {
            path: p,
            line,
            message,
        }) => {
            assert_eq!(p, path);
            assert_eq!(line, 3);
            assert!(message.contains("mean_return"), "{message}");
        }
        other => panic!("expected a metrics error, got {other:?}"),
    }
    let err = load_run(dir.path()).unwrap_err().to_string();
    assert!(err.contains("cnn/seed-1/metrics.jsonl:3"), "{err}");

    // Broken JSON in the middle, with the file ending in a newline: an error too.
    lines[2] = "{\"variant\": \"cnn\", ".into();
    write_lines(&path, &lines);
    assert_bad_metrics_line(dir.path(), 3);
}

#[test]
fn truncated_last_line_is_skipped_with_a_note() {
    let dir = synthetic(6);
    let path = dir.path().join("kp-only/seed-0/metrics.jsonl");
    let text = fs::read_to_string(&path).unwrap();
    let n = text.lines().count();
    // Cut the file in the middle of its last record, as a killed writer would.
    let cut = text.trim_end().len() - 40;
    fs::write(&path, &text[..cut]).unwrap();
    let run = load_run(dir.path()).unwrap();
    assert_eq!(
        run.variant("kp-only").unwrap().seeds[0].records.len(),
        n - 1
    );
    assert!(
        run.notes
            .iter()
            .any(|m| m.contains("truncated") && m.contains(&format!(":{n}:")))
    );
    // The same broken line followed by a newline is not a truncation but an error.
    fs::write(&path, format!("{}\n", &text[..cut])).unwrap();
    assert_bad_metrics_line(dir.path(), n);
}

#[test]
fn two_variant_run_reports_and_marks_untested_findings() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SyntheticSpec {
        variants: vec!["kp-wm".into(), "kp-rnn-untrained".into()],
        oracle: false,
        ..SyntheticSpec::default()
    };
    write_synthetic_run_with(dir.path(), 9, &spec).unwrap();
    let out = write_report(dir.path()).unwrap();
    // Two learning curves, the keypoint group's two plots, the summary, the montage.
    assert_eq!(out.figures.len(), 2 + 2 + 1 + 1);
    assert_eq!(out.findings[0].verdict, Verdict::NotTested);
    assert_eq!(out.findings[1].verdict, Verdict::NotTested);
    assert_ne!(out.findings[2].verdict, Verdict::NotTested);
    assert_eq!(
        out.findings[2].comparisons[0].verdict,
        out.findings[2].verdict
    );
    assert_eq!(out.findings[2].comparisons[1].verdict, Verdict::NotTested);
    let md = fs::read_to_string(&out.report_md).unwrap();
    assert!(md.matches("not tested in this run").count() >= 2);
    assert!(md.contains("oracle.json missing"));
    let html = fs::read_to_string(&out.index_html).unwrap();
    assert!(html.contains("not tested in this run"));
}

#[test]
fn missing_images_are_notes_not_errors() {
    let dir = synthetic(8);
    fs::remove_file(dir.path().join("rgb-wm/seed-0/best/final.png")).unwrap();
    fs::remove_file(dir.path().join("rgb-wm/seed-1/best/final.png")).unwrap();
    fs::remove_file(dir.path().join("kp-wm/seed-0/mdrnn/predictions.png")).unwrap();
    fs::write(dir.path().join("oracle/final.png"), b"not a png").unwrap();
    let out = write_report(dir.path()).unwrap();
    assert!(
        out.notes
            .iter()
            .any(|n| n.contains("rgb-wm/seed-0/best/final.png"))
    );
    assert!(out.notes.iter().any(|n| n.contains("predictions.png")));
    assert!(out.notes.iter().any(|n| n.contains("cannot decode")));
    assert!(out.figures.iter().any(|f| f.name == "final_states"));
}

#[test]
fn summary_matches_hand_computed_seed_values() {
    let dir = synthetic(12);
    let run = load_run(dir.path()).unwrap();
    let a = analyse(&run, &ReportConfig::default());
    let s = a.summary("vae-only").unwrap();
    let v = run.variant("vae-only").unwrap();
    let finals: Vec<f64> = v
        .seeds
        .iter()
        .map(|s| {
            s.records
                .iter()
                .map(|r| r.best_so_far_normalized_performance)
                .fold(f64::MIN, f64::max)
        })
        .collect();
    // Two seeds a, b: mean (a + b) / 2, sample std |a - b| / sqrt 2, so the 95% half width
    // is t(0.975, 1 df) |a - b| / 2, with t = 12.7062 from the tables.
    assert_eq!(finals.len(), 2, "the default synthetic run has two seeds");
    let mean = (finals[0] + finals[1]) / 2.0;
    let half = 12.706_204 * (finals[0] - finals[1]).abs() / 2.0;
    assert_eq!(s.best_norm.n, 2);
    assert!((s.best_norm.mean - mean).abs() < 1e-12, "{:?}", s.best_norm);
    assert!(
        (s.best_norm.low - (mean - half)).abs() < 1e-9,
        "{:?}",
        s.best_norm
    );
    assert!(
        (s.best_norm.high - (mean + half)).abs() < 1e-9,
        "{:?}",
        s.best_norm
    );
    // The threshold generation is the first whose best-so-far reaches 90% of the final.
    for (seed, sum) in v.seeds.iter().zip(&s.seeds) {
        let fin = finals[seed.seed as usize];
        let g = seed
            .records
            .iter()
            .position(|r| r.best_so_far_normalized_performance >= 0.9 * fin)
            .unwrap();
        assert_eq!(sum.steps_to_threshold, seed.records[g].env_steps);
        if g > 0 {
            assert!(seed.records[g - 1].best_so_far_normalized_performance < 0.9 * fin);
        }
    }
    assert_eq!(s.param_count, (264, 264));
}

#[test]
fn single_seed_run_has_no_intervals() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SyntheticSpec {
        seeds: vec![0],
        ..SyntheticSpec::default()
    };
    write_synthetic_run_with(dir.path(), 21, &spec).unwrap();
    let run = load_run(dir.path()).unwrap();
    let a = analyse(&run, &ReportConfig::default());
    for s in &a.summaries {
        assert!(!s.best_norm.has_interval(), "{}", s.info.id);
    }
    // With one seed the generation-mean band is the logged interval over candidates.
    let recs = &run.variant("cnn").unwrap().seeds[0].records;
    let curve = a.curves.iter().find(|c| c.info.id == "cnn").unwrap();
    for (p, r) in curve.mean_return.iter().zip(recs) {
        assert_eq!((p.value.low, p.value.high), (r.ci95_low, r.ci95_high));
    }
    let f = evaluate_findings(&a);
    // No intervals: nothing can be "supported".
    assert!(f.iter().all(|x| x.verdict != Verdict::Supported));
    assert_eq!(f[2].verdict, Verdict::Inconclusive);
    let out = write_report(dir.path()).unwrap();
    assert_eq!(out.figures.len(), 13);
    assert!(
        fs::read_to_string(out.report_md)
            .unwrap()
            .contains("(1 seed)")
    );
}

#[test]
fn seeds_of_unequal_length_aggregate_over_those_present() {
    let dir = synthetic(13);
    common::keep_lines(&dir.path().join("vae-only/seed-1/metrics.jsonl"), 12);
    let run = load_run(dir.path()).unwrap();
    let a = analyse(&run, &ReportConfig::default());
    let c = a.curves.iter().find(|c| c.info.id == "vae-only").unwrap();
    assert_eq!(c.best_so_far_norm.len(), 30);
    for p in &c.best_so_far_norm {
        assert_eq!(
            p.value.n,
            if p.generation < 12 { 2 } else { 1 },
            "g {}",
            p.generation
        );
    }
    let only_seed0 = &run.variant("vae-only").unwrap().seeds[0].records;
    assert_eq!(
        c.best_so_far_norm[20].env_steps,
        only_seed0[20].env_steps as f64
    );
}

#[test]
fn empty_run_still_reports_and_tests_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SyntheticSpec {
        variants: vec![],
        oracle: false,
        ..SyntheticSpec::default()
    };
    write_synthetic_run_with(dir.path(), 0, &spec).unwrap();
    let out = write_report(dir.path()).unwrap();
    assert!(out.figures.is_empty());
    assert!(out.findings.iter().all(|f| f.verdict == Verdict::NotTested));
    assert!(fs::metadata(&out.index_html).unwrap().len() > 0);
}

#[test]
fn missing_run_json_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let err = load_run(dir.path()).unwrap_err();
    assert!(matches!(&err, RunDirError::Io { path, .. } if path.ends_with("run.json")));
    fs::write(dir.path().join("run.json"), "{\"preset\": 3}").unwrap();
    let err = load_run(dir.path()).unwrap_err().to_string();
    assert!(
        err.contains("run.json") && err.contains("invalid JSON"),
        "{err}"
    );
}

#[test]
fn each_variant_has_its_colour_in_every_figure_it_appears_in() {
    // Every variant, those beyond the study included.
    let dir = tempfile::tempdir().unwrap();
    let spec = SyntheticSpec {
        variants: variants::VARIANTS
            .iter()
            .map(|v| v.id.to_string())
            .collect(),
        ..SyntheticSpec::default()
    };
    write_synthetic_run_with(dir.path(), 14, &spec).unwrap();
    let out = write_report(dir.path()).unwrap();
    let has_colour = |name: &str, rgb: (u8, u8, u8)| {
        let f = out.figures.iter().find(|f| f.name == name).unwrap();
        let img = image::open(&f.png).unwrap().to_rgb8();
        img.pixels()
            .filter(|p| p.0 == [rgb.0, rgb.1, rgb.2])
            .count()
            > 50
    };
    for v in variants::VARIANTS {
        let group = format!("sample_efficiency_{}_env_steps", v.group().slug());
        assert!(
            has_colour(&format!("learning_curve_{}", v.id), v.rgb),
            "{}",
            v.id
        );
        assert!(has_colour(&group, v.rgb), "{} in {group}", v.id);
        assert!(has_colour("final_states", v.rgb), "{} bar", v.id);
        assert!(
            has_colour("summary_normalized_performance", v.rgb),
            "{} in the summary",
            v.id
        );
    }
    // And not in the other group's plot.
    assert!(!has_colour(
        "sample_efficiency_rgb_env_steps",
        variants::VARIANTS[0].rgb
    ));
}

#[test]
fn null_floats_read_as_nan_and_do_not_break_the_report() {
    let dir = synthetic(15);
    let path = dir.path().join("rgb-wm/seed-0/metrics.jsonl");
    let text = fs::read_to_string(&path).unwrap();
    let mut lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // A diverged first generation: serde_json writes NaN as null.
    for key in [
        "mean_return",
        "ci95_low",
        "ci95_high",
        "best_return",
        "best_so_far_return",
    ] {
        lines[0][key] = serde_json::Value::Null;
    }
    lines[0]["best_normalized_performance"] = serde_json::Value::Null;
    lines[0]["best_so_far_normalized_performance"] = serde_json::Value::Null;
    lines[3]["candidate_returns"][0] = serde_json::Value::Null;
    write_lines(&path, &lines);
    let run = load_run(dir.path()).unwrap();
    let rec = &run.variant("rgb-wm").unwrap().seeds[0].records;
    assert!(rec[0].mean_return.is_nan() && rec[3].candidate_returns[0].is_nan());
    let a = analyse(&run, &ReportConfig::default());
    assert!(a.notes.iter().any(|n| n.contains("null/NaN")));
    let s = a.summary("rgb-wm").unwrap();
    assert!(s.best_norm.mean.is_finite() && s.best_return.mean.is_finite());
    let c = a.curves.iter().find(|c| c.info.id == "rgb-wm").unwrap();
    // Generation 0 is averaged over the one seed with a finite value.
    assert_eq!(c.best_so_far_return[0].value.n, 1);
    write_report(dir.path()).unwrap();

    // A missing field is still an error.
    lines[1].as_object_mut().unwrap().remove("env_steps");
    write_lines(&path, &lines);
    assert_bad_metrics_line(dir.path(), 2);
}

#[test]
fn write_report_uses_the_runs_own_report_settings() {
    let dir = synthetic(16);
    let path = dir.path().join("run.json");
    let mut meta: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    meta["config_toml"] = "[report]\nfigure_width_px = 640\nfigure_height_px = 480\n".into();
    fs::write(&path, meta.to_string()).unwrap();
    let size = |out: &ReportOutputs| {
        let f = out
            .figures
            .iter()
            .find(|f| f.name == "learning_curve_kp-wm")
            .unwrap();
        let png = image::open(&f.png).unwrap();
        (png.width(), png.height())
    };
    assert_eq!(size(&write_report(dir.path()).unwrap()), (640, 480));
    // Settings passed in win over the stored ones.
    let explicit = ReportConfig {
        figure_width_px: 800,
        ..ReportConfig::default()
    };
    let out = write_report_with(dir.path(), &explicit).unwrap();
    assert_eq!(size(&out), (800, explicit.figure_height_px));
    // A stored configuration that does not parse is an error naming the file and the key.
    meta["config_toml"] = "[report]\nfigure_widht_px = 640\n".into();
    fs::write(&path, meta.to_string()).unwrap();
    let err = write_report(dir.path()).unwrap_err().to_string();
    assert!(
        err.contains("run.json") && err.contains("figure_widht_px"),
        "{err}"
    );
}
