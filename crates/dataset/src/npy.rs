//! The NumPy `.npy` format, just what rollouts need: write a version 1.0 header, parse headers
//! of versions 1.0, 2.0 and 3.0. Format reference: `numpy.lib.format` — magic `\x93NUMPY`,
//! major and minor version bytes, header length (little-endian u16 in 1.0, u32 in 2.0/3.0),
//! then a Python dict literal `{'descr': ..., 'fortran_order': ..., 'shape': (...), }` padded
//! with spaces and a final newline so that the data starts at a multiple of 64 bytes.
//!
//! This module knows nothing about files or rollouts; callers attach file and array names to
//! the plain `String` errors it returns.

use std::io::{self, Write};

/// The six magic bytes every `.npy` file starts with.
const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// The data of a `.npy` starts at a multiple of this many bytes (numpy >= 1.14 writes 64).
const HEADER_ALIGN_BYTES: usize = 64;
/// Magic (6) + version (2) + header length (2) of a version 1.0 file.
const PREAMBLE_V1_BYTES: usize = 10;
/// Magic (6) + version (2) + header length (4) of a version 2.0/3.0 file.
const PREAMBLE_V2_BYTES: usize = 12;

/// The parsed dict of a `.npy` header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Header {
    /// The dtype string, e.g. `<f4`, `|u1`, `|b1`.
    pub descr: String,
    /// True for column-major data (we refuse those).
    pub fortran_order: bool,
    /// The array shape; `[]` for a scalar.
    pub shape: Vec<usize>,
}

impl Header {
    /// Number of elements, or `None` when the product overflows `usize`.
    pub fn element_count(&self) -> Option<usize> {
        self.shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d))
    }
}

/// Writes a version 1.0 header (or 2.0 if the dict does not fit a u16 length) for a C-order
/// array of `descr` and `shape`.
pub(crate) fn write_header(out: &mut impl Write, descr: &str, shape: &[usize]) -> io::Result<()> {
    let shape_text = match shape {
        [] => "()".to_string(),
        [n] => format!("({n},)"),
        dims => {
            let parts: Vec<String> = dims.iter().map(|d| d.to_string()).collect();
            format!("({})", parts.join(", "))
        }
    };
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    let padded_len = |preamble: usize| {
        // Dict, at least one space of padding is not required, the newline is.
        let unpadded = preamble + dict.len() + 1;
        unpadded.div_ceil(HEADER_ALIGN_BYTES) * HEADER_ALIGN_BYTES - preamble
    };
    let v1_len = padded_len(PREAMBLE_V1_BYTES);
    let (version, header_len) = if v1_len <= usize::from(u16::MAX) {
        (1u8, v1_len)
    } else {
        (2u8, padded_len(PREAMBLE_V2_BYTES))
    };
    let mut header = Vec::with_capacity(PREAMBLE_V2_BYTES + header_len);
    header.extend_from_slice(MAGIC);
    header.extend_from_slice(&[version, 0]);
    if version == 1 {
        // Fits: checked above.
        header.extend_from_slice(&(header_len as u16).to_le_bytes());
    } else {
        let len = u32::try_from(header_len)
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "npy header too long"))?;
        header.extend_from_slice(&len.to_le_bytes());
    }
    header.extend_from_slice(dict.as_bytes());
    header.resize(header.len() + header_len - dict.len() - 1, b' ');
    header.push(b'\n');
    out.write_all(&header)
}

