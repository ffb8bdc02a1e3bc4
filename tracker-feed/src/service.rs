//! The feed's paced publishing, written once against the transport seam
//! ([`transport::link`]): `tracker-feed replay` publishes a file with it,
//! and `guidance bench` its open-loop load.
//!
//! This is the one part of the crate that is not pure: it sleeps to a
//! schedule and stamps with the clock. A tracker is a sensor that sleeps
//! between frames, so the feed never busy-polls unless told to; it sleeps to
//! an absolute deadline (`clock_nanosleep`, timer slack 1 ns), stamps each
//! sample as it sends it, and records how late that was against the
//! schedule (`feed_lateness`), apart from the pipeline's hops. A late feed
//! catches up without waiting for anyone, so a stall shows in the latency of
//! every sample queued behind it.

use shared_types::clock::{monotonic_ns, precise_sleeps, sleep_until_ns, thread_cpu_ns};
use shared_types::figures::FeedFigures;
use shared_types::process::Process;
use shared_types::process_stats::ProcessStats;
use shared_types::stats::Latency;
use shared_types::wire::{JointState, MarkerSample};
use transport::link::{LinkError, Sink};

/// The hop name of the feed's lateness against its schedule.
pub const FEED_LATENESS: &str = "feed_lateness";

/// Waits until `due_ns`: an absolute sleep, or a spin with `spin`. False if
/// `stop` asked to stop meanwhile.
pub fn pace_until(due_ns: u64, spin: bool, stop: &impl Fn() -> bool) -> bool {
    loop {
        if stop() {
            return false;
        }
        let now = monotonic_ns();
        if now >= due_ns {
            return true;
        }
        if spin {
            for _ in 0..64 {
                std::hint::spin_loop();
            }
        } else {
            // A signal ends the sleep early: `stop` and the clock are read again.
            sleep_until_ns(due_ns);
        }
    }
}

/// A payload the feed stamps as it sends it.
pub trait Stamped {
    /// The payload sent at `now_ns`.
    fn stamp(&mut self, now_ns: u64);
}

impl Stamped for MarkerSample {
    /// Acquired and published now: a replayed file has no latency to add.
    fn stamp(&mut self, now_ns: u64) {
        self.acquired_ns = now_ns;
        self.published_ns = now_ns;
    }
}

impl Stamped for JointState {
    fn stamp(&mut self, now_ns: u64) {
        self.acquired_ns = now_ns;
    }
}

/// Publishes each `(due_ns, sample)` of `schedule` at its due time (on the
/// monotonic clock), stamped as it is sent ([`Stamped`]), until the schedule
/// ends or `stop` says so. Returns the stats (samples published, the
/// `feed_lateness` hop) and the figures: the CPU used and the time from the
/// first sample to the last.
pub fn publish_paced<T: Stamped>(
    sink: &mut impl Sink<T>,
    schedule: impl IntoIterator<Item = (u64, T)>,
    spin: bool,
    stop: impl Fn() -> bool,
) -> Result<(ProcessStats, FeedFigures), LinkError> {
    precise_sleeps();
    let mut stats = ProcessStats::new(Process::TrackerFeed);
    let mut lateness = Latency::default();
    let cpu_start = thread_cpu_ns();
    let (mut first, mut last) = (None, 0u64);
    for (due, mut sample) in schedule {
        if !pace_until(due, spin, &stop) {
            break;
        }
        let now = monotonic_ns();
        sample.stamp(now);
        lateness.record(now.saturating_sub(due));
        sink.send(sample)?;
        stats.published += 1;
        first.get_or_insert(now);
        last = now;
    }
    stats.set_hop(FEED_LATENESS, &lateness);
    let figures = FeedFigures {
        cpu_ns: Some(thread_cpu_ns() - cpu_start),
        elapsed_ns: Some(first.map_or(0, |f| last - f)),
        ..FeedFigures::default()
    };
    Ok((stats, figures))
}
