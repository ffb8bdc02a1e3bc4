//! The benchmark's stages, written once against [`Sink`] and [`Source`]: the
//! same code runs as threads over crossbeam and as processes over iceoryx2,
//! Unix sockets and TCP. Each does per sample what the shipped process does:
//! registration drains its input, takes the freshest sample and estimates the
//! pose (`PoseEstimator`); the controller servos on it (`Controller`).

use std::time::{Duration, Instant};

use controller::servo::{Controller, Tracking};
use registration::PoseEstimator;
use shared_types::clock::monotonic_ns;
use shared_types::stats::{Latency, ProcessStats, SampleCounts, SequenceTracker, freshest, hop};
use shared_types::transport::{SUBSCRIBER_BUFFER, WaitMode};
use shared_types::wire::{JointSetpoint, MarkerSample, PoseEstimate, PoseStatus};

use super::transport::{LinkError, Sink, Source, Wait};

/// The feed's own lateness against its schedule (not a hop of the pipeline).
pub const FEED_LATENESS: &str = "feed_lateness";
/// Round trip of one payload, there and back (the transport floor).
pub const ROUND_TRIP: &str = "round_trip";

/// How long the feed keeps its publisher after the last sample.
pub const FEED_LINGER: Duration = Duration::from_millis(200);

/// How long a stage waits for its peers to connect.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);

/// CPU time this thread has used (ns): `CLOCK_THREAD_CPUTIME_ID`, the
/// per-thread figure of getrusage, so a stage that is a thread and a stage
/// that is a process are measured alike.
pub fn thread_cpu_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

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

