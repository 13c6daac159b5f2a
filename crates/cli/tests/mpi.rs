//! `clothwm experiment` under `mpirun` (the `mpi` feature; Open MPI's `mpirun` on PATH):
//! the same metrics as one process for 2 and 3 ranks, a killed or stopped worker rank
//! that ends the run with an error naming it and a resume that loses and repeats nothing,
//! and a rank of another build refused before any work.
//!
//! `cargo test --release --workspace --features clothwm/mpi --test mpi`
#![cfg(feature = "mpi")]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_clothwm");

/// The smoke study's study variants, into `out`.
fn experiment_args(out: &Path) -> Vec<String> {
    ["experiment", "--preset", "smoke", "--json", "--out"]
        .iter()
        .map(|s| s.to_string())
        .chain([out.display().to_string()])
        .collect()
}

/// `mpirun -np N` (oversubscribed, as root where CI runs as root).
fn mpirun(ranks: usize) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["--oversubscribe", "-np", &ranks.to_string()]);
    // Open MPI refuses root unless told; CI runs as root.
    let root = Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
    if root {
        c.arg("--allow-run-as-root");
    }
    c
}

fn run(mut c: Command) -> Output {
    c.output().expect("mpirun or clothwm starts")
}

fn ok(o: &Output, what: &str) {
    assert!(
        o.status.success(),
        "{what}: {}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Every variant's metrics, wall times removed, by relative path.
fn metrics(run: &Path) -> Vec<(PathBuf, Vec<String>)> {
    let mut out = Vec::new();
    for variant in std::fs::read_dir(run).unwrap() {
        let dir = variant.unwrap().path().join("seed-0");
        let file = dir.join("metrics.jsonl");
        if !file.exists() {
            continue;
        }
        let lines = std::fs::read_to_string(&file)
            .unwrap()
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                v.as_object_mut().unwrap().remove("wall_s");
                v.to_string()
            })
            .collect();
        out.push((file.strip_prefix(run).unwrap().to_path_buf(), lines));
    }
    out.sort();
    out
}

/// A finished one-process run of the smoke study, made once.
fn reference(tmp: &Path) -> Vec<(PathBuf, Vec<String>)> {
    let out = tmp.join("one");
    let o = run({
        let mut c = Command::new(BIN);
        c.args(experiment_args(&out));
        c
    });
    ok(&o, "one process");
    let m = metrics(&out);
    assert_eq!(m.len(), 7, "the study's seven variants");
    assert!(m.iter().all(|(_, l)| !l.is_empty()));
    m
}

