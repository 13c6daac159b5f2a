//! `clothwm experiment` end to end on the smoke preset, as a user runs it.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::clothwm;
use serde_json::Value;

const VARIANTS: [&str; 7] = [
    "kp-wm",
    "rgb-wm",
    "kp-rnn-untrained",
    "rgb-rnn-untrained",
    "kp-only",
    "vae-only",
    "cnn",
];

fn temp_dir(name: &str) -> PathBuf {
    common::fresh_path(name)
}

fn metrics(run: &Path, variant: &str) -> Vec<Value> {
    json_lines(run, variant, "metrics.jsonl")
}

fn evals(run: &Path, variant: &str) -> Vec<Value> {
    json_lines(run, variant, "eval.jsonl")
}

fn json_lines(run: &Path, variant: &str, file: &str) -> Vec<Value> {
    common::json_lines(&run.join(variant).join("seed-0").join(file))
}

/// The metrics without wall-clock fields, for comparing runs.
fn without_time(mut rows: Vec<Value>) -> Vec<Value> {
    for r in &mut rows {
        r.as_object_mut().unwrap().remove("wall_s");
    }
    rows
}

/// Asserts that the run `resumed` (into `part`) succeeded and that its `variants` wrote
/// what the uninterrupted run into `out` wrote, wall times aside.
fn assert_resumed_as_uninterrupted(resumed: &Output, out: &Path, part: &Path, variants: &[&str]) {
    common::assert_success(resumed);
    for v in variants {
        assert_eq!(
            without_time(metrics(out, v)),
            without_time(metrics(part, v)),
            "{v}"
        );
        assert_eq!(evals(out, v), evals(part, v), "{v}");
    }
}

/// The plans `clothwm experiment --preset smoke --plan --json` prints with `extra`.
fn smoke_plans(extra: &[&str]) -> Value {
    common::json(&clothwm(
        &[
            &["experiment", "--preset", "smoke", "--plan", "--json"][..],
            extra,
        ]
        .concat(),
    ))
}

/// The smoke study with `args`, stopped after `generations` generations (which fails).
fn run_smoke_stopped(out: &Path, args: &[&str], generations: &str) -> Output {
    let stopped = run_smoke(
        out,
        &[args, &["--stop-after-generations", generations]].concat(),
    );
    assert!(!stopped.status.success(), "stopping early is a failure");
    stopped
}

fn run_smoke(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "experiment",
        "--preset",
        "smoke",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    clothwm(&args)
}

/// What the plan (`--plan --json`, with the run's arguments `extra`) predicts for each of
/// `variants` is what the run in `out` recorded: its generations, and its real env steps
/// (the last line of its metrics).
fn assert_the_plan_predicted(out: &Path, extra: &[&str], variants: &[&str]) {
    let plans = smoke_plans(extra);
    let stages = plans[0]["stages"].as_array().unwrap();
    for v in variants {
        let stage = stages.iter().find(|s| s["name"] == *v).unwrap();
        let planned =
            stage["data_env_steps"].as_u64().unwrap() + stage["env_steps"].as_u64().unwrap();
        let rows = metrics(out, v);
        assert_eq!(
            rows.last().unwrap()["env_steps"].as_u64(),
            Some(planned),
            "{v}: the plan's real env steps"
        );
        assert_eq!(
            stage["generations"].as_u64(),
            Some(rows.len() as u64),
            "{v}: the plan's generations"
        );
    }
}

