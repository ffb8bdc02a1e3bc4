//! A small OpenIGTLink codec: the 58-byte header (versions 1 and 2), the
//! version-2 extended header and metadata, and the bodies needle-bridge uses
//! (TRANSFORM, POSITION, STATUS). Everything is big-endian; the header's CRC is
//! CRC-64 with the ECMA-182 polynomial over the whole body, as the reference
//! library computes it, and it is checked on every message received.
//!
//! Pure: bytes in, messages out, no sockets and no clocks. A [`Decoder`] takes
//! bytes as they arrive and yields whole messages; it refuses a body larger
//! than its [`Limits`] before buffering any of it, so a peer cannot make it
//! allocate more than the limit.
//!
//! Why not the `openigtlink-rust` crate: see `docs/decisions.md` ("OpenIGTLink").
//!
//! Ground floor: it depends on no crate of the workspace.

use crc::{CRC_64_ECMA_182, Crc};

/// The header's size on the wire (bytes).
pub const HEADER_SIZE: usize = 58;
/// The version-2 extended header's size as this codec writes it (bytes).
pub const EXTENDED_HEADER_SIZE: usize = 12;
/// Longest device name (bytes, null-padded on the wire).
pub const MAX_DEVICE_NAME: usize = 20;
const TYPE_NAME_SIZE: usize = 12;
const STATUS_ERROR_NAME_SIZE: usize = 20;
/// Metadata value encodings (IANA MIBenum) this codec reads and writes.
const ENCODING_US_ASCII: u16 = 3;
const ENCODING_UTF8: u16 = 106;

const CRC64: Crc<u64> = Crc::<u64>::new(&CRC_64_ECMA_182);

/// The CRC-64 (ECMA-182, no reflection, zero init and xor) of `bytes`.
pub fn crc64(bytes: &[u8]) -> u64 {
    CRC64.checksum(bytes)
}

/// Message types of the OpenIGTLink standard (versions 1–3) this codec
/// recognises but does not decode: they are passed on as
/// [`Content::Other`], so a peer that also sends images or queries is not
/// cut off. Anything else is an unknown type, and an error.
const OTHER_STANDARD_TYPES: &[&str] = &[
    "IMAGE",
    "IMGMETA",
    "LBMETA",
    "COLORT",
    "POINT",
    "TRAJ",
    "TDATA",
    "QTDATA",
    "STRING",
    "SENSOR",
    "NDARRAY",
    "POLYDATA",
    "CAPABILITY",
    "BIND",
    "COMMAND",
    "RTS_COMMAND",
    "VIDEO",
    "VIDEOMETA",
];

/// One OpenIGTLink timestamp: seconds and a binary fraction of a second (2⁻³² s).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Timestamp {
    /// Whole seconds (usually since the Unix epoch).
    pub seconds: u32,
    /// Fraction of a second, in units of 2⁻³² s.
    pub fraction: u32,
}

impl Timestamp {
    /// From nanoseconds (of whatever epoch the caller uses).
    pub fn from_ns(ns: u64) -> Self {
        let seconds = (ns / 1_000_000_000) as u32;
        let sub_ns = ns % 1_000_000_000;
        Self {
            seconds,
            fraction: ((sub_ns << 32) / 1_000_000_000) as u32,
        }
    }

    /// In nanoseconds, rounded (so `from_ns(t).to_ns() == t`).
    pub fn to_ns(self) -> u64 {
        u64::from(self.seconds) * 1_000_000_000
            + ((u64::from(self.fraction) * 1_000_000_000 + (1 << 31)) >> 32)
    }
}

