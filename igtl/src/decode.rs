//! Bytes to messages, checked as they are read: the header, its CRC, the
//! body's size against the limits before any of it is buffered, and each
//! body as its type reads.

use super::*;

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
