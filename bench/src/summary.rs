//! What one benchmark run measured, merged from its stages' stats, and the
//! table that sets the runs side by side.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;
use shared_types::figures::FeedFigures;
use shared_types::process_stats::ProcessStats;
use shared_types::stats::{Latency, LatencySummary, SampleCounts, hop};

use super::stage::FEED_LATENESS;

/// The hops of a run, in the order of the report.
pub const RUN_HOPS: [&str; 4] = [
    hop::MARKERS_TO_POSE,
    hop::POSE_TO_SETPOINT,
    hop::ACQUIRED_TO_SETPOINT,
    FEED_LATENESS,
];

/// One transport and wait strategy at one rate.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    /// `iceoryx2`, `crossbeam`, `uds` or `tcp`.
    pub transport: String,
    /// `block`, `spin` or `adaptive`.
    pub wait: String,
    /// Where the stages ran (`none`, `one-core`, `spread`).
    pub placement: String,
    /// The feed's rate (Hz).
    pub rate_hz: f64,
    /// The rate the feed achieved (Hz).
    pub achieved_hz: f64,
    /// The stages that busy-polled (the others blocked).
    pub spinning: Vec<String>,
    /// Whether the feed ran at real-time priority.
    pub realtime_feed: bool,
    /// Per hop: count and percentiles.
    pub hops: BTreeMap<String, LatencySummary>,
    /// CPU time of each stage per published sample (ns).
    pub cpu_ns_per_sample: BTreeMap<String, f64>,
    /// Marker samples published.
    pub published: u64,
    /// Samples that never reached the next stage (markers and poses).
    pub lost: u64,
    /// Samples delivered but overtaken by a newer one before they were used.
    pub superseded: u64,
    /// Marker samples registration refused, by reason.
    pub rejected: BTreeMap<String, u64>,
    /// Extra subscribers of the markers, and the samples they lost in all.
    pub extra_subscribers: usize,
    /// Samples the extra subscribers lost in all.
    pub extra_subscribers_lost: u64,
    /// The histograms themselves, for the distributions and the plot.
    #[serde(skip)]
    pub histograms: BTreeMap<String, Latency>,
}

/// How a run was set up, beside what it measured.
#[derive(Debug, Clone)]
pub struct RunLabel {
    /// Transport name.
    pub transport: String,
    /// Wait strategy name.
    pub wait: String,
    /// The feed's rate.
    pub rate_hz: f64,
    /// Stages that spun.
    pub spinning: Vec<String>,
    /// Where the stages ran.
    pub placement: String,
}

fn received(c: &SampleCounts) -> u64 {
    c.processed + c.superseded + c.rejected.values().sum::<u64>()
}

fn cpu_ns(stats: &ProcessStats) -> u64 {
    stats.figures.cpu_ns().unwrap_or(0)
}