/// What a message carries.
#[derive(Debug, Clone, PartialEq)]
pub enum Content {
    /// A rigid transform: the upper 3×4 of the homogeneous matrix, row by row
    /// (rotation columns then translation, millimetres).
    Transform {
        /// Rows 0–2 of the 4×4 matrix.
        matrix: [[f32; 4]; 3],
    },
    /// A position (mm) and, when the sender gave one, a unit quaternion
    /// (x, y, z, w; a 24-byte body carries x, y, z and implies w ≥ 0).
    Position {
        /// Position (mm).
        position: [f32; 3],
        /// Orientation, where sent.
        quaternion: Option<[f32; 4]>,
    },
    /// A device status.
    Status {
        /// Status code (1 OK, 2 unknown error, … 19 exiting; see [`status_code`]).
        code: u16,
        /// Device-specific sub-code.
        subcode: i64,
        /// A short error name (at most 20 bytes).
        error_name: String,
        /// The message text.
        message: String,
    },
    /// A text (the ProstateBRP workflow's commands and replies).
    String {
        /// The IANA MIBenum of the text's encoding (3 US-ASCII, 106 UTF-8).
        encoding: u16,
        /// The text.
        text: String,
    },
    /// A list of points (3D Slicer sends a markups point list as one).
    Point {
        /// The points, in order.
        points: Vec<PointElement>,
    },
    /// A standard type this codec does not decode; its content is skipped.
    Other {
        /// The type name from the header.
        type_name: String,
    },
}

impl Content {
    /// The header's type name for this content.
    pub fn type_name(&self) -> &str {
        match self {
            Content::Transform { .. } => "TRANSFORM",
            Content::Position { .. } => "POSITION",
            Content::Status { .. } => "STATUS",
            Content::String { .. } => "STRING",
            Content::Point { .. } => "POINT",
            Content::Other { type_name } => type_name,
        }
    }
}

/// Bytes of one POINT element: name[64], group[32], RGBA u8×4, XYZ f32×3,
/// diameter f32, owner[20].
pub const POINT_ELEMENT_SIZE: usize = 136;

/// One point of a POINT message.
#[derive(Debug, Clone, PartialEq)]
pub struct PointElement {
    /// The point's name (a markup's label; at most 64 bytes).
    pub name: String,
    /// Its group (at most 32 bytes).
    pub group: String,
    /// Colour, RGBA.
    pub rgba: [u8; 4],
    /// Position (mm).
    pub position: [f32; 3],
    /// Diameter (mm).
    pub diameter: f32,
    /// The image it belongs to (at most 20 bytes).
    pub owner: String,
}

/// STATUS codes of the standard, by name.
pub mod status_code {
    /// Everything is fine.
    pub const OK: u16 = 1;
    /// An error without a better code.
    pub const UNKNOWN_ERROR: u16 = 2;
    /// Not permitted (the ProstateBRP workflow: a transition not allowed,
    /// a command from a client that does not control the robot).
    pub const ACCESS_DENIED: u16 = 5;
    /// Something took too long.
    pub const TIME_OUT: u16 = 7;
    /// A configuration that cannot be used (a calibration that is not
    /// rigid, a target out of reach).
    pub const CONFIG_ERROR: u16 = 10;
    /// A command the device cannot carry out.
    pub const ILLEGAL_INSTRUCTION: u16 = 12;
    /// The device cannot serve yet.
    pub const DEVICE_NOT_READY: u16 = 13;
    /// The hardware failed (a drive fault: a stall, an encoder frozen, lost
    /// or jumped, a limit switch).
    pub const HARDWARE_FAULT: u16 = 18;
    /// The invalid code (the ProstateBRP workflow answers an unknown
    /// STRING with it).
    pub const INVALID: u16 = 0;
}

/// One message.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    /// Header version: 1 (no extended header, no metadata) or 2.
    pub version: u16,
    /// The device name (at most 20 bytes of UTF-8).
    pub device_name: String,
    /// When the content was valid.
    pub timestamp: Timestamp,
    /// The version-2 message id (0 in version 1).
    pub message_id: u32,
    /// Version-2 metadata, key and value, in order.
    pub metadata: Vec<(String, String)>,
    /// The body.
    pub content: Content,
}

