//! Reads `.npz` files written by numpy (`tests/data/make_fixtures.py`): the four World Models
//! keys, compressed and not, float32 and float64, plus two files that must be refused.

use std::path::PathBuf;

use dataset::{Dataset, DatasetError, Rollout};

const T: usize = 3;
const H: usize = 4;
const W: usize = 4;
const A: usize = 8;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// The values make_fixtures.py writes, recomputed here.
fn expected_observations() -> Vec<u8> {
    (0..T * H * W * 3).map(|i| (i * 7 % 256) as u8).collect()
}

fn expected_actions() -> Vec<f32> {
    (0..T * A).map(|k| (k as f32 - 12.0) / 8.0).collect()
}

fn check_world_models_values(rollout: &Rollout) {
    assert_eq!(rollout.len(), T);
    assert_eq!(rollout.image_hw, [H, W]);
    assert_eq!(rollout.observations, expected_observations());
    assert_eq!(rollout.action_dim, A);
    assert_eq!(rollout.actions, expected_actions());
    assert_eq!(rollout.rewards, [-0.5, 0.25, 0.1f64 as f32]);
    assert_eq!(rollout.terminals, [false, false, true]);
    // Only the World Models keys are in these files: everything else stays empty.
    assert!(rollout.initial_observation.is_empty());
    assert!(rollout.keypoints.is_empty() && rollout.initial_keypoints.is_empty());
    assert_eq!(rollout.keypoint_dim, 0);
    assert!(rollout.performance.is_empty() && rollout.normalized_performance.is_empty());
}

#[test]
fn reads_numpy_savez_compressed() {
    let rollout = Rollout::read_npz(fixture("wm_compressed.npz")).expect("readable");
    check_world_models_values(&rollout);
}

#[test]
fn reads_numpy_savez_with_float64_as_float32() {
    let rollout = Rollout::read_npz(fixture("wm_uncompressed_f8.npz")).expect("readable");
    check_world_models_values(&rollout);
}

/// Whether an error is the kind a case expects.
type IsExpected = fn(&DatasetError) -> bool;

#[test]
fn refuses_fortran_order_and_big_endian_naming_file_and_array() {
    let cases: [(&str, IsExpected, &str); 2] = [
        (
            "wm_fortran.npz",
            |e| matches!(e, DatasetError::FortranOrder { .. }),
            "`actions`",
        ),
        (
            "wm_big_endian.npz",
            |e| matches!(e, DatasetError::Dtype { .. }),
            ">f8",
        ),
    ];
    for (name, is_expected, detail) in cases {
        match Rollout::read_npz(fixture(name)) {
            Err(err) if is_expected(&err) => {
                let text = err.to_string();
                assert!(text.contains(name) && text.contains(detail), "{text}");
            }
            other => panic!(
                "{name}: not the expected error: {:?}",
                other.map(|r| r.len())
            ),
        }
    }
}

#[test]
fn a_directory_of_numpy_files_without_manifest_opens() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (i, name) in ["wm_compressed.npz", "wm_uncompressed_f8.npz"]
        .iter()
        .enumerate()
    {
        std::fs::copy(fixture(name), dir.path().join(format!("episode_{i}.npz"))).expect("copy");
    }
    let dataset = Dataset::open(dir.path()).expect("opens without manifest");
    assert!(dataset.manifest().is_none());
    assert_eq!(dataset.len(), 2);
    for rollout in dataset.iter() {
        check_world_models_values(&rollout.expect("readable"));
    }
}
