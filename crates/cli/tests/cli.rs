//! The `clothwm` binary as a user runs it.

mod common;

use common::{clothwm, json};

#[test]
fn rollout_json_reports_the_episode() {
    let out = clothwm(&[
        "env", "rollout", "--policy", "scripted", "--preset", "quick", "--json",
    ]);
    let v = json(&out);
    for key in [
        "policy",
        "seed",
        "particles",
        "steps",
        "return",
        "final_performance",
        "final_normalized_performance",
        "max_normalized_performance",
        "state_hash",
        "non_finite_positions",
    ] {
        assert!(v.get(key).is_some(), "missing `{key}` in {v}");
    }
    assert_eq!(v["policy"], "scripted");
    assert_eq!(v["non_finite_positions"], 0, "{v}");
    assert_eq!(v["steps"], 50, "the quick preset's horizon");
    assert!(
        v["final_normalized_performance"].as_f64().unwrap() >= 0.8,
        "{v}"
    );
}

#[test]
fn rollout_is_deterministic_across_runs_and_thread_counts() {
    let hash = |threads: &str| {
        let out = clothwm(&[
            "env",
            "rollout",
            "--policy",
            "random",
            "--seed",
            "5",
            "--preset",
            "smoke",
            "--threads",
            threads,
            "--json",
        ]);
        json(&out)["state_hash"].as_str().unwrap().to_string()
    };
    let one = hash("1");
    assert_eq!(one.len(), 16);
    assert_eq!(one, hash("1"));
    assert_eq!(one, hash("2"));
}

#[test]
fn cloth_flag_sets_the_resolution() {
    let v = json(&clothwm(&[
        "env", "rollout", "--policy", "zero", "--preset", "smoke", "--cloth", "12x7", "--json",
    ]));
    assert_eq!(v["particles"], 84);
}