impl Message {
    /// A version-2 message with no metadata and id 0.
    pub fn new(device_name: &str, timestamp: Timestamp, content: Content) -> Self {
        Self {
            version: 2,
            device_name: device_name.to_string(),
            timestamp,
            message_id: 0,
            metadata: Vec::new(),
            content,
        }
    }

    /// The value of metadata `key`, if present.
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// A message that cannot be written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The device name does not fit the header.
    #[error("device name {name:?} is {len} bytes; the header holds at most 20")]
    DeviceName {
        /// The name.
        name: String,
        /// Its length in bytes.
        len: usize,
    },
    /// Version 1 has nowhere to put metadata.
    #[error("metadata needs header version 2 (this message is version {0})")]
    MetadataInVersion1(u16),
    /// Only versions 1 and 2 are written.
    #[error("header version {0} is not written by this codec (1 or 2)")]
    Version(u16),
    /// A field is too long for its place on the wire.
    #[error("{field} is {len} bytes, more than the {max} it may have")]
    TooLong {
        /// Which field.
        field: &'static str,
        /// Its length.
        len: usize,
        /// The most it may be.
        max: usize,
    },
    /// Content of an undecoded type cannot be written.
    #[error(
        "cannot write a {0} message: this codec writes TRANSFORM, POSITION, STATUS, STRING and POINT"
    )]
    Unwritable(String),
}

/// The version-2 metadata: its header (count, then per entry key size,
/// value encoding and value size) and its body (keys and values).
fn encode_metadata(metadata: &[(String, String)]) -> Result<(Vec<u8>, Vec<u8>), EncodeError> {
    let mut meta_header = Vec::new();
    let mut meta_body = Vec::new();
    let count = metadata.len();
    if count > usize::from(u16::MAX) {
        return Err(EncodeError::TooLong {
            field: "metadata count",
            len: count,
            max: usize::from(u16::MAX),
        });
    }
    meta_header.extend_from_slice(&(count as u16).to_be_bytes());
    for (key, value) in metadata {
        if key.len() > usize::from(u16::MAX) {
            return Err(EncodeError::TooLong {
                field: "metadata key",
                len: key.len(),
                max: usize::from(u16::MAX),
            });
        }
        let encoding = if value.is_ascii() {
            ENCODING_US_ASCII
        } else {
            ENCODING_UTF8
        };
        meta_header.extend_from_slice(&(key.len() as u16).to_be_bytes());
        meta_header.extend_from_slice(&encoding.to_be_bytes());
        meta_header.extend_from_slice(&(value.len() as u32).to_be_bytes());
        meta_body.extend_from_slice(key.as_bytes());
        meta_body.extend_from_slice(value.as_bytes());
    }
    Ok((meta_header, meta_body))
}

/// The body of `content`, to the end of `out`.
fn encode_content(content: &Content, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    match content {
        Content::Transform { matrix } => {
            // Column by column: R11 R21 R31, R12 R22 R32, R13 R23 R33, TX TY TZ.
            for col in 0..4 {
                for row in matrix {
                    out.extend_from_slice(&row[col].to_be_bytes());
                }
            }
        }
        Content::Position {
            position,
            quaternion,
        } => {
            for v in position {
                out.extend_from_slice(&v.to_be_bytes());
            }
            for v in quaternion.iter().flatten() {
                out.extend_from_slice(&v.to_be_bytes());
            }
        }
        Content::Status {
            code,
            subcode,
            error_name,
            message: text,
        } => {
            if error_name.len() > STATUS_ERROR_NAME_SIZE {
                return Err(EncodeError::TooLong {
                    field: "status error name",
                    len: error_name.len(),
                    max: STATUS_ERROR_NAME_SIZE,
                });
            }
            out.extend_from_slice(&code.to_be_bytes());
            out.extend_from_slice(&subcode.to_be_bytes());
            let mut field = [0u8; STATUS_ERROR_NAME_SIZE];
            field[..error_name.len()].copy_from_slice(error_name.as_bytes());
            out.extend_from_slice(&field);
            out.extend_from_slice(text.as_bytes());
            out.push(0);
        }
        Content::String { encoding, text } => {
            if text.len() > usize::from(u16::MAX) {
                return Err(EncodeError::TooLong {
                    field: "string",
                    len: text.len(),
                    max: usize::from(u16::MAX),
                });
            }
            out.extend_from_slice(&encoding.to_be_bytes());
            out.extend_from_slice(&(text.len() as u16).to_be_bytes());
            out.extend_from_slice(text.as_bytes());
        }
        Content::Point { points } => {
            for p in points {
                put_text(out, &p.name, 64, "point name")?;
                put_text(out, &p.group, 32, "point group")?;
                out.extend_from_slice(&p.rgba);
                for v in p.position {
                    out.extend_from_slice(&v.to_be_bytes());
                }
                out.extend_from_slice(&p.diameter.to_be_bytes());
                put_text(out, &p.owner, 20, "point owner")?;
            }
        }
        Content::Other { type_name } => return Err(EncodeError::Unwritable(type_name.clone())),
    }
    Ok(())
}

