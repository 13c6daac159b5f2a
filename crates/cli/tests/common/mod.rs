//! What the CLI tests share: running `clothwm` as a user would and reading what it printed
//! or wrote. Each test file uses some of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

/// Runs the `clothwm` binary of this build with `args`.
pub fn clothwm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_clothwm"))
        .args(args)
        .output()
        .expect("the clothwm binary runs")
}

/// A path in the temp directory for the test `name`, removed if an earlier run left it (not
/// created: commands that refuse to start must leave it absent).
pub fn fresh_path(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("clothwm-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// [`fresh_path`], created.
pub fn fresh_dir(name: &str) -> PathBuf {
    let dir = fresh_path(name);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A path as the `&str` a command line takes.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("temp paths are UTF-8")
}

/// Asserts that a run succeeded, showing its stderr if it did not.
pub fn assert_success(out: &Output) {
    assert!(
        out.status.success(),
        "clothwm failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The JSON a successful run printed on stdout.
pub fn json(out: &Output) -> Value {
    assert_success(out);
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

/// A failed run's stderr; asserts it failed cleanly (exit 1, an `error:` line, no panic).
pub fn failure(out: &Output) -> String {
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

/// A JSON file a run wrote.
pub fn json_file(path: &Path) -> Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The records of a JSON-lines file a run wrote.
pub fn json_lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}
