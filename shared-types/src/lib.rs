//! What every needle-bridge process shares at run time, defined once.
//!
//! One job: the values that cross between the processes while the loop runs.
//! The wire payloads ([`wire`]) are what travels over shared memory; the clock
//! ([`clock`]) stamps them, so a hop's latency is a subtraction; the stale rule
//! ([`staleness`]) is how every consumer decides a stream has stopped; and the
//! latency and accounting figures ([`stats`]) and each process's own figures
//! ([`figures`], typed by process) are what every process reports at exit
//! ([`process_stats`]) and the launcher adds up, each process named by
//! [`process`].
//!
//! It is the ground floor and depends on no crate of the workspace. File
//! formats are `formats`, the transport (iceoryx2 services, the seam, waits,
//! placement) is `transport`; both stand on this crate.
#![deny(missing_docs)]

pub mod clock;
pub mod figures;
pub mod process;
pub mod process_stats;
pub mod staleness;
pub mod stats;
pub mod wire;

/// The most markers a sample can carry (the wire payload's fixed capacity).
pub const MAX_MARKERS: usize = 16;
/// The fewest markers that define a marker frame.
pub const MIN_MARKERS: usize = 3;
