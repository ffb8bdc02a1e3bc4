use super::*;
use proptest::prelude::*;

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
        .collect()
}

/// Written by pyigtl 0.3.4: `TransformMessage([[1,0,0,10.5],[0,0,-1,-20.25],
/// [0,1,0,30],[0,0,0,1]], device_name="MarkerToScanner",
/// timestamp=1700000000.5).pack()`, header version 1.
const PYIGTL_V1: &str = "00015452414e53464f524d0000004d61726b6572546f5363616e6e657200000000006553f100800000000000000000000030831d6463f1b162b83f800000000000000000000000000000000000003f80000000000000bf8000000000000041280000c1a2000041f00000";
/// The same, header version 2, metadata {TransformStatus: OK, Seq: 42}, message id 7.
const PYIGTL_V2: &str = "00025452414e53464f524d0000004d61726b6572546f5363616e6e657200000000006553f1008000000000000000000000644122ee5412f93aa1000c001200000016000000073f800000000000000000000000000000000000003f80000000000000bf8000000000000041280000c1a2000041f000000002000f00030000000200030003000000025472616e73666f726d5374617475734f4b5365713432";

fn pyigtl_matrix() -> [[f32; 4]; 3] {
    [
        [1.0, 0.0, 0.0, 10.5],
        [0.0, 0.0, -1.0, -20.25],
        [0.0, 1.0, 0.0, 30.0],
    ]
}

fn decode_all(bytes: &[u8]) -> Result<Vec<Message>, DecodeError> {
    let mut d = Decoder::new(Limits::default());
    d.extend(bytes);
    let mut out = Vec::new();
    while let Some(m) = d.next_message()? {
        out.push(m);
    }
    d.finish()?;
    Ok(out)
}

#[test]
fn crc_is_ecma_182_check_value() {
    // The catalogue's check value of CRC-64/ECMA-182 over "123456789".
    assert_eq!(crc64(b"123456789"), 0x6c40_df5f_0b49_7347);
}

#[test]
fn reads_pyigtl_version_1() {
    let m = decode_all(&hex(PYIGTL_V1)).expect("decodes");
    assert_eq!(m.len(), 1);
    let m = &m[0];
    assert_eq!(m.version, 1);
    assert_eq!(m.device_name, "MarkerToScanner");
    assert_eq!(m.timestamp.seconds, 1_700_000_000);
    assert_eq!(m.timestamp.to_ns() % 1_000_000_000, 500_000_000);
    assert!(m.metadata.is_empty());
    assert_eq!(
        m.content,
        Content::Transform {
            matrix: pyigtl_matrix()
        }
    );
}

#[test]
fn reads_pyigtl_version_2_metadata() {
    let m = decode_all(&hex(PYIGTL_V2)).expect("decodes");
    let m = &m[0];
    assert_eq!(m.version, 2);
    assert_eq!(m.message_id, 7);
    assert_eq!(m.meta("TransformStatus"), Some("OK"));
    assert_eq!(m.meta("Seq"), Some("42"));
    assert_eq!(
        m.content,
        Content::Transform {
            matrix: pyigtl_matrix()
        }
    );
}

#[test]
fn writes_what_pyigtl_writes() {
    for (version, fixture) in [(1u16, PYIGTL_V1), (2, PYIGTL_V2)] {
        let mut message = Message::new(
            "MarkerToScanner",
            Timestamp::from_ns(1_700_000_000_500_000_000),
            Content::Transform {
                matrix: pyigtl_matrix(),
            },
        );
        message.version = version;
        if version == 2 {
            message.message_id = 7;
            message.metadata = vec![
                ("TransformStatus".into(), "OK".into()),
                ("Seq".into(), "42".into()),
            ];
        }
        let mut out = Vec::new();
        encode(&message, &mut out).expect("encodes");
        assert_eq!(out, hex(fixture), "version {version}");
    }
}

#[test]
fn status_and_position_round_trip() {
    let messages = [
        Message::new(
            "Controller",
            Timestamp::from_ns(5),
            Content::Status {
                code: status_code::TIME_OUT,
                subcode: -3,
                error_name: "StaleTracking".into(),
                message: "no usable pose for 200 ms".into(),
            },
        ),
        Message::new(
            "Marker1",
            Timestamp::from_ns(6),
            Content::Position {
                position: [1.0, -2.0, 3.5],
                quaternion: Some([0.0, 0.0, 0.0, 1.0]),
            },
        ),
        Message::new(
            "Marker2",
            Timestamp::from_ns(7),
            Content::Position {
                position: [4.0, 5.0, 6.0],
                quaternion: None,
            },
        ),
    ];
    let mut bytes = Vec::new();
    for m in &messages {
        encode(m, &mut bytes).expect("encodes");
    }
    assert_eq!(decode_all(&bytes).expect("decodes"), messages);
}

#[test]
fn a_bad_crc_is_refused_by_name() {
    let mut bytes = hex(PYIGTL_V1);
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    let err = decode_all(&bytes).expect_err("bad CRC");
    assert_eq!(err.kind(), "crc");
    assert!(err.to_string().contains("CRC mismatch"), "{err}");
    assert!(err.to_string().contains("MarkerToScanner"), "{err}");
}