/// Writes `message` to the end of `out` (header, then body).
pub fn encode(message: &Message, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    let name = message.device_name.as_bytes();
    if name.len() > MAX_DEVICE_NAME {
        return Err(EncodeError::DeviceName {
            name: message.device_name.clone(),
            len: name.len(),
        });
    }
    match message.version {
        1 if !message.metadata.is_empty() => {
            return Err(EncodeError::MetadataInVersion1(1));
        }
        1 | 2 => {}
        v => return Err(EncodeError::Version(v)),
    }
    let start = out.len();
    out.resize(start + HEADER_SIZE, 0);
    let body_start = out.len();

    // Metadata, built first so the extended header can give its sizes.
    let (meta_header, meta_body) = if message.version >= 2 {
        let (meta_header, meta_body) = encode_metadata(&message.metadata)?;
        out.extend_from_slice(&(EXTENDED_HEADER_SIZE as u16).to_be_bytes());
        out.extend_from_slice(&(meta_header.len() as u16).to_be_bytes());
        out.extend_from_slice(&(meta_body.len() as u32).to_be_bytes());
        out.extend_from_slice(&message.message_id.to_be_bytes());
        (meta_header, meta_body)
    } else {
        (Vec::new(), Vec::new())
    };
    encode_content(&message.content, out)?;
    out.extend_from_slice(&meta_header);
    out.extend_from_slice(&meta_body);

    let body_size = (out.len() - body_start) as u64;
    let crc = crc64(&out[body_start..]);
    let header = &mut out[start..body_start];
    header[0..2].copy_from_slice(&message.version.to_be_bytes());
    header[2..2 + message.content.type_name().len()]
        .copy_from_slice(message.content.type_name().as_bytes());
    header[14..14 + name.len()].copy_from_slice(name);
    header[34..38].copy_from_slice(&message.timestamp.seconds.to_be_bytes());
    header[38..42].copy_from_slice(&message.timestamp.fraction.to_be_bytes());
    header[42..50].copy_from_slice(&body_size.to_be_bytes());
    header[50..58].copy_from_slice(&crc.to_be_bytes());
    Ok(())
}

/// A null-padded text field of `size` bytes.
fn put_text(
    out: &mut Vec<u8>,
    text: &str,
    size: usize,
    field: &'static str,
) -> Result<(), EncodeError> {
    if text.len() > size {
        return Err(EncodeError::TooLong {
            field,
            len: text.len(),
            max: size,
        });
    }
    out.extend_from_slice(text.as_bytes());
    out.resize(out.len() + size - text.len(), 0);
    Ok(())
}

/// The header of a message, read and checked before its body is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    /// 1, 2 or 3 (3 has the layout of 2).
    pub version: u16,
    /// The message type.
    pub type_name: String,
    /// The device name.
    pub device_name: String,
    /// The timestamp.
    pub timestamp: Timestamp,
    /// Bytes of body that follow.
    pub body_size: u64,
    /// CRC-64 of the body, as the sender computed it.
    pub crc: u64,
}