impl RunResult {
    /// Merges the stages' stats. Loss is counted from what was published
    /// against what the next stage received, so a loss at the very end (with
    /// no later sample to show a gap) counts too.
    pub fn merge(
        label: RunLabel,
        feed: &ProcessStats,
        registration: &ProcessStats,
        controller: &ProcessStats,
        monitors: &[ProcessStats],
    ) -> Self {
        let reg_counts = registration.consumed.clone().unwrap_or_default();
        let ctrl_counts = controller.consumed.clone().unwrap_or_default();
        let lost = feed.published.saturating_sub(received(&reg_counts))
            + registration
                .published
                .saturating_sub(received(&ctrl_counts));
        let mut histograms = BTreeMap::new();
        histograms.insert(
            hop::MARKERS_TO_POSE.to_string(),
            registration.hop(hop::MARKERS_TO_POSE),
        );
        histograms.insert(
            hop::POSE_TO_SETPOINT.to_string(),
            controller.hop(hop::POSE_TO_SETPOINT),
        );
        histograms.insert(
            hop::ACQUIRED_TO_SETPOINT.to_string(),
            controller.hop(hop::ACQUIRED_TO_SETPOINT),
        );
        histograms.insert(FEED_LATENESS.to_string(), feed.hop(FEED_LATENESS));
        let per_sample = |s: &ProcessStats| cpu_ns(s) as f64 / feed.published.max(1) as f64;
        let elapsed_s = feed
            .figures::<FeedFigures>()
            .and_then(|f| f.elapsed_ns)
            .unwrap_or(0) as f64
            / 1e9;
        Self {
            transport: label.transport,
            wait: label.wait,
            rate_hz: label.rate_hz,
            achieved_hz: if elapsed_s > 0.0 {
                (feed.published.saturating_sub(1)) as f64 / elapsed_s
            } else {
                0.0
            },
            spinning: label.spinning,
            placement: label.placement,
            realtime_feed: feed.placement.is_some_and(|p| p.fifo_priority.is_some()),
            hops: histograms
                .iter()
                .map(|(k, v)| (k.clone(), v.summary()))
                .collect(),
            cpu_ns_per_sample: [
                ("tracker-feed", per_sample(feed)),
                ("registration", per_sample(registration)),
                ("controller", per_sample(controller)),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
            published: feed.published,
            lost,
            superseded: reg_counts.superseded + ctrl_counts.superseded,
            rejected: reg_counts.rejected.clone(),
            extra_subscribers: monitors.len(),
            extra_subscribers_lost: monitors
                .iter()
                .map(|m| {
                    feed.published
                        .saturating_sub(received(&m.consumed.clone().unwrap_or_default()))
                })
                .sum(),
            histograms,
        }
    }

    /// Adds a later round of the same transport and strategy: histograms
    /// merge, counts add, CPU per sample is weighted by samples.
    pub fn absorb(&mut self, other: &RunResult) {
        let (a, b) = (self.published as f64, other.published as f64);
        let total = (a + b).max(1.0);
        for (process, ns) in &other.cpu_ns_per_sample {
            let mine = self.cpu_ns_per_sample.entry(process.clone()).or_insert(0.0);
            *mine = (*mine * a + ns * b) / total;
        }
        self.achieved_hz = self.achieved_hz.min(other.achieved_hz);
        self.realtime_feed &= other.realtime_feed;
        self.published += other.published;
        self.lost += other.lost;
        self.superseded += other.superseded;
        for (reason, n) in &other.rejected {
            *self.rejected.entry(reason.clone()).or_insert(0) += n;
        }
        self.extra_subscribers_lost += other.extra_subscribers_lost;
        for (name, h) in &other.histograms {
            self.histograms.entry(name.clone()).or_default().merge(h);
        }
        self.hops = self
            .histograms
            .iter()
            .map(|(k, v)| (k.clone(), v.summary()))
            .collect();
    }

    /// The control path's summary.
    pub fn control_path(&self) -> LatencySummary {
        self.hops[hop::ACQUIRED_TO_SETPOINT]
    }

    /// Whether the run held its rate: nothing lost and the feed on schedule
    /// (within 2 %).
    pub fn held(&self) -> bool {
        self.lost == 0 && self.achieved_hz >= 0.98 * self.rate_hz
    }
}

/// The raw transport floor: one payload there and back.
#[derive(Debug, Clone, Serialize)]
pub struct FloorResult {
    /// Transport name.
    pub transport: String,
    /// Wait strategy name.
    pub wait: String,
    /// Round trips timed.
    pub count: u64,
    /// Median round trip (ns).
    pub p50_ns: u64,
    /// 99th percentile (ns).
    pub p99_ns: u64,
    /// 99.9th percentile (ns).
    pub p999_ns: u64,
    /// Longest (ns).
    pub max_ns: u64,
    /// The histogram.
    #[serde(skip)]
    pub histogram: Latency,
}

impl FloorResult {
    /// The floor of `transport`/`wait` from its round-trip histogram.
    pub fn new(transport: &str, wait: &str, histogram: Latency) -> Self {
        let s = histogram.summary();
        Self {
            transport: transport.to_string(),
            wait: wait.to_string(),
            count: s.count,
            p50_ns: s.p50_ns,
            p99_ns: s.p99_ns,
            p999_ns: s.p999_ns,
            max_ns: s.max_ns,
            histogram,
        }
    }
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn ratio(a: u64, b: Option<u64>) -> String {
    match b {
        Some(b) if b > 0 => format!("{:.2}", a as f64 / b as f64),
        _ => "–".into(),
    }
}

/// The runs side by side: the control path's percentiles with their ratio to
/// iceoryx2 under the same wait strategy, the samples lost and superseded,
/// CPU per sample, and the floor with the pipeline's overhead over it
/// (control-path p50 ÷ round-trip p50: both cross two hops).
pub fn table(runs: &[RunResult], floors: &[FloorResult]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "control path (acquired → setpoint), µs; K = extra subscribers of the markers\n{:<18} {:<8} {:<8} {:>2} {:>8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>7} {:>7} {:>6} {:>6} {:>7} {:>7} {:>7} {:>9} {:>9} {:>8}",
        "transport",
        "wait",
        "place",
        "K",
        "p50",
        "p90",
        "p99",
        "p99.9",
        "p99.99",
        "max",
        "p50/iox",
        "p99/iox",
        "lost",
        "supsd",
        "cpu reg",
        "cpu ctl",
        "cpu fd",
        "floor p50",
        "floor p99",
        "overhead"
    );
    for r in runs {
        run_row(&mut out, r, runs, floors);
    }
    let _ = writeln!(
        out,
        "\nfloor: one round trip of the payload, µs\n{:<18} {:<8} {:>8} {:>9} {:>9} {:>9} {:>9}",
        "transport", "wait", "count", "p50", "p99", "p99.9", "max"
    );
    for f in floors {
        let _ = writeln!(
            out,
            "{:<18} {:<8} {:>8} {:>9} {:>9} {:>9} {:>9}",
            f.transport,
            f.wait,
            f.count,
            us(f.p50_ns),
            us(f.p99_ns),
            us(f.p999_ns),
            us(f.max_ns)
        );
    }
    out
}

/// One run's row: its control path beside iceoryx2's under the same wait,
/// and the floor of its transport.
fn run_row(out: &mut String, r: &RunResult, runs: &[RunResult], floors: &[FloorResult]) {
    let c = r.control_path();
    let iox = runs
        .iter()
        .find(|o| {
            o.transport == "iceoryx2"
                && o.wait == r.wait
                && o.placement == r.placement
                && o.rate_hz == r.rate_hz
                && o.extra_subscribers == r.extra_subscribers
        })
        .map(RunResult::control_path);
    // The adaptive wait has no floor of its own: a ping-pong is no
    // periodic stream, so it blocks.
    let floor_wait = if r.wait == "adaptive" {
        "block"
    } else {
        r.wait.as_str()
    };
    let floor = floors
        .iter()
        .find(|f| f.transport == r.transport && f.wait == floor_wait);
    let cpu = |p: &str| {
        format!(
            "{:.1}",
            r.cpu_ns_per_sample.get(p).copied().unwrap_or(0.0) / 1e3
        )
    };
    let _ = writeln!(
        out,
        "{:<18} {:<8} {:<8} {:>2} {:>8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>7} {:>7} {:>6} {:>6} {:>7} {:>7} {:>7} {:>9} {:>9} {:>8}",
        r.transport,
        r.wait,
        r.placement,
        r.extra_subscribers,
        us(c.p50_ns),
        us(c.p90_ns),
        us(c.p99_ns),
        us(c.p999_ns),
        us(c.p9999_ns),
        us(c.max_ns),
        ratio(c.p50_ns, iox.map(|i| i.p50_ns)),
        ratio(c.p99_ns, iox.map(|i| i.p99_ns)),
        r.lost,
        r.superseded,
        cpu("registration"),
        cpu("controller"),
        cpu("tracker-feed"),
        floor.map_or("–".into(), |f| us(f.p50_ns)),
        floor.map_or("–".into(), |f| us(f.p99_ns)),
        floor.map_or("–".into(), |f| ratio(c.p50_ns, Some(f.p50_ns))),
    );
}