#[test]
fn a_decoder_says_when_it_holds_part_of_a_message() {
    let bytes = hex(PYIGTL_V1);
    let mut d = Decoder::new(Limits::default());
    assert!(!d.mid_message());
    d.extend(&bytes[..1]);
    assert!(d.mid_message(), "one byte of a header");
    d.extend(&bytes[1..HEADER_SIZE + 3]);
    assert!(d.next_message().unwrap().is_none());
    assert!(d.mid_message(), "a header and part of its body");
    d.extend(&bytes[HEADER_SIZE + 3..]);
    assert!(d.next_message().unwrap().is_some());
    assert!(!d.mid_message(), "whole");
}

#[test]
fn an_absurd_body_size_is_refused_before_reading_it() {
    let mut bytes = hex(PYIGTL_V1)[..HEADER_SIZE].to_vec();
    bytes[42..50].copy_from_slice(&u64::MAX.to_be_bytes());
    let mut d = Decoder::new(Limits::default());
    d.extend(&bytes);
    let err = d.next_message().expect_err("too large");
    assert_eq!(err.kind(), "body_too_large");
    assert!(err.to_string().contains("18446744073709551615"), "{err}");
}

#[test]
fn unknown_types_versions_and_truncation_are_errors() {
    let mut bytes = hex(PYIGTL_V1);
    bytes[2..14].copy_from_slice(b"NONSENSE\0\0\0\0");
    assert_eq!(
        decode_all(&bytes).expect_err("unknown").to_string(),
        "unknown message type \"NONSENSE\""
    );
    let mut bytes = hex(PYIGTL_V1);
    bytes[0..2].copy_from_slice(&9u16.to_be_bytes());
    assert_eq!(decode_all(&bytes).expect_err("version").kind(), "version");
    let bytes = hex(PYIGTL_V1);
    let err = decode_all(&bytes[..bytes.len() - 5]).expect_err("truncated");
    assert_eq!(
        err.to_string(),
        "connection closed inside a message: 43 of 48 bytes of body received"
    );
    let err = decode_all(&bytes[..20]).expect_err("truncated header");
    assert_eq!(err.kind(), "truncated");
}

#[test]
fn a_transform_of_the_wrong_size_names_its_size() {
    let mut message = Message::new(
        "X",
        Timestamp::default(),
        Content::Position {
            position: [0.0; 3],
            quaternion: None,
        },
    );
    message.version = 1;
    let mut bytes = Vec::new();
    encode(&message, &mut bytes).expect("encodes");
    bytes[2..14].copy_from_slice(b"TRANSFORM\0\0\0");
    // Keep the CRC right so the size check is what fails.
    let err = decode_all(&bytes).expect_err("wrong size");
    assert_eq!(
        err.to_string(),
        "TRANSFORM message from \"X\": content is 12 bytes; TRANSFORM has 48"
    );
}

#[test]
fn other_standard_types_pass_undecoded() {
    let mut bytes = hex(PYIGTL_V1);
    bytes[2..14].copy_from_slice(b"GET_STATUS\0\0");
    let m = decode_all(&bytes).expect("decodes");
    assert_eq!(
        m[0].content,
        Content::Other {
            type_name: "GET_STATUS".into()
        }
    );
}

#[test]
fn long_device_names_are_refused_when_writing() {
    let m = Message::new(
        "ThisNameIsLongerThanTwentyBytes",
        Timestamp::default(),
        Content::Position {
            position: [0.0; 3],
            quaternion: None,
        },
    );
    assert!(matches!(
        encode(&m, &mut Vec::new()),
        Err(EncodeError::DeviceName { len: 31, .. })
    ));
}

proptest! {
    #[test]
    fn timestamps_round_trip_to_the_nanosecond(ns in 0u64..(u64::from(u32::MAX) * 1_000_000_000)) {
        prop_assert_eq!(Timestamp::from_ns(ns).to_ns(), ns);
    }

    /// Whatever is written reads back, however the stream is cut into pieces.
    #[test]
    fn round_trip_in_pieces(
        values in proptest::array::uniform12(-1e4f32..1e4),
        name in "[A-Za-z0-9]{0,20}",
        meta in proptest::collection::vec(("[a-z]{1,8}", "[ -~]{0,16}"), 0..4),
        cut in 1usize..80,
    ) {
        let matrix = [
            [values[0], values[1], values[2], values[3]],
            [values[4], values[5], values[6], values[7]],
            [values[8], values[9], values[10], values[11]],
        ];
        let mut m = Message::new(&name, Timestamp::from_ns(123_456_789), Content::Transform { matrix });
        m.metadata = meta;
        let mut bytes = Vec::new();
        encode(&m, &mut bytes).expect("encodes");
        let mut d = Decoder::new(Limits::default());
        let mut got = Vec::new();
        for piece in bytes.chunks(cut) {
            d.extend(piece);
            while let Some(x) = d.next_message().expect("decodes") {
                got.push(x);
            }
        }
        d.finish().expect("whole");
        prop_assert_eq!(got, vec![m]);
    }

    /// Random bytes never panic the decoder: they decode, wait for more, or
    /// are refused with a named kind.
    #[test]
    fn garbage_is_an_error_not_a_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let mut d = Decoder::new(Limits { max_body_bytes: 256 });
        d.extend(&bytes);
        let outcome = loop {
            match d.next_message() {
                Ok(Some(_)) => continue,
                other => break other,
            }
        };
        if let Err(e) = outcome {
            prop_assert!(!e.kind().is_empty() && !e.to_string().is_empty());
        }
    }
}

