//! The benchmark's own stages: the feed's open-loop load (through the
//! shipped paced publisher, `tracker_feed::service`), an extra subscriber
//! (a recorder, a monitor), and the two ends of the floor's ping-pong.
//! Registration and the controller are not here: the benchmark runs the
//! shipped loops, `registration::service` and `controller::service`
//! ([`super::roles`]).

use shared_types::process::Process;
use std::time::{Duration, Instant};

use shared_types::clock::monotonic_ns;
use shared_types::process_stats::ProcessStats;
use shared_types::stats::{Latency, SampleCounts, SequenceCheck, SequenceTracker};
use shared_types::wire::MarkerSample;
use transport::link::{LinkError, Sink, Source, Wait, Waker};
use transport::services::stop_requested;

pub use tracker_feed::service::FEED_LATENESS;

/// Round trip of one payload, there and back (the transport floor).
pub const ROUND_TRIP: &str = "round_trip";

/// How long the feed keeps its publisher after the last sample.
pub const FEED_LINGER: Duration = Duration::from_millis(200);

/// How long a stage waits for its peers to connect.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);

/// Waits until `sink` has `wanted` subscribers.
pub fn await_subscribers<T>(
    sink: &mut impl Sink<T>,
    wanted: usize,
    what: &str,
) -> Result<(), LinkError> {
    let start = Instant::now();
    while sink.subscribers() < wanted {
        if start.elapsed() > CONNECT_TIMEOUT {
            return Err(LinkError::Io {
                what: format!(
                    "{what}: {} of {wanted} subscribers after {CONNECT_TIMEOUT:?}",
                    sink.subscribers()
                ),
                source: std::io::ErrorKind::TimedOut.into(),
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}

/// What the feed publishes and how fast.
#[derive(Debug, Clone, Copy)]
pub struct FeedPlan {
    /// Samples per second.
    pub rate_hz: f64,
    /// Seconds of publishing.
    pub duration_s: f64,
}

impl FeedPlan {
    /// Nanoseconds between samples.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round().max(1.0) as u64
    }

    /// Samples the plan publishes.
    pub fn samples(&self) -> u64 {
        (self.rate_hz * self.duration_s).round() as u64
    }
}

/// The feed: publishes `samples` round and round at the plan's rate, open
/// loop, through the shipped paced publisher. Each sample's stream time
/// (`source_t_ns`) is its due time, so registration's time gate sees a
/// stream that runs forward.
pub fn feed(
    sink: &mut impl Sink<MarkerSample>,
    samples: &[MarkerSample],
    plan: FeedPlan,
) -> Result<ProcessStats, LinkError> {
    let period = plan.period_ns();
    let start = monotonic_ns() + 1_000_000;
    let schedule = (0..plan.samples()).map(|i| {
        let due = start + i * period;
        let mut sample = samples[(i % samples.len() as u64) as usize];
        sample.seq = i;
        sample.source_t_ns = due;
        (due, sample)
    });
    let (mut stats, figures) =
        tracker_feed::service::publish_paced(sink, schedule, false, stop_requested)?;
    stats.set_figures(figures);
    // Stay a moment before closing: iceoryx2 drops the samples of a publisher
    // that has gone, so a subscriber a little behind would lose the tail.
    std::thread::sleep(FEED_LINGER);
    Ok(stats)
}

/// An extra subscriber (a recorder, a monitor): receives every sample and
/// counts it, until its publisher has gone.
pub fn monitor(
    source: &mut impl Source<MarkerSample>,
    wake: &mut impl Waker,
    idle: Duration,
) -> Result<ProcessStats, LinkError> {
    let mut stats = ProcessStats::new(Process::Monitor);
    let mut counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    loop {
        let outcome = wake.wait(idle)?;
        let mut got = false;
        while let Some(s) = source.try_receive()? {
            got = true;
            match seq.check(s.seq) {
                SequenceCheck::InOrder { lost } => {
                    counts.lost += lost;
                    counts.processed += 1;
                }
                SequenceCheck::NotNewer => counts.reject("not_newer"),
            }
        }
        if matches!(outcome, Wait::Gone | Wait::Stop) && !got {
            break;
        }
    }
    stats.consumed = Some(counts);
    Ok(stats)
}

/// The floor's far end: sends every ping straight back, until the pinger closes.
pub fn echo(
    source: &mut impl Source<MarkerSample>,
    sink: &mut impl Sink<MarkerSample>,
    wake: &mut impl Waker,
    idle: Duration,
) -> Result<ProcessStats, LinkError> {
    let mut stats = ProcessStats::new(Process::Echo);
    loop {
        let outcome = wake.wait(idle)?;
        let mut got = false;
        while let Some(s) = source.try_receive()? {
            got = true;
            sink.send(s)?;
            stats.published += 1;
        }
        if matches!(outcome, Wait::Gone | Wait::Stop) && !got {
            break;
        }
    }
    Ok(stats)
}

/// The floor's near end: `rounds` pings of the feed's payload, one at a time,
/// each timed from send to its echo. The first `warm_up` are not recorded.
pub fn ping(
    sink: &mut impl Sink<MarkerSample>,
    source: &mut impl Source<MarkerSample>,
    wake: &mut impl Waker,
    payload: MarkerSample,
    rounds: u64,
    warm_up: u64,
) -> Result<Latency, LinkError> {
    let mut round_trip = Latency::default();
    let timeout = Duration::from_secs(2);
    for i in 0..warm_up + rounds {
        let mut sample = payload;
        sample.seq = i;
        let sent = monotonic_ns();
        sample.acquired_ns = sent;
        sink.send(sample)?;
        let deadline = Instant::now() + timeout;
        loop {
            // A wait may end early without the echo (a wake-up left over from
            // an earlier round); only the deadline makes it a failure.
            let left = deadline.saturating_duration_since(Instant::now());
            match wake.wait(left)? {
                Wait::Gone | Wait::Stop => {
                    return Err(LinkError::Io {
                        what: "the echo closed during the floor measurement".into(),
                        source: std::io::ErrorKind::UnexpectedEof.into(),
                    });
                }
                Wait::TimedOut if !left.is_zero() => continue,
                Wait::TimedOut => {
                    return Err(LinkError::Io {
                        what: format!("no echo of ping {i} within {timeout:?}"),
                        source: std::io::ErrorKind::TimedOut.into(),
                    });
                }
                Wait::Ready => {}
            }
            let mut back = false;
            while let Some(s) = source.try_receive()? {
                back |= s.seq == i;
            }
            if back {
                break;
            }
        }
        if i >= warm_up {
            round_trip.record_between(sent, monotonic_ns());
        }
    }
    Ok(round_trip)
}