#[test]
fn bench_prints_throughput() {
    let v = json(&clothwm(&[
        "env",
        "bench",
        "--preset",
        "smoke",
        "--steps",
        "10",
        "--threads",
        "1",
        "--repeats",
        "2",
        "--json",
    ]));
    for key in [
        "particles",
        "threads",
        "env_steps_per_s",
        "frames_per_s",
        "ns_per_particle_substep",
    ] {
        assert!(v[key].as_f64().is_some_and(|x| x > 0.0), "`{key}` in {v}");
    }
    assert_eq!(v["threads"], 1);
    assert_eq!(v["repeats"], 2);
    // The figures are the fastest run's.
    let runs: Vec<f64> = v["env_steps_per_s_runs"]
        .as_array()
        .expect("runs")
        .iter()
        .map(|r| r.as_f64().unwrap())
        .collect();
    assert_eq!(runs.len(), 2);
    let best = runs.iter().copied().fold(0.0, f64::max);
    let reported = v["env_steps_per_s"].as_f64().unwrap();
    assert!(
        (reported - best).abs() <= 1e-9 * best,
        "{reported} vs {runs:?}"
    );
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = std::env::temp_dir().join(format!("clothwm-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let typo = dir.join("typo.toml");
    std::fs::write(&typo, "[env]\nhorizn = 3\n").unwrap();
    let cases: [(&[&str], &str); 7] = [
        (
            &["env", "rollout", "--config", typo.to_str().unwrap()],
            "horizn",
        ),
        (
            &["env", "rollout", "--config", "/no/such/file.toml"],
            "/no/such/file.toml",
        ),
        (
            &["env", "rollout", "--preset", "fastest"],
            "unknown preset `fastest`",
        ),
        (
            &["env", "rollout", "--policy", "clever"],
            "unknown policy `clever`",
        ),
        (
            &["env", "rollout", "--cloth", "1x9"],
            "at least 2 particles",
        ),
        (
            &["config", "--preset", "quick", "--set", "cmaes.sigma0=nan"],
            "sigma0 = NaN must be positive and finite",
        ),
        (
            &["config", "--set", "study.seeds=0"],
            "study.seeds must be at least 1",
        ),
    ];
    for (args, expected) in cases {
        let out = clothwm(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(err.contains(expected), "{args:?}: stderr was {err}");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_command_explains_itself() {
    for args in [
        &["--help"][..],
        &["env", "--help"],
        &["env", "rollout", "--help"],
        &["env", "bench", "--help"],
        &["env", "soak", "--help"],
    ] {
        let out = clothwm(args);
        assert!(out.status.success(), "{args:?}");
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("Usage"),
            "{args:?}"
        );
    }
}

#[test]
fn soak_reports_what_a_blow_up_would_leave() {
    let soak = |extra: &[&str]| {
        let args = [
            &[
                "env",
                "soak",
                "--steps",
                "40",
                "--seed",
                "2",
                "--cloth",
                "12x8",
                "--threads",
                "2",
            ][..],
            extra,
        ]
        .concat();
        clothwm(&args)
    };
    let v = json(&soak(&["--json"]));
    for key in [
        "steps",
        "episodes",
        "frames",
        "non_finite_positions",
        "max_particle_speed_mps",
        "max_edge_strain",
        "edge_strain_quantile",
        "overstretched_frame_fraction",
        "both_holding_fraction",
        "steps_per_s",
    ] {
        assert!(v.get(key).is_some(), "missing `{key}` in {v}");
    }
    assert_eq!(v["steps"], 40);
    assert_eq!(v["non_finite_positions"], 0, "{v}");
    assert_eq!(v["overstretch_ratio"], 2.0);
    assert_eq!(v["strain_quantile"], 0.999);
    let policies = v["policies"].as_array().expect("per-policy figures");
    let names: Vec<&str> = policies
        .iter()
        .map(|p| p["policy"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["random", "brownian"]);
    for p in policies {
        assert_eq!(p["steps"], 20, "{p}");
        assert_eq!(p["non_finite_positions"], 0, "{p}");
        assert!(p["max_particle_speed_mps"].as_f64().unwrap() > 0.0, "{p}");
    }
    // The frames' median largest strain as the threshold: at most about half the frames over it
    // (the ratio goes through an f32 near 1, which may move it past a neighbour).
    let median = json(&soak(&["--json", "--strain-quantile", "0.5"]))["edge_strain_quantile"]
        .as_f64()
        .unwrap();
    let ratio = format!("{}", 1.0 + median);
    let v = json(&soak(&["--json", "--overstretch-ratio", &ratio]));
    let fraction = v["overstretched_frame_fraction"].as_f64().unwrap();
    assert!(fraction > 0.0 && fraction <= 0.51, "{v}");
    assert!(v["edge_strain_quantile"].as_f64() <= v["max_edge_strain"].as_f64());

    let text = soak(&[]);
    assert!(text.status.success());
    let text = String::from_utf8_lossy(&text.stdout);
    for column in ["max strain", "strain q0.999", "over 2× rest", "brownian"] {
        assert!(text.contains(column), "{column} missing from {text}");
    }
    let out = clothwm(&["env", "soak", "--steps", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--steps must be at least 1"));
    let out = soak(&["--overstretch-ratio", "0.5"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--overstretch-ratio"));
}

/// A build without the `mpi` feature launched on several ranks would have every rank run
/// the whole study into one directory: it refuses, before any work, and says how to build.
#[cfg(not(feature = "mpi"))]
#[test]
fn a_build_without_mpi_refuses_a_launch_on_several_ranks() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_clothwm"))
        .args(["experiment", "--preset", "smoke", "--out"])
        .arg(&out)
        .env("OMPI_COMM_WORLD_SIZE", "4")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("launched on 4 MPI ranks"), "{err}");
    assert!(err.contains("--features mpi"), "{err}");
    assert!(!out.exists(), "no work before the check");
}
