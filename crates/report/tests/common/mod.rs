//! What the report's tests share.

#![allow(dead_code)]

pub mod synthetic;

/// Keeps the first `n` lines of the file at `path` (a run killed early).
pub fn keep_lines(path: &std::path::Path, n: usize) {
    let text = std::fs::read_to_string(path).unwrap();
    let kept: String = text.lines().take(n).map(|l| format!("{l}\n")).collect();
    std::fs::write(path, kept).unwrap();
}