/// Bounds on what a [`Decoder`] accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest body accepted (bytes); larger is refused before it is read.
    pub max_body_bytes: u64,
}

impl Default for Limits {
    /// 1 MiB: far above any TRANSFORM, POSITION or STATUS, and above the
    /// small images a tracker server may interleave.
    fn default() -> Self {
        Self {
            max_body_bytes: 1 << 20,
        }
    }
}

/// Why received bytes are not a message. Every variant ends the connection
/// it came from: after it, the stream's framing cannot be trusted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The header's version is not one this codec reads.
    #[error("header version {0} is not supported (1, 2 or 3)")]
    Version(u16),
    /// A header text field is not null-padded UTF-8.
    #[error("header field {field} is not null-padded text: {bytes:02x?}")]
    HeaderText {
        /// `type` or `device name`.
        field: &'static str,
        /// The raw field.
        bytes: Vec<u8>,
    },
    /// Not a message type of the standard.
    #[error("unknown message type {0:?}")]
    UnknownType(String),
    /// The header announces more body than the limit.
    #[error(
        "{type_name} message announces a body of {body_size} bytes, more than the {limit}-byte limit"
    )]
    BodyTooLarge {
        /// Type from the header.
        type_name: String,
        /// Announced body size.
        body_size: u64,
        /// The limit.
        limit: u64,
    },
    /// The body's CRC differs from the header's.
    #[error(
        "{type_name} message from {device_name:?}: CRC mismatch (header {header:#018x}, body {computed:#018x})"
    )]
    Crc {
        /// Type.
        type_name: String,
        /// Device.
        device_name: String,
        /// CRC in the header.
        header: u64,
        /// CRC of the body received.
        computed: u64,
    },
    /// The body does not have the layout its type and header say.
    #[error("{type_name} message from {device_name:?}: {reason}")]
    Body {
        /// Type.
        type_name: String,
        /// Device.
        device_name: String,
        /// What is wrong.
        reason: String,
    },
    /// The stream ended inside a message.
    #[error("connection closed inside a message: {have} of {need} bytes of {part} received")]
    Truncated {
        /// `header` or `body`.
        part: &'static str,
        /// Bytes received of it.
        have: usize,
        /// Bytes it should have.
        need: usize,
    },
}

impl DecodeError {
    /// A short name for counting errors by kind.
    pub fn kind(&self) -> &'static str {
        match self {
            DecodeError::Version(_) => "version",
            DecodeError::HeaderText { .. } => "header_text",
            DecodeError::UnknownType(_) => "unknown_type",
            DecodeError::BodyTooLarge { .. } => "body_too_large",
            DecodeError::Crc { .. } => "crc",
            DecodeError::Body { .. } => "bad_body",
            DecodeError::Truncated { .. } => "truncated",
        }
    }
}

fn header_text(bytes: &[u8], field: &'static str) -> Result<String, DecodeError> {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    let bad = || DecodeError::HeaderText {
        field,
        bytes: bytes.to_vec(),
    };
    if bytes[end..].iter().any(|&b| b != 0) {
        return Err(bad());
    }
    std::str::from_utf8(&bytes[..end])
        .map(str::to_string)
        .map_err(|_| bad())
}

fn be_u16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}
fn be_u32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}
fn be_u64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_be_bytes(a)
}
fn be_f32(b: &[u8], at: usize) -> f32 {
    f32::from_bits(be_u32(b, at))
}

