//! `clothwm train vae|mdrnn|controller` and `clothwm bench models --help` as a user runs them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn clothwm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_clothwm"))
        .args(args)
        .output()
        .expect("the clothwm binary runs")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("clothwm-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "clothwm failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

/// A failed run's stderr; asserts it failed cleanly (exit 1, an `error:` line, no panic).
fn failure(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.code(),
        Some(1),
        "expected a clean failure: {err}"
    );
    assert!(
        err.starts_with("error:") && !err.contains("panicked"),
        "{err}"
    );
    err
}

/// Six smoke-preset rollouts in `dir/data`.
fn smoke_data(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    json(&clothwm(&[
        "collect",
        "--preset",
        "smoke",
        "--rollouts",
        "6",
        "--out",
        s(&data),
        "--json",
    ]));
    data
}

fn finite(v: &Value, key: &str) -> f64 {
    let x = v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("`{key}` missing in {v}"));
    assert!(x.is_finite(), "`{key}` = {x} in {v}");
    x
}

/// The MDN-RNN's summary metrics are all present and finite.
fn mdrnn_metrics_finite(v: &Value) {
    for key in [
        "train_nll",
        "test_nll",
        "baseline_nll",
        "test_mean_sq_error",
        "baseline_sq_error",
    ] {
        finite(v, key);
    }
}

