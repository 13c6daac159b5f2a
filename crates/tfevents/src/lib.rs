//! TensorBoard event files (`events.out.tfevents.*`): scalar summaries appended as a run goes,
//! so `tensorboard --logdir RUN` shows its curves while it is going, and read back.
//!
//! The format is TensorFlow's record file of `Event` protocol buffers
//! (`tensorflow/core/util/event.proto`, `tensorflow/core/framework/summary.proto`):
//!
//! ```text
//! record   = length: u64 LE, masked CRC-32C of length: u32 LE, data: [u8; length], masked CRC-32C of data: u32 LE
//! Event    = 1: wall_time (double), 2: step (int64), 3: file_version (string) | 5: summary (Summary)
//! Summary  = 1: value (repeated Value)
//! Value    = 1: tag (string), 2: simple_value (float)
//! ```
//!
//! A file starts with an event whose `file_version` is `brain.Event:2`. Only what scalars
//! need is written; the reader skips every field it does not know, so it reads files other
//! writers made as long as their scalars are `simple_value`s.
//!
//! Written by hand rather than through a crate: `tboard` generates its protobuf code with
//! `prost-build`, which needs the `protoc` compiler installed, and `tensorboard-rs` brings a
//! second, older `image` (0.23) and `protobuf` 2 into the build; this format is a page.

mod crc;
mod proto;

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

pub use crc::{crc32c, masked_crc32c};

/// The `file_version` of the first event of every file this crate writes.
pub const FILE_VERSION: &str = "brain.Event:2";

/// One event of a file: when, at which step, and what.
#[derive(Clone, Debug, PartialEq)]
pub struct Event {
    /// Seconds since the Unix epoch when the event was written (TensorBoard's "relative" and
    /// "wall" axes).
    pub wall_time: f64,
    /// The step the values belong to (TensorBoard's horizontal "step" axis).
    pub step: i64,
    /// What the event carries.
    pub what: What,
}

/// What an [`Event`] carries.
#[derive(Clone, Debug, PartialEq)]
pub enum What {
    /// The file's first event: the format's version.
    FileVersion(String),
    /// Scalar values by tag (e.g. `return/best`), all at the event's step.
    Scalars(Vec<(String, f32)>),
    /// An event of a kind this crate does not read (a graph, an image, a histogram, ...).
    Other,
}

/// Errors reading an event file.
#[derive(Debug)]
pub enum ReadError {
    /// The file could not be read.
    Io(io::Error),
    /// The bytes are not a valid event file; `offset` is where the bad record starts.
    Corrupt {
        /// Byte offset of the record that failed.
        offset: usize,
        /// What is wrong with it.
        reason: String,
    },
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadError::Io(e) => write!(f, "{e}"),
            ReadError::Corrupt { offset, reason } => {
                write!(f, "not a valid event file at byte {offset}: {reason}")
            }
        }
    }
}

impl std::error::Error for ReadError {}

impl From<io::Error> for ReadError {
    fn from(e: io::Error) -> Self {
        ReadError::Io(e)
    }
}

/// The one event file of a directory this crate writes to: `events.out.tfevents.clothwm`
/// (TensorBoard reads every file whose name contains `tfevents`).
pub fn event_file(dir: &Path) -> PathBuf {
    dir.join("events.out.tfevents.clothwm")
}

/// Seconds since the Unix epoch, now.
pub fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Appends scalar events to an event file, each record flushed as it is written so a
/// watching TensorBoard sees it.
pub struct EventWriter {
    file: BufWriter<File>,
}

impl EventWriter {
    /// Opens `path` for appending, creating it (and its first, `file_version` event) when it
    /// does not exist or is empty.
    pub fn append(path: &Path) -> io::Result<Self> {
        let fresh = std::fs::metadata(path).map_or(true, |m| m.len() == 0);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        let mut writer = EventWriter {
            file: BufWriter::new(file),
        };
        if fresh {
            writer.write(&Event {
                wall_time: now(),
                step: 0,
                what: What::FileVersion(FILE_VERSION.into()),
            })?;
        }
        Ok(writer)
    }

    /// Writes the scalars `values` (tag, value) at `step`, stamped `wall_time`.
    pub fn scalars(&mut self, step: i64, wall_time: f64, values: &[(&str, f32)]) -> io::Result<()> {
        let values = values.iter().map(|(t, v)| (t.to_string(), *v)).collect();
        self.write(&Event {
            wall_time,
            step,
            what: What::Scalars(values),
        })
    }

    /// Writes one event as one record, and flushes it.
    pub fn write(&mut self, event: &Event) -> io::Result<()> {
        self.file.write_all(&record(&encode(event)))?;
        self.file.flush()
    }
}

/// An event's protocol-buffer bytes (the data of its record).
pub fn encode(event: &Event) -> Vec<u8> {
    proto::encode_event(event)
}

/// `data` framed as one record of a TensorFlow record file.
pub fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// Every event of the file at `path`, in order. A last record cut off by a killed writer is
/// left out; any other damage (a checksum that does not match, a malformed event) is an
/// error naming the byte offset.
pub fn read(path: &Path) -> Result<Vec<Event>, ReadError> {
    parse(&std::fs::read(path)?)
}

/// The events of an event file's bytes (see [`read`]).
pub fn parse(bytes: &[u8]) -> Result<Vec<Event>, ReadError> {
    let mut events = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let corrupt = |reason: &str| ReadError::Corrupt {
            offset: at,
            reason: reason.into(),
        };
        let Some(header) = bytes.get(at..at + 12) else {
            break; // a header cut off at the end
        };
        let (len, len_crc) = header.split_at(8);
        if masked_crc32c(len) != u32::from_le_bytes(len_crc.try_into().expect("4 bytes")) {
            return Err(corrupt("the length's checksum does not match"));
        }
        let len = u64::from_le_bytes(len.try_into().expect("8 bytes"));
        let Some(end) = usize::try_from(len)
            .ok()
            .and_then(|l| (at + 12).checked_add(l))
        else {
            return Err(corrupt("a record longer than memory"));
        };
        let (Some(data), Some(crc)) = (bytes.get(at + 12..end), bytes.get(end..end + 4)) else {
            break; // a record cut off at the end
        };
        if masked_crc32c(data) != u32::from_le_bytes(crc.try_into().expect("4 bytes")) {
            return Err(corrupt("the data's checksum does not match"));
        }
        events.push(proto::decode_event(data).map_err(|r| corrupt(&r))?);
        at = end + 4;
    }
    Ok(events)
}

/// The scalars of `events` under `tag`, as (step, value) in file order.
pub fn scalars_of(events: &[Event], tag: &str) -> Vec<(i64, f32)> {
    events
        .iter()
        .filter_map(|e| match &e.what {
            What::Scalars(values) => Some(
                values
                    .iter()
                    .filter(|(t, _)| t == tag)
                    .map(|(_, v)| (e.step, *v)),
            ),
            _ => None,
        })
        .flatten()
        .collect()
}

#[cfg(test)]
mod tests;
