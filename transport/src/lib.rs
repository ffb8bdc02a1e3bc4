//! How the needle-bridge processes reach each other.
//!
//! One job: moving the wire payloads between processes and waiting for them.
//! [`link`] is the seam every process loop is written against (sinks, sources,
//! and the waits: block, spin, adaptive); [`services`] is its iceoryx2 side
//! (the run's services under its prefix, their settings, and removing them);
//! [`placement`] puts a process on its CPU and priority; [`supervised`] ties a
//! process's life to the launcher's, so nothing outlives a run, and
//! [`command_line`] writes a child's command line from its own flags' type.
//! [`error`] is
//! the iceoryx2 failure the seam carries. [`alarm`] ends a blocking wait at
//! a deadline (the adaptive wait's sleep on a doorbell): the one module of
//! the project with unsafe code, for the C library's POSIX timers.
//!
//! The files depend on each other in one direction only: `error` ← `link` ←
//! `placement` ← `services`, and `alarm` ← `services`. The crate stands on `shared-types` (the payloads
//! and the clock) and on nothing else of the workspace.
#![deny(missing_docs)]

pub mod alarm;
pub mod command_line;
pub mod error;
pub mod exposure;
pub mod link;
pub mod placement;
pub mod sequenced;
pub mod services;
pub mod supervised;
pub mod tls;