/// Reads and checks a header: version, text fields, known type, body size
/// within `limits`.
pub fn decode_header(bytes: &[u8; HEADER_SIZE], limits: &Limits) -> Result<Header, DecodeError> {
    let version = be_u16(bytes, 0);
    if !(1..=3).contains(&version) {
        return Err(DecodeError::Version(version));
    }
    let type_name = header_text(&bytes[2..2 + TYPE_NAME_SIZE], "type")?;
    let device_name = header_text(&bytes[14..14 + MAX_DEVICE_NAME], "device name")?;
    let known = matches!(
        type_name.as_str(),
        "TRANSFORM" | "POSITION" | "STATUS" | "STRING" | "POINT"
    ) || standard_other(&type_name);
    if !known {
        return Err(DecodeError::UnknownType(type_name));
    }
    let body_size = be_u64(bytes, 42);
    if body_size > limits.max_body_bytes {
        return Err(DecodeError::BodyTooLarge {
            type_name,
            body_size,
            limit: limits.max_body_bytes,
        });
    }
    Ok(Header {
        version,
        type_name,
        device_name,
        timestamp: Timestamp {
            seconds: be_u32(bytes, 34),
            fraction: be_u32(bytes, 38),
        },
        body_size,
        crc: be_u64(bytes, 50),
    })
}

/// A standard type this codec passes on undecoded: one of the list, or a
/// query / start / stop / ready-to-send (`GET_`, `STT_`, `STP_`, `RTS_`) of a
/// standard type.
fn standard_other(type_name: &str) -> bool {
    let base = ["GET_", "STT_", "STP_", "RTS_"]
        .iter()
        .find_map(|p| type_name.strip_prefix(p))
        .unwrap_or(type_name);
    OTHER_STANDARD_TYPES.contains(&base) || matches!(base, "TRANSFORM" | "POSITION" | "STATUS")
}

/// Decodes a body for `header`: checks the CRC, then the extended header and
/// metadata (version ≥ 2), then the content.
pub fn decode_body(header: &Header, body: &[u8]) -> Result<Message, DecodeError> {
    let computed = crc64(body);
    if computed != header.crc {
        return Err(DecodeError::Crc {
            type_name: header.type_name.clone(),
            device_name: header.device_name.clone(),
            header: header.crc,
            computed,
        });
    }
    let bad = |reason: String| DecodeError::Body {
        type_name: header.type_name.clone(),
        device_name: header.device_name.clone(),
        reason,
    };
    let (content, message_id, metadata) = if header.version >= 2 {
        if body.len() < EXTENDED_HEADER_SIZE {
            return Err(bad(format!(
                "body of {} bytes has no room for the {EXTENDED_HEADER_SIZE}-byte extended header",
                body.len()
            )));
        }
        let ext_size = usize::from(be_u16(body, 0));
        let meta_header_size = usize::from(be_u16(body, 2));
        let meta_body_size = be_u32(body, 4) as usize;
        let message_id = be_u32(body, 8);
        let meta_size = meta_header_size + meta_body_size;
        if ext_size < EXTENDED_HEADER_SIZE || ext_size + meta_size > body.len() {
            return Err(bad(format!(
                "extended header ({ext_size} bytes) and metadata ({meta_size} bytes) do not fit the {}-byte body",
                body.len()
            )));
        }
        let content_end = body.len() - meta_size;
        let metadata = decode_metadata(
            &body[content_end..content_end + meta_header_size],
            &body[content_end + meta_header_size..],
        )
        .map_err(bad)?;
        (&body[ext_size..content_end], message_id, metadata)
    } else {
        (body, 0, Vec::new())
    };
    let content = decode_content(&header.type_name, content).map_err(bad)?;
    Ok(Message {
        version: header.version,
        device_name: header.device_name.clone(),
        timestamp: header.timestamp,
        message_id,
        metadata,
        content,
    })
}