#[test]
fn smoke_study_writes_a_consistent_report_and_resumes_exactly() {
    let out = temp_dir("smoke");
    let done = run_smoke(&out, &["--json"]);
    assert!(
        done.status.success(),
        "experiment failed: {}",
        String::from_utf8_lossy(&done.stderr)
    );
    let summary: Value = serde_json::from_slice(&done.stdout).expect("JSON summary");
    assert!(
        summary["report_html"]
            .as_str()
            .unwrap()
            .ends_with("index.html")
    );

    // The report and every figure exist.
    let report = out.join("report");
    let mut files = vec![
        "report.md".to_string(),
        "index.html".into(),
        "final_states.png".into(),
        "final_states.svg".into(),
    ];
    for group in ["kp", "rgb"] {
        for axis in ["generations", "env_steps"] {
            files.push(format!("sample_efficiency_{group}_{axis}.png"));
            files.push(format!("sample_efficiency_{group}_{axis}.svg"));
        }
    }
    for v in VARIANTS {
        files.push(format!("learning_curve_{v}.png"));
        files.push(format!("learning_curve_{v}.svg"));
    }
    for f in &files {
        let len = std::fs::metadata(report.join(f))
            .map(|m| m.len())
            .unwrap_or(0);
        assert!(len > 0, "{f} is missing or empty");
    }
    let html = std::fs::read_to_string(report.join("index.html")).unwrap();
    assert!(
        !html.contains("src=\"http"),
        "the page must be self-contained"
    );
    for v in VARIANTS {
        assert!(html.contains(v), "{v} missing from the page");
        let best = out.join(v).join("seed-0/best");
        assert!(
            best.join("final.png").exists() && best.join("rollout.gif").exists(),
            "{v}"
        );
    }

    // Metrics are finite and consistent.
    let config: Value = {
        let text = std::fs::read_to_string(out.join("run.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    assert_eq!(config["preset"], "smoke");
    let (popsize, rollouts, horizon) = (3u64, 1u64, 16u64); // configs/smoke.toml
    let random_steps = 6 * horizon;
    for v in VARIANTS {
        let rows = metrics(&out, v);
        assert_eq!(
            rows.len(),
            4,
            "{v}: 2 iterations (or loops) × 2 generations"
        );
        let mut best = f64::NEG_INFINITY;
        let mut steps = if v == "cnn" { 0 } else { random_steps };
        for r in &rows {
            for key in [
                "mean_return",
                "best_return",
                "best_so_far_return",
                "best_so_far_normalized_performance",
            ] {
                assert!(
                    r[key].as_f64().is_some_and(f64::is_finite),
                    "{v}: {key} in {r}"
                );
            }
            let b = r["best_so_far_return"].as_f64().unwrap();
            assert!(b >= best, "{v}: best so far decreased");
            assert!(b >= r["best_return"].as_f64().unwrap());
            best = b;
            steps += popsize * rollouts * horizon;
            assert_eq!(
                r["env_steps"].as_u64(),
                Some(steps),
                "{v}: env steps do not add up"
            );
            assert_eq!(
                r["candidate_returns"].as_array().unwrap().len(),
                popsize as usize
            );
            assert_eq!(
                r["non_finite_positions"].as_u64(),
                Some(0),
                "{v}: the simulation blew up"
            );
        }
    }

    assert_the_plan_predicted(&out, &[], &VARIANTS);

    // The machine-readable summary: every variant, three findings with a verdict.
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["preset"], "smoke");
    for v in VARIANTS {
        let last = metrics(&out, v).last().unwrap()["best_so_far_normalized_performance"]
            .as_f64()
            .unwrap();
        let best = &summary["variants"][v]["best_normalized_performance"];
        assert_eq!(best["per_seed"][0].as_f64(), Some(last), "{v}: {best}");
        assert!(summary["variants"][v]["heldout_normalized_performance"]["mean"].is_number());
    }
    let verdicts: Vec<&str> = summary["findings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["verdict"].as_str().unwrap())
        .collect();
    assert_eq!(verdicts.len(), 3);
    assert!(
        verdicts
            .iter()
            .all(|v| ["supported", "not supported", "inconclusive"].contains(v))
    );

    // The held-out evaluation: best and mean after each iteration, on configs/smoke.toml's
    // 2 held-out cloths, at the env steps of the iteration's last generation.
    for v in VARIANTS {
        let rows = evals(&out, v);
        let steps = metrics(&out, v);
        assert_eq!(rows.len(), 4, "{v}: 2 iterations × (best, mean)");
        for (i, r) in rows.iter().enumerate() {
            assert_eq!(r["iteration"].as_u64(), Some(i as u64 / 2), "{v}: {r}");
            let controller = if i % 2 == 0 { "best" } else { "mean" };
            assert_eq!(r["controller"], controller, "{v}: {r}");
            assert_eq!(
                r["env_steps"],
                steps[2 * (i / 2) + 1]["env_steps"],
                "{v}: {r}"
            );
            let per: Vec<f64> = r["heldout_normalized_performances"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().expect("finite"))
                .collect();
            assert_eq!(per.len(), 2, "{v}: {r}");
            let mean = r["heldout_normalized_performance"].as_f64().unwrap();
            assert!((mean - (per[0] + per[1]) / 2.0).abs() < 1e-12, "{v}: {r}");
            assert!(r["train_start_normalized_performance"].as_f64().is_some());
        }
    }

    // Interrupted after 9 generations and resumed: the same metrics, generation for generation,
    // with two and then three (variant, seed) runs trained at once.
    let part = temp_dir("smoke-resume");
    let stopped = run_smoke(
        &part,
        &["--stop-after-generations", "9", "--parallel-runs", "2"],
    );
    assert!(!stopped.status.success());
    assert!(String::from_utf8_lossy(&stopped.stderr).contains("--resume"));
    let refused = run_smoke(&part, &[]);
    assert!(String::from_utf8_lossy(&refused.stderr).contains("already holds a run"));
    let resumed = run_smoke(&part, &["--resume", "--parallel-runs", "3"]);
    assert_resumed_as_uninterrupted(&resumed, &out, &part, &VARIANTS);
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&part);
}

#[test]
fn bad_study_arguments_fail_before_any_work() {
    let out = temp_dir("bad-args");
    let typo = std::env::temp_dir().join(format!("clothwm-typo-{}.toml", std::process::id()));
    std::fs::write(&typo, "[study]\niteratons = 3\n").unwrap();
    // (arguments after `--preset smoke`, what the error says)
    let smoke_cases: [(&[&str], &str); 16] = [
        (&["--variants", "kp-wm,rgb-vm"], "unknown variant `rgb-vm`"),
        (&["--cloth", "1x4"], "at least 2 particles"),
        (&["--cloth", "big"], "write it as NXxNZ"),
        (&["--sweep", "cmaes.popsiz=3,4"], "popsiz"),
        (&["--sweep", "cmaes.popsize"], "KEY=VALUE"),
        (&["--sweep", "cmaes.popsize=3,,4"], "empty value"),
        (&["--set", "study.seeds=many"], "seeds"),
        (
            &["--set", "study.restart_popsize_factor=0"],
            "restart_popsize_factor must be between 1 and 16, got 0",
        ),
        (&["--device", "tpu"], "device 'tpu': unknown device"),
        (
            &["--set", "dream.temperature=-1"],
            "dream.temperature must be finite and >= 0, got -1",
        ),
        (
            &["--set", "policy.cem.population=0"],
            "policy.cem: horizon, population and iterations must be at least 1",
        ),
        (&["--sweep", "study.device=cpu,wgpu:7"], "device 'wgpu:7'"),
        // Refused when the config is loaded, not after the plan's calibration or the
        // random data.
        (
            &["--set", "cmaes.sigma0=nan"],
            "setting cmaes.sigma0=nan: cmaes: invalid config: sigma0 = NaN must be positive and finite",
        ),
        (
            &["--set", "cmaes.popsize=1"],
            "popsize = 1 must be at least 2",
        ),
        (
            &["--plan", "--seeds", "0"],
            "the number of seeds (--seeds, or study.seeds) must be at least 1",
        ),
        (&["--sweep", "cmaes.sigma0=0.5,nan"], "sigma0 = NaN"),
    ];
    let cases = smoke_cases
        .iter()
        .map(|(extra, expected)| ([&["--preset", "smoke"][..], extra].concat(), *expected))
        .chain([
            (vec!["--preset", "huge"], "unknown preset `huge`"),
            (vec!["--config", typo.to_str().unwrap()], "iteratons"),
        ]);
    for (extra, expected) in cases {
        let mut args = vec!["experiment", "--out", out.to_str().unwrap()];
        args.extend(extra);
        let o = clothwm(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(expected),
            "{args:?}: {err}"
        );
        assert!(!out.exists(), "{args:?} started work");
    }
    let _ = std::fs::remove_file(&typo);
}

#[test]
fn sweep_runs_each_value_plans_exactly_and_resumes() {
    // A budget of 200 real env steps: the 96 random-data steps, then generations of
    // λ × 16 steps until it is reached (3 of λ = 3, 2 of λ = 4; the preset runs 4).
    let sweep = [
        "--variants",
        "kp-only",
        "--sweep",
        "cmaes.popsize=3,4",
        "--set",
        "study.max_env_steps=200",
    ];
    // The plan, without training.
    let plans = smoke_plans(&sweep[..]);
    assert_eq!(
        plans.as_array().map(Vec::len),
        Some(2),
        "one plan per value"
    );

    let full = temp_dir("sweep");
    let done = run_smoke(&full, &sweep);
    common::assert_success(&done);
    for (i, lambda) in [3usize, 4].into_iter().enumerate() {
        let run = full.join(format!("cmaes.popsize={lambda}"));
        let rows = metrics(&run, "kp-only");
        assert!(
            rows.iter()
                .all(|r| r["candidate_returns"].as_array().unwrap().len() == lambda)
        );
        assert_eq!(
            rows.len(),
            [3, 2][i],
            "λ = {lambda}: generations within the budget"
        );
        let before_last = rows[rows.len() - 2]["env_steps"].as_u64().unwrap();
        assert!(before_last < 200 && rows.last().unwrap()["env_steps"].as_u64() >= Some(200));
        assert_eq!(
            evals(&run, "kp-only").len(),
            [4, 2][i],
            "one evaluation per loop begun"
        );
        // The plan's real env steps are the run's: random data plus the search.
        let stages = plans[i]["stages"].as_array().unwrap();
        let planned: u64 = stages
            .iter()
            .filter(|s| s["name"] == "random data" || s["name"] == "kp-only")
            .map(|s| s["env_steps"].as_u64().unwrap())
            .sum();
        assert_eq!(rows.last().unwrap()["env_steps"].as_u64(), Some(planned));
        assert!(run.join("report/index.html").is_file());
    }
    let report = full.join("report");
    assert!(report.join("sweep_kp-only.png").is_file());
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("| 3 |") && md.contains("| 4 |"), "{md}");
    assert!(
        md.contains("held-out (best C, end) | held-out (CMA-ES mean, end)"),
        "both held-out scores, the findings' beside the best's: {md}"
    );
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["sweep"]["key"], "cmaes.popsize");
    assert_eq!(summary["sweep"]["values"], serde_json::json!(["3", "4"]));
    for lambda in ["3", "4"] {
        let best =
            &summary["sweep"]["runs"][lambda]["variants"]["kp-only"]["best_normalized_performance"];
        let run = full.join(format!("cmaes.popsize={lambda}"));
        let last = metrics(&run, "kp-only").last().unwrap()["best_so_far_normalized_performance"]
            .as_f64()
            .unwrap();
        assert_eq!(best["per_seed"][0].as_f64(), Some(last), "{lambda}: {best}");
    }

    // Interrupted in the second value, refused without --resume, then resumed: the same.
    let part = temp_dir("sweep-resume");
    let stopped = run_smoke(
        &part,
        &[&sweep[..], &["--stop-after-generations", "4"]].concat(),
    );
    assert!(!stopped.status.success());
    let refused = run_smoke(&part, &sweep);
    assert!(String::from_utf8_lossy(&refused.stderr).contains("already holds a sweep"));
    let other = run_smoke(
        &part,
        &[
            "--variants",
            "kp-only",
            "--sweep",
            "cmaes.popsize=3,5",
            "--resume",
        ],
    );
    assert!(String::from_utf8_lossy(&other.stderr).contains("holds a sweep of"));
    let resumed = run_smoke(&part, &[&sweep[..], &["--resume"]].concat());
    common::assert_success(&resumed);
    for lambda in [3, 4] {
        let dir = format!("cmaes.popsize={lambda}");
        assert_eq!(
            without_time(metrics(&full.join(&dir), "kp-only")),
            without_time(metrics(&part.join(&dir), "kp-only")),
            "{dir}"
        );
        assert_eq!(
            evals(&full.join(&dir), "kp-only"),
            evals(&part.join(&dir), "kp-only")
        );
    }
    let _ = std::fs::remove_dir_all(&full);
    let _ = std::fs::remove_dir_all(&part);
}