#[test]
fn train_vae_writes_checkpoint_losses_and_reconstructions() {
    let dir = temp_dir("vae");
    let data = smoke_data(&dir);
    let out = dir.join("vae");
    let args = [
        "train",
        "vae",
        "--preset",
        "smoke",
        "--data",
        s(&data),
        "--out",
        s(&out),
        "--epochs",
        "1",
        "--json",
    ];
    let v = json(&clothwm(&args));
    for key in ["train_loss", "test_loss", "images_per_s"] {
        assert!(finite(&v, key) > 0.0, "`{key}` not positive in {v}");
    }
    assert_eq!(v["epochs"], 1);
    for f in ["vae.safetensors", "vae.json", "reconstructions.png"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let losses = std::fs::read_to_string(out.join("losses.csv")).unwrap();
    assert_eq!(losses.lines().count(), 2, "header + one epoch: {losses}");
    // A second run into the same directory must ask for --resume rather than overwrite.
    assert!(failure(&clothwm(&args)).contains("--resume"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn train_mdrnn_on_keypoints_reports_finite_nlls() {
    let dir = temp_dir("mdrnn");
    let data = smoke_data(&dir);
    let out = dir.join("mdrnn");
    let v = json(&clothwm(&[
        "train",
        "mdrnn",
        "--preset",
        "smoke",
        "--data",
        s(&data),
        "--state",
        "keypoints",
        "--out",
        s(&out),
        "--json",
    ]));
    mdrnn_metrics_finite(&v);
    assert!(out.join("mdrnn.safetensors").is_file());
    let st: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("standardizer.json")).unwrap())
            .unwrap();
    assert_eq!(
        st["mean"].as_array().unwrap().len(),
        v["state_dim"].as_u64().unwrap() as usize
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The rows of metrics.csv without the wall-time column.
fn rows_without_time(out: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let wall = header.iter().position(|h| *h == "wall_s").unwrap();
    lines
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != wall)
                .map(|(_, c)| c.to_string())
                .collect()
        })
        .collect()
}

fn column(rows: &[Vec<String>], out: &Path, name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let mut i = header.iter().position(|h| *h == name).unwrap();
    if i > header.iter().position(|h| *h == "wall_s").unwrap() {
        i -= 1;
    }
    rows.iter().map(|r| r[i].parse().unwrap()).collect()
}

/// `clothwm train controller --json` on the smoke preset's keypoints with λ = 4 and one
/// rollout per candidate, plus `extra` arguments (and `--resume` when asked).
fn train_controller(
    data: &Path,
    out: &Path,
    generations: &str,
    extra: &[&str],
    resume: bool,
) -> Value {
    let mut args = vec![
        "train",
        "controller",
        "--preset",
        "smoke",
        "--state",
        "keypoints",
        "--data",
        s(data),
        "--generations",
        generations,
        "--popsize",
        "4",
        "--rollouts-per-candidate",
        "1",
        "--out",
        s(out),
        "--json",
    ];
    args.extend_from_slice(extra);
    if resume {
        args.push("--resume");
    }
    json(&clothwm(&args))
}

#[test]
fn train_controller_is_monotone_thread_independent_and_resumes_exactly() {
    let dir = temp_dir("controller");
    let data = smoke_data(&dir);
    let run = |out: &Path, threads: &str, generations: &str, resume: bool| {
        let extra = ["--memory", "untrained", "--seed", "3", "--threads", threads];
        train_controller(&data, out, generations, &extra, resume)
    };
    let one = dir.join("t1");
    let v = run(&one, "1", "4", false);
    assert_eq!(v["generations"], 4);
    let rows = rows_without_time(&one);
    assert_eq!(rows.len(), 4);
    let best = column(&rows, &one, "best_so_far_return");
    assert!(
        best.windows(2).all(|w| w[1] >= w[0]),
        "best-so-far fell: {best:?}"
    );
    let cands = column(&rows, &one, "best_return");
    assert_eq!(best[0], cands[0]);
    assert!(best.iter().zip(&cands).all(|(b, c)| b >= c));
    assert_eq!(finite(&v, "best_return"), best[3]);
    let params: Value =
        serde_json::from_str(&std::fs::read_to_string(one.join("best.json")).unwrap()).unwrap();
    assert_eq!(
        params["params"].as_array().unwrap().len() as u64,
        v["param_count"].as_u64().unwrap()
    );

    let two = dir.join("t2");
    run(&two, "2", "4", false);
    assert_eq!(
        rows_without_time(&two),
        rows,
        "results depend on the thread count"
    );

    let part = dir.join("part");
    run(&part, "2", "2", false);
    assert_eq!(rows_without_time(&part).len(), 2);
    let v = run(&part, "2", "4", true);
    assert_eq!(v["generations_run"], 2);
    assert_eq!(rows_without_time(&part), rows, "a resumed search differs");
    let _ = std::fs::remove_dir_all(&dir);
}

/// With `study.max_restarts` a search that stops (here: stagnation after one generation
/// without an improvement of 1e9) restarts with λ doubled, keeps its best, and a resume
/// across a restart continues exactly.
#[test]
fn a_stalled_search_restarts_with_a_larger_population_and_resumes_exactly() {
    let dir = temp_dir("restarts");
    let data = smoke_data(&dir);
    let run = |out: &Path, generations: &str, resume: bool| {
        let extra = [
            "--seed",
            "2",
            "--set",
            "study.max_restarts=2",
            "--set",
            "cmaes.stop.stagnation_generations=1",
            "--set",
            "cmaes.stop.stagnation_tol=1e9",
        ];
        train_controller(&data, out, generations, &extra, resume)
    };
    let whole = dir.join("whole");
    let v = run(&whole, "7", false);
    assert_eq!(v["restarts"], 2);
    let lines: Vec<Value> = std::fs::read_to_string(whole.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let restarts: Vec<u64> = lines
        .iter()
        .map(|r| r["restarts"].as_u64().unwrap())
        .collect();
    let lambdas: Vec<usize> = lines
        .iter()
        .map(|r| r["candidate_returns"].as_array().unwrap().len())
        .collect();
    // Each run stops after its second generation; the third run has no restart left.
    assert_eq!(restarts, [0, 0, 1, 1, 2, 2, 2]);
    assert_eq!(lambdas, [4, 4, 8, 8, 16, 16, 16]);
    let best: Vec<f64> = lines
        .iter()
        .map(|r| r["best_so_far_return"].as_f64().unwrap())
        .collect();
    assert!(
        best.windows(2).all(|w| w[1] >= w[0]),
        "best-so-far fell: {best:?}"
    );
    let steps = lines.last().unwrap()["env_steps"].as_u64().unwrap();
    assert_eq!(v["env_steps"].as_u64().unwrap(), steps);

    let part = dir.join("part");
    run(&part, "3", false);
    run(&part, "7", true);
    assert_eq!(
        rows_without_time(&part),
        rows_without_time(&whole),
        "a search resumed after a restart differs"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A simulation that blows up (gravity near f32's limit, which validation accepts) is seen in
/// the study's metrics: each generation counts the non-finite positions its rollouts hit.
#[test]
fn a_blow_up_is_counted_in_the_controller_metrics() {
    let dir = temp_dir("blow-up");
    let data = smoke_data(&dir);
    let smoke = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.toml"),
    )
    .unwrap();
    let absurd = smoke.replacen(
        "[env.sim.solver]\n",
        "[env.sim.solver]\ngravity_mps2 = -3e38\nmax_speed_mps = 3e38\n",
        1,
    );
    assert_ne!(
        absurd, smoke,
        "the smoke preset has an [env.sim.solver] table"
    );
    let config = dir.join("absurd.toml");
    std::fs::write(&config, absurd).unwrap();
    let out = dir.join("c");
    json(&clothwm(&[
        "train",
        "controller",
        "--config",
        s(&config),
        "--state",
        "keypoints",
        "--memory",
        "none",
        "--data",
        s(&data),
        "--generations",
        "1",
        "--popsize",
        "2",
        "--rollouts-per-candidate",
        "1",
        "--out",
        s(&out),
        "--json",
    ]));
    let line = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    let record: Value = serde_json::from_str(line.trim()).unwrap();
    let count = record["non_finite_positions"].as_u64().unwrap();
    assert!(count > 0, "a blow-up went uncounted: {record}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A 64×64 RGB image subsampled to 32×32.
fn shrink(img: &[u8]) -> Vec<u8> {
    (0..32 * 32)
        .flat_map(|p| {
            let (y, x) = (p / 32 * 2, p % 32 * 2);
            img[(y * 64 + x) * 3..(y * 64 + x) * 3 + 3].to_vec()
        })
        .collect()
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = temp_dir("bad");
    let missing = dir.join("no-such-dataset");
    let err = failure(&clothwm(&[
        "train",
        "vae",
        "--preset",
        "smoke",
        "--data",
        s(&missing),
        "--out",
        s(&dir.join("v")),
    ]));
    assert!(
        err.contains("no-such-dataset") && err.contains("does not exist"),
        "{err}"
    );

    // An MDN-RNN directory where a VAE is expected.
    let data = smoke_data(&dir);
    let m = dir.join("m");
    json(&clothwm(&[
        "train",
        "mdrnn",
        "--preset",
        "smoke",
        "--data",
        s(&data),
        "--state",
        "keypoints",
        "--out",
        s(&m),
        "--json",
    ]));
    let err = failure(&clothwm(&[
        "train",
        "mdrnn",
        "--preset",
        "smoke",
        "--data",
        s(&data),
        "--state",
        &format!("vae:{}", s(&m)),
        "--out",
        s(&dir.join("m2")),
    ]));
    assert!(err.contains("vae.json") && err.contains("MDN-RNN"), "{err}");

    // A restart factor out of range, named before any generation runs.
    let out = dir.join("bad-factor");
    let err = failure(&clothwm(&[
        "train",
        "controller",
        "--preset",
        "smoke",
        "--state",
        "keypoints",
        "--data",
        s(&data),
        "--set",
        "study.restart_popsize_factor=NaN",
        "--out",
        s(&out),
    ]));
    assert!(err.contains("restart_popsize_factor"), "{err}");

    // A keypoint controller without anything to fit its standardizer on.
    let err = failure(&clothwm(&[
        "train",
        "controller",
        "--preset",
        "smoke",
        "--state",
        "keypoints",
        "--out",
        s(&dir.join("c")),
    ]));
    assert!(err.contains("--data"), "{err}");

    // 32×32 images: V takes 64×64 only.
    let small = dir.join("small");
    std::fs::create_dir_all(&small).unwrap();
    let mut r = dataset::Rollout::read_npz(data.join("rollout_000000.npz")).unwrap();
    r.initial_observation = shrink(&r.initial_observation);
    r.observations = r
        .observations
        .chunks(64 * 64 * 3)
        .flat_map(shrink)
        .collect();
    r.image_hw = [32, 32];
    let bad_file = small.join("rollout_000000.npz");
    r.write_npz(&bad_file).unwrap();
    let err = failure(&clothwm(&[
        "train",
        "vae",
        "--preset",
        "smoke",
        "--data",
        s(&small),
        "--out",
        s(&dir.join("v2")),
    ]));
    assert!(
        err.contains("rollout_000000.npz") && err.contains("64×64"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn help_explains_the_commands() {
    for cmd in [
        ["train", "vae"],
        ["train", "mdrnn"],
        ["train", "controller"],
        ["bench", "models"],
    ] {
        let out = clothwm(&[cmd[0], cmd[1], "--help"]);
        assert!(out.status.success());
        let text = String::from_utf8_lossy(&out.stdout);
        for flag in ["--device", "--json"] {
            assert!(text.contains(flag), "{cmd:?} --help lacks {flag}: {text}");
        }
    }
}

#[test]
fn vae_states_flow_into_mdrnn_and_controller() {
    let dir = temp_dir("vae-chain");
    let data = smoke_data(&dir);
    let (v, mv, mk) = (dir.join("v"), dir.join("mv"), dir.join("mk"));
    let vae = json(&clothwm(&[
        "train",
        "vae",
        "--preset",
        "smoke",
        "--data",
        s(&data),
        "--out",
        s(&v),
        "--json",
    ]));
    let vae_state = format!("vae:{}", s(&v));
    let m = json(&clothwm(&[
        "train",
        "mdrnn",
        "--preset",
        "smoke",
        "--data",
        s(&data),
        "--state",
        &vae_state,
        "--out",
        s(&mv),
        "--json",
    ]));
    mdrnn_metrics_finite(&m);
    let sidecar: Value =
        serde_json::from_str(&std::fs::read_to_string(v.join("vae.json")).unwrap()).unwrap();
    assert_eq!(m["state_dim"], sidecar["arch"]["latent_dim"], "{vae}");
    let c = json(&clothwm(&[
        "train",
        "controller",
        "--preset",
        "smoke",
        "--state",
        &vae_state,
        "--memory",
        &format!("mdrnn:{}", s(&mv)),
        "--generations",
        "1",
        "--popsize",
        "2",
        "--out",
        s(&dir.join("c")),
        "--json",
    ]));
    finite(&c, "best_return");
    // An MDN-RNN trained on keypoints cannot serve a VAE-state controller.
    json(&clothwm(&[
        "train",
        "mdrnn",
        "--preset",
        "smoke",
        "--data",
        s(&data),
        "--state",
        "keypoints",
        "--out",
        s(&mk),
        "--json",
    ]));
    let err = failure(&clothwm(&[
        "train",
        "controller",
        "--preset",
        "smoke",
        "--state",
        &vae_state,
        "--memory",
        &format!("mdrnn:{}", s(&mk)),
        "--out",
        s(&dir.join("c2")),
    ]));
    assert!(
        err.contains("state_source.json") && err.contains("Keypoints"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