fn decode_metadata(index: &[u8], data: &[u8]) -> Result<Vec<(String, String)>, String> {
    if index.is_empty() && data.is_empty() {
        return Ok(Vec::new());
    }
    if index.len() < 2 {
        return Err(format!(
            "metadata index of {} bytes has no entry count",
            index.len()
        ));
    }
    let count = usize::from(be_u16(index, 0));
    if index.len() != 2 + 8 * count {
        return Err(format!(
            "metadata index is {} bytes, but {count} entries need {}",
            index.len(),
            2 + 8 * count
        ));
    }
    let mut entries = Vec::with_capacity(count);
    let mut at = 0usize;
    for i in 0..count {
        let e = 2 + 8 * i;
        let key_size = usize::from(be_u16(index, e));
        let encoding = be_u16(index, e + 2);
        let value_size = be_u32(index, e + 4) as usize;
        let end = at + key_size + value_size;
        if end > data.len() {
            return Err(format!(
                "metadata entry {i} ends at byte {end} of {} bytes of metadata",
                data.len()
            ));
        }
        let key = std::str::from_utf8(&data[at..at + key_size])
            .map_err(|_| format!("metadata key {i} is not UTF-8"))?;
        let raw = &data[at + key_size..end];
        let value = match encoding {
            ENCODING_US_ASCII | ENCODING_UTF8 => std::str::from_utf8(raw)
                .map_err(|_| format!("metadata value of {key:?} is not text"))?,
            other => {
                return Err(format!(
                    "metadata value of {key:?} has encoding {other}; US-ASCII (3) or UTF-8 (106) is read"
                ));
            }
        };
        entries.push((key.to_string(), value.to_string()));
        at = end;
    }
    if at != data.len() {
        return Err(format!(
            "{} bytes of metadata left over after {count} entries",
            data.len() - at
        ));
    }
    Ok(entries)
}

fn decode_content(type_name: &str, c: &[u8]) -> Result<Content, String> {
    let need = |sizes: &str| format!("content is {} bytes; {type_name} has {sizes}", c.len());
    match type_name {
        "TRANSFORM" => {
            if c.len() != 48 {
                return Err(need("48"));
            }
            let mut matrix = [[0f32; 4]; 3];
            for (col, chunk) in c.chunks_exact(12).enumerate() {
                for (row, m) in matrix.iter_mut().enumerate() {
                    m[col] = be_f32(chunk, 4 * row);
                }
            }
            Ok(Content::Transform { matrix })
        }
        "POSITION" => {
            if !matches!(c.len(), 12 | 24 | 28) {
                return Err(need("12, 24 or 28"));
            }
            let position = [be_f32(c, 0), be_f32(c, 4), be_f32(c, 8)];
            match c.len() {
                12 => Ok(Content::Position {
                    position,
                    quaternion: None,
                }),
                24 => {
                    let (x, y, z) = (be_f32(c, 12), be_f32(c, 16), be_f32(c, 20));
                    let w = (1.0 - (x * x + y * y + z * z)).max(0.0).sqrt();
                    Ok(Content::Position {
                        position,
                        quaternion: Some([x, y, z, w]),
                    })
                }
                28 => Ok(Content::Position {
                    position,
                    quaternion: Some([be_f32(c, 12), be_f32(c, 16), be_f32(c, 20), be_f32(c, 24)]),
                }),
                _ => Err(need("12, 24 or 28")),
            }
        }
        "STATUS" => {
            if c.len() < 31 {
                return Err(need("at least 31 (30 fixed and a null-terminated message)"));
            }
            let error_name = header_text(&c[10..30], "status error name")
                .map_err(|_| "status error name is not null-padded text".to_string())?;
            let text = &c[30..];
            let end = text
                .iter()
                .position(|&b| b == 0)
                .ok_or_else(|| "status message has no terminating null".to_string())?;
            Ok(Content::Status {
                code: be_u16(c, 0),
                subcode: be_u64(c, 2) as i64,
                error_name,
                message: std::str::from_utf8(&text[..end])
                    .map_err(|_| "status message is not UTF-8".to_string())?
                    .to_string(),
            })
        }
        "STRING" => {
            if c.len() < 4 {
                return Err(need("at least 4 (encoding and length)"));
            }
            let encoding = be_u16(c, 0);
            let len = usize::from(be_u16(c, 2));
            if c.len() != 4 + len {
                return Err(format!(
                    "content is {} bytes; its length field says 4 + {len}",
                    c.len()
                ));
            }
            let raw = &c[4..];
            let text = match encoding {
                ENCODING_US_ASCII if raw.is_ascii() => std::str::from_utf8(raw).ok(),
                ENCODING_US_ASCII => None,
                ENCODING_UTF8 => std::str::from_utf8(raw).ok(),
                other => {
                    return Err(format!(
                        "string has encoding {other}; US-ASCII (3) or UTF-8 (106) is read"
                    ));
                }
            }
            .ok_or_else(|| format!("string is not valid in its encoding {encoding}"))?;
            Ok(Content::String {
                encoding,
                text: text.to_string(),
            })
        }
        "POINT" => {
            if c.len() % POINT_ELEMENT_SIZE != 0 {
                return Err(need(&format!("a multiple of {POINT_ELEMENT_SIZE}")));
            }
            let points = c
                .chunks_exact(POINT_ELEMENT_SIZE)
                .enumerate()
                .map(|(i, e)| {
                    let text = |range: std::ops::Range<usize>, field: &'static str| {
                        header_text(&e[range], field)
                            .map_err(|_| format!("point {i}: {field} is not null-padded text"))
                    };
                    Ok(PointElement {
                        name: text(0..64, "name")?,
                        group: text(64..96, "group")?,
                        rgba: [e[96], e[97], e[98], e[99]],
                        position: [be_f32(e, 100), be_f32(e, 104), be_f32(e, 108)],
                        diameter: be_f32(e, 112),
                        owner: text(116..136, "owner")?,
                    })
                })
                .collect::<Result<Vec<_>, String>>()?;
            Ok(Content::Point { points })
        }
        other => Ok(Content::Other {
            type_name: other.to_string(),
        }),
    }
}

