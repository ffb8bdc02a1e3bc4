//! The pose service's loop (`registration run`), written once against the
//! transport seam ([`transport::link`]), so the loop that ships is the one
//! `guidance bench` measures over iceoryx2, crossbeam, Unix sockets and TCP.
//!
//! This is the one part of the crate that is not pure: it waits on a
//! transport and reads the monotonic clock for its stamps. Per sample it
//! does one thing, [`Registrar::register`] on the freshest sample drained.

use shared_types::figures::RegistrationFigures;
use shared_types::process::Process;
use std::time::Duration;

use shared_types::clock::{monotonic_ns, thread_cpu_ns};
use shared_types::process_stats::ProcessStats;
use shared_types::staleness::Staleness;
use shared_types::stats::{Latency, RefusalSpell, RefusalWatch, SampleCounts, hop};
use shared_types::wire::{MarkerSample, PoseEstimate, PoseStatus};
use transport::link::{LinkError, Sink, Source, Wait, Waker};
use transport::sequenced::SequencedInput;
use transport::services::SUBSCRIBER_BUFFER;

use crate::Registrar;

/// How long every pose must have been refused before the loop says so (and
/// why): long enough not to cry wolf at a burst of spikes.
pub const REFUSAL_REPORT_NS: u64 = 1_000_000_000;

/// How the loop runs.
#[derive(Debug, Clone, Copy)]
pub struct Settings {
    /// The least time without a marker sample that is stale input; the
    /// time in force follows the feed's own period ([`Staleness`]).
    pub stale: Duration,
    /// How far past its learned period a feed may be late before it is stale.
    pub stale_margin: Duration,
    /// End when the markers' publisher has gone and its samples are taken
    /// (the benchmark); otherwise run until asked to stop, through stale
    /// spells and restarts of the feed.
    pub until_upstream_leaves: bool,
}

/// What the loop has to tell its user.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Notice {
    /// Markers from a new publisher (tracker-feed restarted): its sequence
    /// starts again.
    NewPublisher,
    /// No marker sample for the stale time in force.
    Stale {
        /// The stale time: the feed's period and a margin, at least the floor.
        after: Duration,
    },
    /// Input is back after a stale spell.
    Back,
    /// Every pose refused for [`REFUSAL_REPORT_NS`], and why.
    Refused(RefusalSpell),
}

impl std::fmt::Display for Notice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Notice::NewPublisher => write!(
                f,
                "markers from a new publisher (tracker-feed restarted): its sequence starts again"
            ),
            Notice::Stale { after } => write!(
                f,
                "stale input: no marker sample for {} ms",
                after.as_millis()
            ),
            Notice::Back => write!(f, "input back after a stale spell"),
            Notice::Refused(spell) => write!(f, "{spell}"),
        }
    }
}

/// Registers the freshest marker sample of each wake-up and publishes its
/// pose, until asked to stop (or, with `until_upstream_leaves`, until the
/// feed has gone). Returns the process's stats: the samples' classes, the
/// `markers_to_pose` hop, and in `extra` its stale and refusal spells, the
/// feed's restarts and the CPU it used from its first sample (`cpu_ns`).
pub fn run(
    markers: &mut impl Source<MarkerSample>,
    poses: &mut impl Sink<PoseEstimate>,
    wake: &mut impl Waker,
    registrar: &mut Registrar,
    settings: Settings,
    notice: &mut impl FnMut(Notice),
) -> Result<ProcessStats, LinkError> {
    let mut stats = ProcessStats::new(Process::Registration);
    let mut counts = SampleCounts::default();
    let mut input = SequencedInput::default();
    let mut latency = Latency::default();
    let mut drained: Vec<MarkerSample> = Vec::with_capacity(SUBSCRIBER_BUFFER * 4);
    let mut staleness = Staleness::new(
        settings.stale.as_nanos() as u64,
        settings.stale_margin.as_nanos() as u64,
    );
    let (mut stale_now, mut stale_spells, mut source_restarts) = (false, 0u64, 0u64);
    let mut refusals = RefusalWatch::default();
    let mut refusal_spells = 0u64;
    let mut cpu_start: Option<u64> = None;
    loop {
        let outcome = wake.wait(settings.stale)?;
        if input.drain(markers, &mut drained)? {
            notice(Notice::NewPublisher);
            registrar.new_stream();
            staleness.restart();
            source_restarts += 1;
        }
        let now = monotonic_ns();
        if let Some(sample) = input.freshest(&drained, &mut counts) {
            cpu_start.get_or_insert_with(thread_cpu_ns);
            wake.observed(0, sample.published_ns);
            staleness.arrived(now);
            if stale_now {
                notice(Notice::Back);
                stale_now = false;
            }
            let mut pose = registrar.register(&sample, Some(now));
            counts.count_pose(pose.status());
            match pose.status() {
                Some(PoseStatus::Ok) => refusals.usable(),
                Some(status) => refusals.refused(status, now),
                None => {}
            }
            if let Some(spell) = refusals.due(REFUSAL_REPORT_NS) {
                notice(Notice::Refused(spell));
                refusal_spells += 1;
            }
            pose.seq = stats.published;
            pose.registered_ns = monotonic_ns();
            latency.record_between(sample.published_ns, pose.registered_ns);
            poses.send(pose)?;
            stats.published += 1;
        } else if !stale_now && staleness.is_stale(now) {
            stale_now = true;
            stale_spells += 1;
            notice(Notice::Stale {
                after: Duration::from_nanos(staleness.stale_after_ns()),
            });
        }
        let finished = match outcome {
            Wait::Stop => true,
            Wait::Gone => settings.until_upstream_leaves && drained.is_empty(),
            Wait::Ready | Wait::TimedOut => false,
        };
        if finished {
            break;
        }
    }
    stats.consumed = Some(counts);
    stats.set_hop(hop::MARKERS_TO_POSE, &latency);
    stats.set_figures(RegistrationFigures {
        stale_spells,
        stale_after_ms: staleness.stale_after_ns() as f64 / 1e6,
        source_restarts,
        refusal_spells,
        cpu_ns: cpu_start.map_or(0, |s| thread_cpu_ns() - s),
        wait: wake.stats(),
    });
    Ok(stats)
}