fn cpu_extra(stats: &mut ProcessStats, cpu_ns: u64) {
    stats.extra = serde_json::json!({ "cpu_ns": cpu_ns });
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

/// The feed: publishes `samples` round and round at the plan's rate,
/// open loop (it never waits for the pipeline: a stall shows in the latency
/// of every sample queued behind it). Each sample is stamped when it is
/// sent; how late that is against the schedule is recorded apart.
pub fn feed(
    sink: &mut impl Sink<MarkerSample>,
    samples: &[MarkerSample],
    plan: FeedPlan,
) -> Result<ProcessStats, LinkError> {
    let mut stats = ProcessStats::new("tracker-feed");
    let mut lateness = Latency::default();
    let period = plan.period_ns();
    let cpu_start = thread_cpu_ns();
    let start = monotonic_ns() + 1_000_000;
    let mut last_sent = start;
    for i in 0..plan.samples() {
        let due = start + i * period;
        let now = monotonic_ns();
        if due > now {
            std::thread::sleep(Duration::from_nanos(due - now));
        }
        let mut sample = samples[(i % samples.len() as u64) as usize];
        let now = monotonic_ns();
        sample.seq = i;
        sample.acquired_ns = now;
        sample.source_t_ns = now;
        lateness.record(now.saturating_sub(due));
        sink.send(sample)?;
        stats.published += 1;
        last_sent = now;
    }
    let cpu_ns = thread_cpu_ns() - cpu_start;
    // Stay a moment before closing: iceoryx2 drops the samples of a publisher
    // that has gone, so a subscriber a little behind would lose the tail.
    std::thread::sleep(FEED_LINGER);
    stats.set_hop(FEED_LATENESS, &lateness);
    cpu_extra(&mut stats, cpu_ns);
    stats.extra["elapsed_ns"] = serde_json::json!(last_sent - start);
    Ok(stats)
}

/// Registration: marker samples in, pose estimates out, until the feed closes.
pub fn registration(
    source: &mut impl Source<MarkerSample>,
    sink: &mut impl Sink<PoseEstimate>,
    estimator: &PoseEstimator,
    mode: WaitMode,
    idle: Duration,
) -> Result<ProcessStats, LinkError> {
    let mut stats = ProcessStats::new("registration");
    let mut counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    let mut latency = Latency::default();
    let mut drained: Vec<MarkerSample> = Vec::with_capacity(SUBSCRIBER_BUFFER * 4);
    let mut cpu_start: Option<u64> = None;
    loop {
        let outcome = source.wait(mode, idle)?;
        drained.clear();
        while let Some(s) = source.try_receive()? {
            drained.push(s);
        }
        if let Some(sample) = freshest(&drained, |s| s.seq, &mut seq, &mut counts) {
            cpu_start.get_or_insert_with(thread_cpu_ns);
            let mut pose = estimator.estimate_sample(&sample, 0);
            counts.count_pose(pose.status());
            pose.seq = stats.published;
            pose.registered_ns = monotonic_ns();
            latency.record_between(pose.acquired_ns, pose.registered_ns);
            sink.send(pose)?;
            stats.published += 1;
        }
        if outcome == Wait::Closed && drained.is_empty() {
            break;
        }
    }
    stats.consumed = Some(counts);
    stats.set_hop(hop::MARKERS_TO_POSE, &latency);
    cpu_extra(&mut stats, cpu_start.map_or(0, |s| thread_cpu_ns() - s));
    Ok(stats)
}

/// The controller: poses in, setpoints out, until registration closes.
pub fn controller(
    source: &mut impl Source<PoseEstimate>,
    sink: &mut impl Sink<JointSetpoint>,
    controller: &mut Controller,
    mode: WaitMode,
    idle: Duration,
) -> Result<ProcessStats, LinkError> {
    let mut stats = ProcessStats::new("controller");
    let mut counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    let (mut pose_to_setpoint, mut control_path) = (Latency::default(), Latency::default());
    let mut drained: Vec<PoseEstimate> = Vec::with_capacity(SUBSCRIBER_BUFFER * 4);
    let mut cpu_start: Option<u64> = None;
    loop {
        let outcome = source.wait(mode, idle)?;
        drained.clear();
        while let Some(p) = source.try_receive()? {
            drained.push(p);
        }
        let latest = freshest(&drained, |p| p.seq, &mut seq, &mut counts);
        if let Some(p) = latest {
            cpu_start.get_or_insert_with(thread_cpu_ns);
            if p.status() != Some(PoseStatus::Ok) {
                counts.reject(p.status().map_or("unknown_status", PoseStatus::name));
            } else {
                counts.processed += 1;
                let now = monotonic_ns();
                let tracking = Tracking {
                    translation_mm: p.measured_translation_mm,
                    rotation_rad: p.measured_rotation_rad,
                    insertion_mm: (p.has_insertion != 0).then_some(p.measured_insertion_mm),
                };
                if let Some(c) = controller.on_tracking(&tracking, now) {
                    let commanded = monotonic_ns();
                    let setpoint = c.to_wire(stats.published, Some(&p), commanded);
                    pose_to_setpoint.record_between(p.registered_ns, commanded);
                    control_path.record_between(p.acquired_ns, commanded);
                    sink.send(setpoint)?;
                    stats.published += 1;
                }
            }
        }
        if outcome == Wait::Closed && drained.is_empty() {
            break;
        }
    }
    stats.consumed = Some(counts);
    stats.set_hop(hop::POSE_TO_SETPOINT, &pose_to_setpoint);
    stats.set_hop(hop::ACQUIRED_TO_SETPOINT, &control_path);
    cpu_extra(&mut stats, cpu_start.map_or(0, |s| thread_cpu_ns() - s));
    Ok(stats)
}

/// An extra subscriber (a recorder, a monitor): receives every sample and
/// counts it, blocking between them.
pub fn monitor(
    source: &mut impl Source<MarkerSample>,
    idle: Duration,
) -> Result<ProcessStats, LinkError> {
    let mut stats = ProcessStats::new("monitor");
    let mut counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    loop {
        let outcome = source.wait(WaitMode::Block, idle)?;
        let mut got = false;
        while let Some(s) = source.try_receive()? {
            got = true;
            match seq.check(s.seq) {
                shared_types::stats::SequenceCheck::InOrder { lost } => {
                    counts.lost += lost;
                    counts.processed += 1;
                }
                shared_types::stats::SequenceCheck::NotNewer => counts.reject("not_newer"),
            }
        }
        if outcome == Wait::Closed && !got {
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
    mode: WaitMode,
    idle: Duration,
) -> Result<ProcessStats, LinkError> {
    let mut stats = ProcessStats::new("echo");
    loop {
        let outcome = source.wait(mode, idle)?;
        let mut got = false;
        while let Some(s) = source.try_receive()? {
            got = true;
            sink.send(s)?;
            stats.published += 1;
        }
        if outcome == Wait::Closed && !got {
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
    payload: MarkerSample,
    mode: WaitMode,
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
            match source.wait(mode, left)? {
                Wait::Closed => {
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