/// Whole messages out of a byte stream that arrives in pieces.
///
/// Holds at most one header and one body within [`Limits`] beyond the bytes
/// of the last [`Decoder::extend`]. After an error the stream is unusable and
/// the caller closes the connection.
#[derive(Debug, Default)]
pub struct Decoder {
    limits: Limits,
    buffer: Vec<u8>,
    header: Option<Header>,
}

impl Decoder {
    /// A decoder with these limits.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            buffer: Vec::new(),
            header: None,
        }
    }

    /// Appends received bytes.
    pub fn extend(&mut self, bytes: &[u8]) {
        self.buffer.extend_from_slice(bytes);
    }

    /// The next whole message, `None` if more bytes are needed.
    pub fn next_message(&mut self) -> Result<Option<Message>, DecodeError> {
        if self.header.is_none() {
            let Some(raw) = self.buffer.first_chunk::<HEADER_SIZE>() else {
                return Ok(None);
            };
            self.header = Some(decode_header(raw, &self.limits)?);
            self.buffer.drain(..HEADER_SIZE);
        }
        let Some(header) = &self.header else {
            return Ok(None);
        };
        // Bounded by the limit, which decode_header checked.
        let size = header.body_size as usize;
        if self.buffer.len() < size {
            return Ok(None);
        }
        let message = decode_body(header, &self.buffer[..size]);
        self.buffer.drain(..size);
        self.header = None;
        message.map(Some)
    }

    /// Whether it holds part of a message: bytes of one that has not
    /// arrived whole.
    pub fn mid_message(&self) -> bool {
        self.header.is_some() || !self.buffer.is_empty()
    }

    /// The stream ended: an error if it ended inside a message.
    pub fn finish(&self) -> Result<(), DecodeError> {
        match &self.header {
            Some(h) => Err(DecodeError::Truncated {
                part: "body",
                have: self.buffer.len(),
                need: h.body_size as usize,
            }),
            None if !self.buffer.is_empty() => Err(DecodeError::Truncated {
                part: "header",
                have: self.buffer.len(),
                need: HEADER_SIZE,
            }),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests;
