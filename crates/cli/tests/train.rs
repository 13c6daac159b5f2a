//! `clothwm train vae|mdrnn|controller|dynamics` and `clothwm bench models --help` as a user runs them.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{clothwm, failure, json, json_file, json_lines, s};
use serde_json::Value;

/// Epochs of M in the test that it learns: enough to beat a state-blind model on six smoke
/// rollouts, which one epoch of a handful of windows is not.
const MDRNN_EPOCHS: &str = "20";

/// How far below the state-blind Gaussian's held-out NLL (nats per dimension) M must land.
const NLL_MARGIN: f64 = 0.5;

fn temp_dir(name: &str) -> PathBuf {
    common::fresh_dir(&format!("train-{name}"))
}

/// `clothwm train KIND --preset smoke --out OUT`, with `--data DATA` when given, then `extra`.
fn train(kind: &str, data: Option<&Path>, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["train", kind, "--preset", "smoke", "--out", s(out)];
    if let Some(data) = data {
        args.extend(["--data", s(data)]);
    }
    args.extend_from_slice(extra);
    clothwm(&args)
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

/// `clothwm train mdrnn --json` on `data` with `--state STATE`, into `out`, plus `extra`.
fn train_mdrnn(data: &Path, state: &str, out: &Path, extra: &[&str]) -> Value {
    let args = [&["--state", state, "--json"][..], extra].concat();
    json(&train("mdrnn", Some(data), out, &args))
}

#[test]
fn train_vae_writes_checkpoint_losses_and_reconstructions() {
    let dir = temp_dir("vae");
    let data = smoke_data(&dir);
    let out = dir.join("vae");
    let args = ["--epochs", "1", "--json"];
    let v = json(&train("vae", Some(&data), &out, &args));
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
    assert!(failure(&train("vae", Some(&data), &out, &args)).contains("--resume"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Held-out NLL per dimension of the best state-blind model of M's targets: a diagonal
/// Gaussian with the mean and variance of the training episodes' next states. The targets
/// are those of M's windows (`seq_len` steps every `window_stride`) on M's split, as in M's
/// own evaluation.
fn unconditional_gaussian_nll(data: &Path, standardizer: &worldmodel::Standardizer) -> f64 {
    let config = study::Config::preset("smoke").unwrap();
    let (seq_len, stride) = (config.mdrnn.seq_len, config.mdrnn.window_stride);
    let mut paths: Vec<PathBuf> = std::fs::read_dir(data)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "npz"))
        .collect();
    paths.sort();
    let episodes: Vec<worldmodel::SequenceEpisode> = paths
        .iter()
        .map(|p| {
            let rollout = dataset::Rollout::read_npz(p).unwrap();
            worldmodel::SequenceEpisode::from_keypoints(&rollout, standardizer).unwrap()
        })
        .collect();
    let (train, test) = worldmodel::holdout_split(
        episodes.len(),
        config.study.holdout_fraction,
        config.mdrnn.seed,
    );
    let dim = standardizer.dim();
    // Every target (the state after a step) of the episodes' windows, as f64 rows.
    let targets = |idx: &[usize]| -> Vec<Vec<f64>> {
        let mut rows = Vec::new();
        for &e in idx {
            let states = &episodes[e].states;
            let steps = states.len() / dim - 1;
            let mut start = 0;
            while start + seq_len <= steps {
                for t in start + 1..=start + seq_len {
                    let row = &states[t * dim..(t + 1) * dim];
                    rows.push(row.iter().map(|&x| f64::from(x)).collect());
                }
                start += stride;
            }
        }
        rows
    };
    let (fit, held_out) = (targets(&train), targets(&test));
    assert!(!fit.is_empty() && !held_out.is_empty());
    let mut nll = 0.0;
    for d in 0..dim {
        let n = fit.len() as f64;
        let mean = fit.iter().map(|r| r[d]).sum::<f64>() / n;
        let var = (fit.iter().map(|r| (r[d] - mean).powi(2)).sum::<f64>() / n).max(1e-8);
        let log_norm = 0.5 * (2.0 * std::f64::consts::PI * var).ln();
        let sq: f64 = held_out.iter().map(|r| (r[d] - mean).powi(2)).sum();
        nll += log_norm + sq / (2.0 * var) / held_out.len() as f64;
    }
    nll / dim as f64
}

#[test]
fn m_on_keypoints_predicts_held_out_states_better_than_a_state_blind_gaussian() {
    let dir = temp_dir("mdrnn");
    let data = smoke_data(&dir);
    let out = dir.join("mdrnn");
    let v = train_mdrnn(&data, "keypoints", &out, &["--epochs", MDRNN_EPOCHS]);
    mdrnn_metrics_finite(&v);
    assert!(out.join("mdrnn.safetensors").is_file());
    let standardizer: worldmodel::Standardizer =
        serde_json::from_value(json_file(&out.join("standardizer.json"))).unwrap();
    assert_eq!(
        standardizer.dim(),
        v["state_dim"].as_u64().unwrap() as usize
    );
    let blind = unconditional_gaussian_nll(&data, &standardizer);
    let m = finite(&v, "test_nll");
    assert!(
        m < blind - NLL_MARGIN,
        "M's held-out NLL {m:.3} is not {NLL_MARGIN} below the state-blind Gaussian's {blind:.3}: M learned nothing from the state"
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
        "--state",
        "keypoints",
        "--generations",
        generations,
        "--popsize",
        "4",
        "--rollouts-per-candidate",
        "1",
        "--json",
    ];
    args.extend_from_slice(extra);
    if resume {
        args.push("--resume");
    }
    json(&train("controller", Some(data), out, &args))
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
    let params = json_file(&one.join("best.json"));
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
    let lines = json_lines(&whole.join("metrics.jsonl"));
    let field = |key: &str| -> Vec<&Value> { lines.iter().map(|r| &r[key]).collect() };
    let restarts: Vec<u64> = field("restarts")
        .iter()
        .map(|r| r.as_u64().unwrap())
        .collect();
    let lambdas: Vec<usize> = field("candidate_returns")
        .iter()
        .map(|r| r.as_array().unwrap().len())
        .collect();
    // Each run stops after its second generation; the third run has no restart left.
    assert_eq!(restarts, [0, 0, 1, 1, 2, 2, 2]);
    assert_eq!(lambdas, [4, 4, 8, 8, 16, 16, 16]);
    let best: Vec<f64> = field("best_so_far_return")
        .iter()
        .map(|r| r.as_f64().unwrap())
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
    let record = &json_lines(&out.join("metrics.jsonl"))[0];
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
    let err = failure(&train("vae", Some(&missing), &dir.join("v"), &[]));
    assert!(
        err.contains("no-such-dataset") && err.contains("does not exist"),
        "{err}"
    );

    // An MDN-RNN directory where a VAE is expected.
    let data = smoke_data(&dir);
    let m = dir.join("m");
    train_mdrnn(&data, "keypoints", &m, &[]);
    let vae_state = format!("vae:{}", s(&m));
    let extra = ["--state", &vae_state];
    let err = failure(&train("mdrnn", Some(&data), &dir.join("m2"), &extra));
    assert!(err.contains("vae.json") && err.contains("MDN-RNN"), "{err}");

    // A restart factor out of range, named before any generation runs.
    let extra = [
        "--state",
        "keypoints",
        "--set",
        "study.restart_popsize_factor=NaN",
    ];
    let err = failure(&train("controller", Some(&data), &dir.join("f"), &extra));
    assert!(err.contains("restart_popsize_factor"), "{err}");

    // A keypoint controller without anything to fit its standardizer on.
    let extra = ["--state", "keypoints"];
    let err = failure(&train("controller", None, &dir.join("c"), &extra));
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
    let err = failure(&train("vae", Some(&small), &dir.join("v2"), &[]));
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
    let vae = json(&train("vae", Some(&data), &v, &["--json"]));
    let vae_state = format!("vae:{}", s(&v));
    let m = train_mdrnn(&data, &vae_state, &mv, &[]);
    mdrnn_metrics_finite(&m);
    let sidecar = json_file(&v.join("vae.json"));
    assert_eq!(m["state_dim"], sidecar["arch"]["latent_dim"], "{vae}");
    let controller = |memory: &Path, out: &Path, extra: &[&str]| {
        let memory = format!("mdrnn:{}", s(memory));
        let args = [&["--state", &vae_state, "--memory", &memory][..], extra].concat();
        train("controller", None, out, &args)
    };
    let extra = ["--generations", "1", "--popsize", "2", "--json"];
    let c = json(&controller(&mv, &dir.join("c"), &extra));
    finite(&c, "best_return");
    // An MDN-RNN trained on keypoints cannot serve a VAE-state controller.
    train_mdrnn(&data, "keypoints", &mk, &[]);
    let err = failure(&controller(&mk, &dir.join("c2"), &[]));
    assert!(
        err.contains("state_source.json") && err.contains("Keypoints"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn train_dynamics_reports_open_loop_errors_and_refuses_data_without_particles() {
    let dir = temp_dir("dynamics");
    let data = dir.join("particles");
    let collected = json(&clothwm(&[
        "collect",
        "--preset",
        "smoke",
        "--policy",
        "pick-drag",
        "--particles",
        "--rollouts",
        "4",
        "--out",
        s(&data),
        "--json",
    ]));
    assert!(finite(&collected, "grasp_fraction") > 0.2, "{collected}");
    let out = dir.join("model");
    let args = [
        "--epochs",
        "2",
        "--set",
        "dynamics.hidden=8",
        "--set",
        "dynamics.message_steps=2",
        "--set",
        "dynamics.horizons=[1,2]",
        "--json",
    ];
    let v = json(&train("dynamics", Some(&data), &out, &args));
    let open_loop = v["open_loop"].as_array().expect("open_loop");
    assert_eq!(open_loop.len(), 2, "{v}");
    for (e, steps) in open_loop.iter().zip([1, 2]) {
        assert_eq!(e["steps"], steps);
        assert!(
            finite(e, "model") >= 0.0 && finite(e, "nothing_moves") > 0.0,
            "{e}"
        );
    }
    assert_eq!(v["epochs"].as_array().map(Vec::len), Some(2));
    assert_eq!(
        json_file(&out.join("training.json"))["open_loop"],
        v["open_loop"]
    );
    assert!(out.join("dynamics.json").is_file());
    let gif = std::fs::read(out.join("model_vs_simulator.gif")).expect("the GIF");
    assert!(gif.starts_with(b"GIF89a"), "a GIF");

    // Images only: no particles to learn from, and the error says how to get them.
    let images = smoke_data(&dir);
    let err = failure(&train("dynamics", Some(&images), &dir.join("bad"), &[]));
    assert!(err.contains("--particles"), "{err}");
    let err = failure(&train(
        "dynamics",
        Some(&data),
        &dir.join("bad"),
        &["--set", "dynamics.hidden=0"],
    ));
    assert!(err.contains("dynamics.hidden"), "{err}");
}