/// Written by pyigtl 0.3.4: `StringMessage("START_UP", device_name="CMD_0001",
/// timestamp=1700000000.5).pack()` (header version 1, US-ASCII).
const PYIGTL_STRING: &str = "0001535452494e47000000000000434d445f303030310000000000000000000000006553f10080000000000000000000000c094ee95247c21c8e0003000853544152545f5550";
/// Written by pyigtl 0.3.4: a POINT list of T1 (1.5, −2, 3), red, 2 mm and
/// T2 (4, 5, 6.25), green at half alpha, 3 mm, both in group GROUP_0.
const PYIGTL_POINT: &str = "0001504f494e540000000000000046000000000000000000000000000000000000006553f100800000000000000000000110c613897a3e34aaff5431000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000047524f55505f3000000000000000000000000000000000000000000000000000ff0000ff3fc00000c0000000404000004000000000000000000000000000000000000000000000005432000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000047524f55505f300000000000000000000000000000000000000000000000000000ff00804080000040a0000040c80000404000000000000000000000000000000000000000000000";

#[test]
fn reads_and_writes_pyigtl_string() {
    let bytes = hex(PYIGTL_STRING);
    let m = decode_all(&bytes).unwrap().remove(0);
    assert_eq!(m.device_name, "CMD_0001");
    assert_eq!(
        m.content,
        Content::String {
            encoding: 3,
            text: "START_UP".into()
        }
    );
    let mut out = Vec::new();
    encode(&m, &mut out).unwrap();
    assert_eq!(out, bytes);
}

#[test]
fn reads_and_writes_pyigtl_point_list() {
    let bytes = hex(PYIGTL_POINT);
    let m = decode_all(&bytes).unwrap().remove(0);
    let Content::Point { points } = &m.content else {
        panic!("not a point list: {m:?}");
    };
    assert_eq!(points.len(), 2);
    assert_eq!(points[0].name, "T1");
    assert_eq!(points[0].group, "GROUP_0");
    assert_eq!(points[0].rgba, [255, 0, 0, 255]);
    assert_eq!(points[0].position, [1.5, -2.0, 3.0]);
    assert_eq!(points[0].diameter, 2.0);
    assert_eq!(points[1].name, "T2");
    assert_eq!(points[1].position, [4.0, 5.0, 6.25]);
    assert_eq!(points[1].rgba, [0, 255, 0, 128]);
    let mut out = Vec::new();
    encode(&m, &mut out).unwrap();
    assert_eq!(out, bytes);
}

#[test]
fn refuses_strings_and_points_that_do_not_fit() {
    let mut m = decode_all(&hex(PYIGTL_STRING)).unwrap().remove(0);
    // A length field longer than the body.
    let mut body = vec![0, 3, 0, 9];
    body.extend_from_slice(b"START_UP");
    let header = Header {
        version: 1,
        type_name: "STRING".into(),
        device_name: "CMD_1".into(),
        timestamp: m.timestamp,
        body_size: body.len() as u64,
        crc: crc64(&body),
    };
    let e = decode_body(&header, &body).unwrap_err();
    assert!(e.to_string().contains("length field says 4 + 9"), "{e}");
    // Not ASCII, said to be.
    let body = [0, 3, 0, 2, 0xc3, 0xa9];
    let header = Header {
        body_size: 6,
        crc: crc64(&body),
        ..header
    };
    let e = decode_body(&header, &body).unwrap_err();
    assert!(e.to_string().contains("not valid in its encoding 3"), "{e}");
    // A POINT body that is not whole elements.
    let body = vec![0u8; 137];
    let header = Header {
        type_name: "POINT".into(),
        body_size: 137,
        crc: crc64(&body),
        ..header
    };
    let e = decode_body(&header, &body).unwrap_err();
    assert!(e.to_string().contains("multiple of 136"), "{e}");
    // A point name longer than its field cannot be written.
    m.content = Content::Point {
        points: vec![PointElement {
            name: "x".repeat(65),
            group: String::new(),
            rgba: [0; 4],
            position: [0.0; 3],
            diameter: 0.0,
            owner: String::new(),
        }],
    };
    let e = encode(&m, &mut Vec::new()).unwrap_err();
    assert_eq!(
        e,
        EncodeError::TooLong {
            field: "point name",
            len: 65,
            max: 64
        }
    );
}