/// Splits a whole `.npy` file into its parsed header and the bytes of its data.
pub(crate) fn parse(bytes: &[u8]) -> Result<(Header, &[u8]), String> {
    if bytes.len() < PREAMBLE_V1_BYTES || &bytes[..6] != MAGIC {
        return Err("missing the \\x93NUMPY magic (not a .npy, or truncated)".into());
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (preamble, header_len) = match major {
        1 => (
            PREAMBLE_V1_BYTES,
            usize::from(u16::from_le_bytes([bytes[8], bytes[9]])),
        ),
        2 | 3 => {
            if bytes.len() < PREAMBLE_V2_BYTES {
                return Err("truncated header".into());
            }
            let len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
            (PREAMBLE_V2_BYTES, len as usize)
        }
        _ => return Err(format!("unsupported .npy format version {major}.{minor}")),
    };
    let end = preamble
        .checked_add(header_len)
        .filter(|&end| end <= bytes.len())
        .ok_or("truncated header")?;
    // Version 1.0/2.0 headers are latin-1, 3.0 utf-8; the keys and values we accept are ASCII.
    let text = std::str::from_utf8(&bytes[preamble..end])
        .map_err(|_| "header is not ASCII/UTF-8 text".to_string())?;
    let header = parse_dict(text)?;
    Ok((header, &bytes[end..]))
}

/// A value in the header dict.
#[derive(Debug)]
enum Value {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
}

/// Parses `{'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }`.
fn parse_dict(text: &str) -> Result<Header, String> {
    let mut p = Parser {
        s: text.as_bytes(),
        i: 0,
    };
    let bad = |what: &str| format!("cannot parse header {text:?}: {what}");
    let (mut descr, mut fortran_order, mut shape) = (None, None, None);
    p.expect(b'{').map_err(|e| bad(&e))?;
    loop {
        p.skip_ws();
        if p.eat(b'}') {
            break;
        }
        let key = p.string().map_err(|e| bad(&e))?;
        p.skip_ws();
        p.expect(b':').map_err(|e| bad(&e))?;
        p.skip_ws();
        let value = p.value().map_err(|e| bad(&e))?;
        match (key.as_str(), value) {
            ("descr", Value::Str(s)) => descr = Some(s),
            ("fortran_order", Value::Bool(b)) => fortran_order = Some(b),
            ("shape", Value::Tuple(t)) => shape = Some(t),
            ("descr" | "fortran_order" | "shape", v) => {
                return Err(bad(&format!("unexpected value {v:?} for `{key}`")));
            }
            // Unknown keys are allowed by the format ("may be extended"); ignore them.
            _ => {}
        }
        p.skip_ws();
        if !p.eat(b',') {
            p.skip_ws();
            p.expect(b'}').map_err(|e| bad(&e))?;
            break;
        }
    }
    Ok(Header {
        descr: descr.ok_or_else(|| bad("no `descr`"))?,
        fortran_order: fortran_order.ok_or_else(|| bad("no `fortran_order`"))?,
        shape: shape.ok_or_else(|| bad("no `shape`"))?,
    })
}

/// A cursor over the header text.
struct Parser<'a> {
    s: &'a [u8],
    i: usize,
}