/// The pid of `rank` of the job `mpirun` started into `out`, from the ranks' command lines
/// and environments.
fn rank_pid(rank: usize, out: &Path, timeout: Duration) -> u32 {
    let out = out.display().to_string();
    let start = Instant::now();
    loop {
        for entry in std::fs::read_dir("/proc").unwrap().flatten() {
            let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
                continue;
            };
            let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) else {
                continue;
            };
            let ours = cmd.split(|&b| b == 0).any(|arg| arg == out.as_bytes());
            if !cmd.starts_with(BIN.as_bytes()) || !ours {
                continue;
            }
            let env = std::fs::read(entry.path().join("environ")).unwrap_or_default();
            let want = format!("OMPI_COMM_WORLD_RANK={rank}");
            if env.split(|&b| b == 0).any(|kv| kv == want.as_bytes()) {
                return pid;
            }
        }
        assert!(start.elapsed() < timeout, "rank {rank} did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits until kp-wm (the first variant) has recorded `n` generations.
fn wait_for_generations(out: &Path, n: usize, child: &mut Child) {
    let file = out.join("kp-wm/seed-0/metrics.jsonl");
    let start = Instant::now();
    while std::fs::read_to_string(&file).map_or(0, |s| s.lines().count()) < n {
        assert!(child.try_wait().unwrap().is_none(), "the run ended early");
        assert!(start.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn kill(signal: &str, pid: u32) {
    let s = Command::new("kill")
        .args([signal, &pid.to_string()])
        .status()
        .unwrap();
    assert!(s.success());
}

#[test]
fn mpi_ranks_give_the_metrics_of_one_process_and_survive_a_lost_rank() {
    let tmp = tempfile::tempdir().unwrap();
    let want = reference(tmp.path());

    // Three ranks also train three (variant, seed) runs at once.
    for (ranks, runs) in [(2, "1"), (3, "3")] {
        let out = tmp.path().join(format!("np{ranks}"));
        let mut c = mpirun(ranks);
        c.arg(BIN)
            .args(experiment_args(&out))
            .args(["--parallel-runs", runs]);
        let o = run(c);
        ok(&o, &format!("{ranks} ranks"));
        assert_eq!(metrics(&out), want, "{ranks} ranks");
        let stats: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("mpi.json")).unwrap()).unwrap();
        assert_eq!(stats["workers"], ranks - 1);
        assert!(stats["rollouts"].as_u64().unwrap() > 0);
    }

    // A worker killed mid-run: the launcher ends the job and names the rank; rank 0 says
    // how to go on; a resume as one process finishes with nothing lost or repeated.
    let out = tmp.path().join("killed");
    let mut c = mpirun(3);
    c.arg(BIN).args(experiment_args(&out));
    let mut child = c
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_generations(&out, 2, &mut child);
    kill("-KILL", rank_pid(2, &out, Duration::from_secs(30)));
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    println!("--- killed worker rank 2 ---\n{err}");
    assert!(!o.status.success());
    assert!(err.contains("rank 2"), "{err}");
    assert!(err.contains("--resume"), "{err}");
    let before = metrics(&out);
    assert!(before.iter().map(|(_, l)| l.len()).sum::<usize>() >= 2);
    let mut resume = Command::new(BIN);
    resume.args(experiment_args(&out)).arg("--resume");
    ok(&run(resume), "resume as one process");
    assert_eq!(metrics(&out), want, "killed, then resumed");

    // A worker that stops answering: rank 0 names it after --rank-timeout; a resume on two
    // ranks finishes the run.
    let out = tmp.path().join("hung");
    let mut c = mpirun(3);
    c.arg(BIN)
        .args(experiment_args(&out))
        .args(["--rank-timeout", "3"]);
    let mut child = c
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_generations(&out, 1, &mut child);
    let pid = rank_pid(1, &out, Duration::from_secs(30));
    kill("-STOP", pid);
    let o = child.wait_with_output().unwrap();
    // The job's abort ends the stopped rank too; make sure of it.
    let _ = Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status();
    let err = String::from_utf8_lossy(&o.stderr);
    println!("--- stopped worker rank 1 ---\n{err}");
    assert!(!o.status.success());
    assert!(err.contains("MPI rank 1 sent nothing for"), "{err}");
    assert!(err.contains("--resume"), "{err}");
    let mut c = mpirun(2);
    c.arg(BIN).args(experiment_args(&out)).arg("--resume");
    ok(&run(c), "resume on two ranks");
    assert_eq!(metrics(&out), want, "hung, then resumed");
}

#[test]
fn a_rank_of_another_build_is_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    // The same program with a byte appended: it runs, but it is another binary.
    let other = tmp.path().join("clothwm-other");
    let mut bytes = std::fs::read(BIN).unwrap();
    bytes.push(0);
    std::fs::write(&other, bytes).unwrap();
    std::fs::set_permissions(&other, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let out = tmp.path().join("run");
    let mut c = mpirun(2);
    c.arg(BIN)
        .args(experiment_args(&out))
        .args([":", "-np", "1"])
        .arg(&other)
        .args(experiment_args(&out));
    let o = run(c);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("MPI rank 2 runs another build of clothwm"),
        "{err}"
    );
    assert!(!out.join("run.json").exists(), "no work before the check");
}
