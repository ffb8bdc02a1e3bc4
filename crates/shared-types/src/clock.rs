//! The one clock: `CLOCK_MONOTONIC`, in nanoseconds.
//!
//! Every process on a host reads the same monotonic clock, so a hop's latency
//! is the receiver's reading minus the stamp in the payload. The pure libraries
//! never call this; the process shells stamp and pass times in.

/// Nanoseconds of `CLOCK_MONOTONIC`.
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64
}
