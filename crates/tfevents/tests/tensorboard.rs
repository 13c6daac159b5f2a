//! Files in the format TensorBoard itself writes and reads.

use tfevents::{EventWriter, What};

/// Written by TensorBoard 2's own `EventFileWriter` (Python): a version event with a source
/// metadata field this crate does not write, then `loss/train` at steps 0, 10, 20.
const TENSORBOARD_FILE: &[u8] = include_bytes!("fixtures/events.out.tfevents.tensorboard");

#[test]
fn reads_a_file_tensorboard_wrote() {
    let events = tfevents::parse(TENSORBOARD_FILE).unwrap();
    assert_eq!(
        events[0].what,
        What::FileVersion(tfevents::FILE_VERSION.into())
    );
    assert_eq!(
        tfevents::scalars_of(&events, "loss/train"),
        vec![(0, 1.5), (10, -2.25), (20, 3.0)]
    );
    assert_eq!(events[2].wall_time, 1_700_000_010.0);
}

#[test]
fn writes_the_bytes_tensorboard_writes_for_the_same_scalars() {
    // TensorBoard's scalar records, after its version event, are exactly what this crate
    // writes for the same wall time, step, tag and value.
    let dir = tempfile::tempdir().unwrap();
    let path = tfevents::event_file(dir.path());
    let mut w = EventWriter::append(&path).unwrap();
    for (step, v) in [(0, 1.5), (10, -2.25), (20, 3.0)] {
        w.scalars(step, 1_700_000_000.0 + step as f64, &[("loss/train", v)])
            .unwrap();
    }
    let ours = std::fs::read(&path).unwrap();
    let skip_version = |bytes: &[u8]| {
        let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        bytes[len + 16..].to_vec()
    };
    assert_eq!(skip_version(&ours), skip_version(TENSORBOARD_FILE));
}