impl Parser<'_> {
    fn peek(&self) -> Option<u8> {
        self.s.get(self.i).copied()
    }
    fn skip_ws(&mut self) {
        while self.peek().is_some_and(|c| c.is_ascii_whitespace()) {
            self.i += 1;
        }
    }
    fn eat(&mut self, c: u8) -> bool {
        let hit = self.peek() == Some(c);
        if hit {
            self.i += 1;
        }
        hit
    }
    fn expect(&mut self, c: u8) -> Result<(), String> {
        if self.eat(c) {
            Ok(())
        } else {
            Err(format!("expected `{}` at byte {}", c as char, self.i))
        }
    }
    fn string(&mut self) -> Result<String, String> {
        let quote = match self.peek() {
            Some(q @ (b'\'' | b'"')) => q,
            _ => return Err(format!("expected a quoted string at byte {}", self.i)),
        };
        self.i += 1;
        let start = self.i;
        while let Some(c) = self.peek() {
            if c == quote {
                let s = String::from_utf8_lossy(&self.s[start..self.i]).into_owned();
                self.i += 1;
                return Ok(s);
            }
            self.i += 1;
        }
        Err("unterminated string".into())
    }
    fn value(&mut self) -> Result<Value, String> {
        match self.peek() {
            Some(b'\'' | b'"') => self.string().map(Value::Str),
            Some(b'(') => self.tuple().map(Value::Tuple),
            Some(b'[') => Err("structured (record) dtypes are not supported".into()),
            _ if self.s[self.i..].starts_with(b"True") => {
                self.i += 4;
                Ok(Value::Bool(true))
            }
            _ if self.s[self.i..].starts_with(b"False") => {
                self.i += 5;
                Ok(Value::Bool(false))
            }
            _ => Err(format!("unexpected value at byte {}", self.i)),
        }
    }
    fn tuple(&mut self) -> Result<Vec<usize>, String> {
        self.expect(b'(')?;
        let mut dims = Vec::new();
        loop {
            self.skip_ws();
            if self.eat(b')') {
                return Ok(dims);
            }
            let start = self.i;
            while self.peek().is_some_and(|c| c.is_ascii_digit()) {
                self.i += 1;
            }
            let digits = std::str::from_utf8(&self.s[start..self.i]).unwrap_or_default();
            let dim = digits
                .parse::<usize>()
                .map_err(|_| format!("expected a dimension at byte {start}"))?;
            dims.push(dim);
            // Python 2 era files write longs as `3L`.
            self.eat(b'L');
            self.skip_ws();
            if !self.eat(b',') {
                self.skip_ws();
                self.expect(b')')?;
                return Ok(dims);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header_bytes(descr: &str, shape: &[usize]) -> Vec<u8> {
        let mut out = Vec::new();
        write_header(&mut out, descr, shape).expect("writing to a Vec cannot fail");
        out
    }

    #[test]
    fn header_is_aligned_and_parses_back() {
        for shape in [vec![], vec![7], vec![3, 4], vec![100, 64, 64, 3]] {
            let bytes = header_bytes("<f4", &shape);
            assert_eq!(bytes.len() % HEADER_ALIGN_BYTES, 0, "shape {shape:?}");
            assert_eq!(bytes.last(), Some(&b'\n'));
            let (header, data) = parse(&bytes).expect("own header parses");
            assert!(data.is_empty());
            assert_eq!(header.descr, "<f4");
            assert!(!header.fortran_order);
            assert_eq!(header.shape, shape);
        }
    }

    #[test]
    fn header_text_matches_numpy() {
        // What `np.save` writes for np.zeros((3,), '<f4') (numpy 2.x), byte for byte.
        let bytes = header_bytes("<f4", &[3]);
        let text = std::str::from_utf8(&bytes[10..]).expect("ascii");
        assert!(text.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (3,), }"));
        assert_eq!(&bytes[..10], b"\x93NUMPY\x01\x00\x76\x00");
    }

    #[test]
    fn parses_numpy_variants() {
        let (h, _) = parse_v1("{'descr': '|b1', 'fortran_order': True, 'shape': (2L, 3L)}")
            .expect("python 2 longs, no trailing comma");
        assert_eq!(h.shape, vec![2, 3]);
        assert!(h.fortran_order);
        let (h, _) = parse_v1("{\"shape\": (), \"fortran_order\": False, \"descr\": \"<f8\",}")
            .expect("double quotes, any key order, scalar");
        assert_eq!(h.descr, "<f8");
        assert!(h.shape.is_empty());
    }

    #[test]
    fn rejects_malformed_headers() {
        assert!(parse(b"PK\x03\x04 not npy at all").is_err());
        assert!(
            parse_v1("{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (1,)}").is_err()
        );
        assert!(
            parse_v1("{'descr': '<f4', 'shape': (1,)}").is_err(),
            "no fortran_order"
        );
        assert!(parse_v1("{'descr': '<f4', 'fortran_order': False, 'shape': (1,").is_err());
        let mut truncated = header_bytes("<f4", &[3]);
        truncated.truncate(40);
        assert!(parse(&truncated).is_err());
    }

    fn parse_v1(dict: &str) -> Result<(Header, Vec<u8>), String> {
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&[1, 0]);
        bytes.extend_from_slice(&(dict.len() as u16).to_le_bytes());
        bytes.extend_from_slice(dict.as_bytes());
        parse(&bytes).map(|(h, d)| (h, d.to_vec()))
    }
}
