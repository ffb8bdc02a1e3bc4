//! Every file needle-bridge reads or writes, each with its error type.
//!
//! One job: the formats of the files that pass between the processes and their
//! users. The feed CSV ([`feed`]) is what tracker-feed replays and records and
//! what calibration reads, the joint-state CSV ([`joints`]) what the encoders
//! read beside it; the calibration JSON ([`calibration`]) is what
//! `registration calibrate` writes and both registration and controller read,
//! and whose measured `timing` holds the drives' transmissions
//! ([`transmissions`], which the drive host and the controller read);
//! targets come as CSV or Slicer markups ([`targets`]), recordings from PLUS
//! as sequence files ([`plus`]); the simulator's recordings are described
//! by what [`outputs`] holds. [`cli`] parses the values the command lines
//! share.
//!
//! The key decision: readers and writers work on `std::io::Read`/`Write` and a
//! source name used only in messages, never on paths (the few `read_file`
//! helpers only open a path and name it). Opening files is the binaries' job,
//! so this crate stays free of I/O policy and every error can still say which
//! file, which line and which column is wrong. Every reader here is a fuzz
//! target (`fuzz/`).
//!
//! Depends on `shared-types` only (a feed row maps to a wire payload).
#![deny(missing_docs)]

pub mod calibration;
pub mod cli;
pub mod feed;
pub mod joints;
mod lines;
pub mod outputs;
pub mod plus;
pub mod targets;
pub mod transmissions;
