use super::*;

#[test]
fn crc32c_matches_the_standard_check_values() {
    // RFC 3720 (iSCSI), appendix B.4, and the CRC catalogue's check value for "123456789".
    assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
    assert_eq!(crc32c(&[0xFFu8; 32]), 0x62A8_AB43);
    let ascending: Vec<u8> = (0..32).collect();
    assert_eq!(crc32c(&ascending), 0x46DD_794E);
}

#[test]
fn a_record_matches_tensorflows_framing() {
    // The empty record: length 0, then the masked CRCs of eight zero bytes and of nothing.
    let r = record(&[]);
    assert_eq!(r.len(), 16);
    assert_eq!(&r[..8], &[0u8; 8]);
    assert_eq!(
        u32::from_le_bytes(r[8..12].try_into().unwrap()),
        masked_crc32c(&[0u8; 8])
    );
    // Masking rotates right by 15 and adds 0xa282ead8 (TensorFlow's `crc32c::Mask`).
    assert_eq!(
        masked_crc32c(&[]),
        0u32.rotate_right(15).wrapping_add(0xA282_EAD8)
    );
}

#[test]
fn scalars_read_back_as_written() {
    let dir = tempfile::tempdir().unwrap();
    let path = event_file(dir.path());
    {
        let mut w = EventWriter::append(&path).unwrap();
        w.scalars(100, 1.5, &[("return/best", -3.25), ("norm/heldout", 0.5)])
            .unwrap();
        w.scalars(200, 2.5, &[("return/best", -1.0)]).unwrap();
    }
    // Reopening appends, without a second version event.
    EventWriter::append(&path)
        .unwrap()
        .scalars(300, 3.5, &[("return/best", f32::NAN)])
        .unwrap();
    let events = read(&path).unwrap();
    assert_eq!(events.len(), 4);
    assert_eq!(events[0].what, What::FileVersion(FILE_VERSION.into()));
    assert_eq!(events[1].step, 100);
    assert_eq!(events[1].wall_time, 1.5);
    let best = scalars_of(&events, "return/best");
    assert_eq!(&best[..2], &[(100, -3.25), (200, -1.0)]);
    assert!(best[2].1.is_nan() && best[2].0 == 300);
    assert_eq!(scalars_of(&events, "norm/heldout"), vec![(100, 0.5)]);
}

#[test]
fn a_cut_off_last_record_is_left_out_and_damage_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = event_file(dir.path());
    let mut w = EventWriter::append(&path).unwrap();
    w.scalars(1, 0.0, &[("a", 1.0)]).unwrap();
    w.scalars(2, 0.0, &[("a", 2.0)]).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    // Any cut inside the last record drops it alone.
    let last_start = bytes.len()
        - record(&proto::encode_event(&Event {
            wall_time: 0.0,
            step: 2,
            what: What::Scalars(vec![("a".into(), 2.0)]),
        }))
        .len();
    for cut in last_start + 1..bytes.len() {
        let events = parse(&bytes[..cut]).unwrap();
        assert_eq!(scalars_of(&events, "a"), vec![(1, 1.0)], "cut at {cut}");
    }
    // A flipped bit anywhere in a whole record is caught by a checksum.
    for i in 0..bytes.len() {
        let mut damaged = bytes.clone();
        damaged[i] ^= 0x10;
        assert!(
            matches!(parse(&damaged), Err(ReadError::Corrupt { .. })),
            "flip at byte {i} passed"
        );
    }
}

#[test]
fn unknown_fields_and_kinds_are_skipped() {
    // An event with an unknown varint field (9), a graph_def (4) and a negative step.
    let mut data = Vec::new();
    data.extend_from_slice(&[0x09]);
    data.extend_from_slice(&7.0f64.to_le_bytes());
    data.extend_from_slice(&[0x10]);
    data.extend_from_slice(&[0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x01]); // -1
    data.extend_from_slice(&[0x48, 0x05]);
    data.extend_from_slice(&[0x22, 0x02, 0xAB, 0xCD]);
    let events = parse(&record(&data)).unwrap();
    assert_eq!(
        events,
        vec![Event {
            wall_time: 7.0,
            step: -1,
            what: What::Other
        }]
    );
}
