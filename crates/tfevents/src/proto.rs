//! The few protocol-buffer messages an event file of scalars needs, encoded and decoded by
//! hand (wire types: 0 varint, 1 fixed 64-bit, 2 length-delimited, 5 fixed 32-bit).

use crate::{Event, What};

const VARINT: u8 = 0;
const FIXED64: u8 = 1;
const LEN: u8 = 2;
const FIXED32: u8 = 5;

/// `Event` field numbers.
const WALL_TIME: u64 = 1;
const STEP: u64 = 2;
const FILE_VERSION: u64 = 3;
const SUMMARY: u64 = 5;
/// `Summary.value` and `Summary.Value` field numbers.
const SUMMARY_VALUE: u64 = 1;
const TAG: u64 = 1;
const SIMPLE_VALUE: u64 = 2;

fn key(out: &mut Vec<u8>, field: u64, wire: u8) {
    varint(out, (field << 3) | u64::from(wire));
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn bytes_field(out: &mut Vec<u8>, field: u64, bytes: &[u8]) {
    key(out, field, LEN);
    varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// An `Event` message's bytes.
pub(crate) fn encode_event(event: &Event) -> Vec<u8> {
    // proto3 leaves out fields at their default (0), as TensorBoard's own writer does.
    let mut out = Vec::new();
    if event.wall_time != 0.0 {
        key(&mut out, WALL_TIME, FIXED64);
        out.extend_from_slice(&event.wall_time.to_le_bytes());
    }
    if event.step != 0 {
        key(&mut out, STEP, VARINT);
        varint(&mut out, event.step as u64); // int64: two's complement as a varint
    }
    match &event.what {
        What::FileVersion(version) => bytes_field(&mut out, FILE_VERSION, version.as_bytes()),
        What::Scalars(values) => {
            let mut summary = Vec::new();
            for (tag, value) in values {
                let mut v = Vec::new();
                bytes_field(&mut v, TAG, tag.as_bytes());
                key(&mut v, SIMPLE_VALUE, FIXED32);
                v.extend_from_slice(&value.to_le_bytes());
                bytes_field(&mut summary, SUMMARY_VALUE, &v);
            }
            bytes_field(&mut out, SUMMARY, &summary);
        }
        What::Other => {}
    }
    out
}

/// One field of a message: its number and its value by wire type.
enum Field<'a> {
    Varint(u64),
    Fixed64([u8; 8]),
    Len(&'a [u8]),
    Fixed32([u8; 4]),
}

/// Reads a message's fields one after the other.
struct Fields<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Fields<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Fields { bytes, at: 0 }
    }

    fn varint(&mut self) -> Result<u64, String> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self.bytes.get(self.at).ok_or("a varint cut off")?;
            self.at += 1;
            v |= u64::from(b & 0x7F) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err("a varint longer than 10 bytes".into())
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        let end = end.ok_or("a field longer than its message")?;
        let taken = &self.bytes[self.at..end];
        self.at = end;
        Ok(taken)
    }

    fn next(&mut self) -> Option<Result<(u64, Field<'a>), String>> {
        (self.at < self.bytes.len()).then(|| {
            let k = self.varint()?;
            let field = match (k & 7) as u8 {
                VARINT => Field::Varint(self.varint()?),
                FIXED64 => Field::Fixed64(self.take(8)?.try_into().expect("8 bytes")),
                LEN => {
                    let n = usize::try_from(self.varint()?).map_err(|e| e.to_string())?;
                    Field::Len(self.take(n)?)
                }
                FIXED32 => Field::Fixed32(self.take(4)?.try_into().expect("4 bytes")),
                w => return Err(format!("wire type {w} (groups are not read)")),
            };
            Ok((k >> 3, field))
        })
    }
}

/// An `Event` from its bytes; fields and kinds this crate does not read are skipped.
pub(crate) fn decode_event(bytes: &[u8]) -> Result<Event, String> {
    let mut event = Event {
        wall_time: 0.0,
        step: 0,
        what: What::Other,
    };
    let mut fields = Fields::new(bytes);
    while let Some(field) = fields.next() {
        match field? {
            (WALL_TIME, Field::Fixed64(b)) => event.wall_time = f64::from_le_bytes(b),
            (STEP, Field::Varint(v)) => event.step = v as i64,
            (FILE_VERSION, Field::Len(b)) => {
                event.what = What::FileVersion(String::from_utf8_lossy(b).into_owned());
            }
            (SUMMARY, Field::Len(b)) => event.what = What::Scalars(decode_summary(b)?),
            _ => {}
        }
    }
    Ok(event)
}

/// The `simple_value`s of a `Summary`, by tag.
fn decode_summary(bytes: &[u8]) -> Result<Vec<(String, f32)>, String> {
    let mut values = Vec::new();
    let mut fields = Fields::new(bytes);
    while let Some(field) = fields.next() {
        if let (SUMMARY_VALUE, Field::Len(value)) = field? {
            let (mut tag, mut simple) = (String::new(), None);
            let mut inner = Fields::new(value);
            while let Some(field) = inner.next() {
                match field? {
                    (TAG, Field::Len(b)) => tag = String::from_utf8_lossy(b).into_owned(),
                    (SIMPLE_VALUE, Field::Fixed32(b)) => simple = Some(f32::from_le_bytes(b)),
                    _ => {}
                }
            }
            if let Some(v) = simple {
                values.push((tag, v));
            }
        }
    }
    Ok(values)
}
