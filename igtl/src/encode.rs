//! Messages to bytes: the header, the version-2 extended header and
//! metadata, and each body.

use super::*;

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
