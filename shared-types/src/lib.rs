//! What the needle-bridge processes share, defined once.
//!
//! This is the ground floor every process crate stands on: the formats of the
//! files that pass between them and their users. The feed CSV ([`feed`]) is what
//! tracker-feed replays and records and what calibration reads, the joint-state
//! CSV ([`joints`]) what the encoders read beside it; the calibration
//! JSON ([`calibration`]) is what `registration calibrate` writes and both
//! registration and controller read.
//!
//! The wire payloads ([`wire`]), the transport seam every process loop is
//! written against ([`link`]), the service names and iceoryx2 side of it
//! ([`transport`]), the clock ([`clock`]) and the latency and accounting
//! figures every process reports ([`stats`]) live here too.
//!
//! The key decision: readers and writers work on `std::io::Read`/`Write` and a
//! source name used only in messages, never on paths. Opening files is the
//! binaries' job, so this crate stays free of I/O policy and every error can
//! still say which file, which line and which column is wrong.
#![deny(missing_docs)]

pub mod calibration;
pub mod cli;
pub mod clock;
pub mod feed;
pub mod joints;
mod lines;
pub mod link;
pub mod placement;
pub mod plus;
pub mod staleness;
pub mod stats;
pub mod supervised;
pub mod targets;
pub mod transport;
pub mod wire;

/// The most markers a sample can carry (the wire payload's fixed capacity).
pub const MAX_MARKERS: usize = 8;
/// The fewest markers that define a marker frame.
pub const MIN_MARKERS: usize = 3;