/// The variants beyond the study on the smoke preset: real env steps only where the real
/// env ran, steps inside M counted apart, M's open-loop errors and the CEM oracle written,
/// the report's section present, and a resumed run (on one thread) equal to an
/// uninterrupted one.
#[test]
fn smoke_beyond_variants_count_real_and_model_steps_and_resume_exactly() {
    let out = temp_dir("smoke-beyond");
    let done = run_smoke(&out, &["--variants", "beyond"]);
    assert!(
        done.status.success(),
        "experiment failed: {}",
        String::from_utf8_lossy(&done.stderr)
    );
    // configs/smoke.toml: horizon 16, 6 random rollouts, λ = 3; [dream] 2 iterations × 3
    // generations, a real rollout every 2 (and at each iteration's last); [plan] 2 × 2
    // episodes; [policy.cem] 2 refits × 6 sequences × 3 steps.
    let (horizon, random) = (16u64, 6 * 16u64);
    let cem: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("cem_oracle.json")).unwrap())
            .unwrap();
    assert!(
        cem["normalized_performance"]
            .as_f64()
            .is_some_and(f64::is_finite)
    );
    // 14 plans of 3 steps, then 2 and 1: 2 × 6 × 45 simulated steps over 16 real ones.
    assert_eq!(cem["sim_steps_per_step"].as_f64(), Some(540.0 / 16.0));
    assert!(out.join("cem_oracle/final.png").exists());

    for v in ["kp-dream", "rgb-dream"] {
        let rows = metrics(&out, v);
        assert_eq!(rows.len(), 6, "{v}: 2 iterations × 3 generations");
        let real_at = [0, 2, 3, 5];
        let mut steps = random;
        let mut model = 0;
        for (g, r) in rows.iter().enumerate() {
            let real = real_at.contains(&g);
            if real {
                steps += horizon;
            }
            assert_eq!(r["env_steps"].as_u64(), Some(steps), "{v} gen {g}: {r}");
            assert_eq!(r["dream_return"].is_number(), real, "{v} gen {g}: {r}");
            let m = r["model_steps"].as_u64().unwrap();
            assert!(
                m > model && m <= model + 3 * 2 * horizon,
                "{v} gen {g}: {r}"
            );
            model = m;
            assert_eq!(r["candidate_returns"].as_array().unwrap().len(), 3);
        }
        assert_eq!(evals(&out, v).len(), 4, "{v}: 2 iterations × (best, mean)");
    }
    let rows = metrics(&out, "kp-plan");
    assert_eq!(rows.len(), 4, "kp-plan: 2 iterations × 2 episodes");
    for (g, r) in rows.iter().enumerate() {
        assert_eq!(
            r["env_steps"].as_u64(),
            Some(random + (g as u64 + 1) * horizon)
        );
        assert_eq!(r["model_steps"].as_u64(), Some((g as u64 + 1) * 540), "{r}");
        assert_eq!(r["candidate_returns"].as_array().unwrap().len(), 1);
        assert!(r.get("dream_return").is_none());
    }
    assert_the_plan_predicted(
        &out,
        &["--variants", "beyond"],
        &["kp-dream", "rgb-dream", "kp-plan", "rgb-plan"],
    );
    let plan_evals = evals(&out, "kp-plan");
    assert_eq!(
        plan_evals.len(),
        2,
        "kp-plan: one planner evaluation per iteration"
    );
    assert!(plan_evals.iter().all(|e| e["controller"] == "best"));
    for v in ["kp-dream", "rgb-dream", "kp-plan"] {
        for it in ["iter-00", "iter-01"] {
            let path = out
                .join(v)
                .join("seed-0/models")
                .join(it)
                .join("mdrnn/open_loop.json");
            let record: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap())
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            // 16-step episodes: the 20-step prediction has no window and is left out.
            let ks: Vec<u64> = record["errors"]
                .as_array()
                .unwrap()
                .iter()
                .map(|e| e["k"].as_u64().unwrap())
                .collect();
            assert_eq!(ks, [1, 5], "{}", path.display());
        }
    }
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/summary.json")).unwrap())
            .unwrap();
    assert_eq!(
        summary["cem_oracle"]["normalized_performance"],
        cem["normalized_performance"]
    );
    for v in ["kp-dream", "rgb-dream", "kp-plan", "rgb-plan"] {
        assert!(summary["variants"][v]["best_normalized_performance"]["mean"].is_number());
    }
    let md = std::fs::read_to_string(out.join("report/report.md")).unwrap();
    for section in [
        "Beyond the study: M as a model",
        "The dream against reality",
        "open-loop predictions",
        "CEM dynamics oracle",
    ] {
        assert!(md.contains(section), "report.md lacks {section}");
    }

    let part = temp_dir("smoke-beyond-resume");
    let args = ["--variants", "beyond", "--threads", "1"];
    run_smoke_stopped(&part, &args, "8");
    let resumed = run_smoke(&part, &[&args[..], &["--resume"]].concat());
    assert_resumed_as_uninterrupted(
        &resumed,
        &out,
        &part,
        &["kp-dream", "rgb-dream", "kp-plan", "rgb-plan"],
    );
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&part);
}

