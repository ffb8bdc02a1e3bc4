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
//! Why not the `openigtlink-rust` crate: see `docs/decisions/0044-a-small-codec-of-our-own-on.md`.
//!
//! Ground floor: it depends on no crate of the workspace.

use crc::{CRC_64_ECMA_182, Crc};

mod decode;
mod encode;

pub use decode::{DecodeError, Decoder, Header, Limits, decode_body, decode_header};
pub use encode::{EncodeError, encode};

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

#[cfg(test)]
mod tests;