#[test]
fn until_decided_adds_seeds_only_where_a_pair_is_undecided_and_resumes() {
    let out = temp_dir("until-decided");
    let args = [
        "--variants",
        "kp-only,cnn",
        "--seeds",
        "2",
        "--until-decided",
        "--max-seeds",
        "3",
        "--seeds-per-round",
        "1",
    ];
    let first = run_smoke(&out, &args);
    let stderr = String::from_utf8_lossy(&first.stderr);
    assert!(first.status.success(), "{stderr}");
    let seed_dirs = |variant: &str| {
        std::fs::read_dir(out.join(variant))
            .unwrap()
            .filter(|e| {
                let name = e.as_ref().unwrap().file_name();
                name.to_string_lossy().starts_with("seed-")
            })
            .count()
    };
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/summary.json")).unwrap())
            .unwrap();
    // Findings 1 and 2 compare kp-only with cnn (finding 3 is not tested here). A variant
    // got the third seed exactly when the pair was still inconclusive at two, and a verdict
    // still inconclusive at the end rests on the most seeds allowed.
    let findings = summary["findings"].as_array().unwrap();
    assert_eq!(findings[2]["verdict"], "not tested");
    let (kp, cnn) = (seed_dirs("kp-only"), seed_dirs("cnn"));
    assert_eq!(kp, cnn, "both variants of the one pair get the same seeds");
    assert!(kp == 2 || kp == 3, "{kp} seeds");
    for f in &findings[..2] {
        assert_eq!(f["judged_on"], "heldout");
        assert_eq!(f["seeds"]["kp-only"].as_u64(), Some(kp as u64), "{f}");
        if f["verdict"] == "inconclusive" {
            assert_eq!(kp, 3, "an undecided pair below --max-seeds: {f}");
        }
    }
    let decided = findings[..2].iter().all(|f| f["verdict"] != "inconclusive");
    let line = if decided {
        "every finding decided"
    } else {
        "--max-seeds 3 reached"
    };
    assert!(stderr.contains(line), "{stderr}");
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    let seeds: Vec<u64> = (0..kp as u64).collect();
    assert_eq!(meta["seeds"], serde_json::json!(seeds));
    assert_eq!(meta["variants"], serde_json::json!(["kp-only", "cnn"]));

    // The same command resumed finds every round done.
    let again = run_smoke(&out, &[&args[..], &["--resume", "--json"]].concat());
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let printed: Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(printed["generations_run"], 0);

    // The same, chosen by the config (as the `decide` preset does): the same run.
    let by_config = temp_dir("until-decided-config");
    let set = [
        "--seeds",
        "2",
        "--set",
        "study.variants=\"kp-only,cnn\"",
        "--set",
        "study.until_decided.enabled=true",
        "--set",
        "study.until_decided.max_seeds=3",
        "--set",
        "study.until_decided.seeds_per_round=1",
    ];
    let same = run_smoke(&by_config, &set);
    assert!(
        same.status.success(),
        "{}",
        String::from_utf8_lossy(&same.stderr)
    );
    let meta_of = |dir: &Path| -> Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap()
    };
    let config_meta = meta_of(&by_config);
    assert_eq!(config_meta["seeds"], meta["seeds"]);
    assert_eq!(config_meta["variants"], meta["variants"]);
    let summary_of = |dir: &Path| -> Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("report/summary.json")).unwrap())
            .unwrap()
    };
    assert_eq!(summary_of(&by_config)["findings"], summary["findings"]);
    let _ = std::fs::remove_dir_all(&by_config);

    // Fewer seeds allowed than the run starts with: refused before any work.
    let bad = run_smoke(
        &temp_dir("until-decided-bad"),
        &["--seeds", "2", "--until-decided", "--max-seeds", "1"],
    );
    assert!(!bad.status.success());
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        stderr.contains("--max-seeds) 1 is below the 2 seeds"),
        "{stderr}"
    );
    // Deciding goes with one run, not a sweep, whether the flag or the config asks for it.
    for ask in ["--until-decided", "--set=study.until_decided.enabled=true"] {
        let bad = run_smoke(
            &temp_dir("until-decided-sweep"),
            &[ask, "--sweep", "cmaes.popsize=3,4"],
        );
        assert!(!bad.status.success());
        let stderr = String::from_utf8_lossy(&bad.stderr);
        assert!(
            stderr.contains("does not go with --sweep"),
            "{ask}: {stderr}"
        );
    }
}

#[test]
fn a_saved_search_that_does_not_fit_c_is_refused_on_resume_with_what_to_do() {
    // kp-wm's C reads [z, h] under the smoke preset's picker actions, kp-only's z alone: a
    // kp-only search in kp-wm's place is what a binary that gave C other inputs leaves.
    let out = temp_dir("misfit-state");
    let args = ["--variants", "kp-wm,kp-only", "--parallel-runs", "1"];
    run_smoke_stopped(&out, &args, "6");
    let seed = |v: &str| out.join(v).join("seed-0").join("state.json");
    std::fs::copy(seed("kp-only"), seed("kp-wm")).unwrap();
    let resumed = run_smoke(&out, &[&args[..], &["--resume"]].concat());
    assert!(!resumed.status.success());
    let err = String::from_utf8_lossy(&resumed.stderr);
    assert!(
        err.contains("kp-wm/seed-0/state.json")
            && err.contains("parameters but this variant's C has")
            && err.contains("start afresh"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&out);
}
