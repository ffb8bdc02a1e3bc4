//! Latency histograms and sample accounting, as each process writes them at
//! exit (`--stats FILE`) and the launcher merges them.
//!
//! Histograms are HdrHistogram (1 ns … 60 s, 3 significant digits). In the
//! stats file a histogram is the list of its non-empty buckets, `[value_ns,
//! count]`, which rebuilds it exactly, with no binary encoding to carry.

use std::collections::BTreeMap;

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::wire::{PoseStatus, Sequenced};

/// Largest latency a histogram holds (ns); larger values are clamped to it.
pub const MAX_LATENCY_NS: u64 = 60_000_000_000;

/// The names of the hops, as in the report.
pub mod hop {
    /// Marker sample published → pose published (measured by registration).
    /// From publication, not acquisition: an MR tracker's own latency is
    /// in the next two, not in the pipeline's hop.
    pub const MARKERS_TO_POSE: &str = "markers_to_pose";
    /// Pose published → setpoint published (measured by the controller).
    pub const POSE_TO_SETPOINT: &str = "pose_to_setpoint";
    /// Setpoint published → received by the plant (measured by the plant).
    pub const SETPOINT_TO_PLANT: &str = "setpoint_to_plant";
    /// Marker acquisition → setpoint published: the control path, the
    /// tracker's latency included (controller).
    pub const ACQUIRED_TO_SETPOINT: &str = "acquired_to_setpoint";
    /// Marker acquisition → setpoint back at the robot (plant).
    pub const LOOP: &str = "loop";
    /// Joint state read → the setpoint computed with it: the encoder loop
    /// (controller).
    pub const ENCODERS_TO_SETPOINT: &str = "encoders_to_setpoint";
    /// Pose published → its MarkerToScanner handed to the viewers' sockets (igtl-bridge).
    pub const POSE_TO_IGTL: &str = "pose_to_igtl";
    /// Setpoint published → its NeedleToScanner handed to the viewers' sockets (igtl-bridge).
    pub const SETPOINT_TO_IGTL: &str = "setpoint_to_igtl";
    /// A navigation command read from its client's socket → its replies
    /// (the ACK first) handed to that socket (igtl-bridge). The ProstateBRP
    /// acceptance test asks for the ACK within 100 ms.
    pub const COMMAND_TO_ACK: &str = "command_to_ack";
}

/// A latency histogram.
#[derive(Debug, Clone)]
pub struct Latency {
    histogram: Histogram<u64>,
}

impl Default for Latency {
    fn default() -> Self {
        Self {
            histogram: Histogram::new_with_bounds(1, MAX_LATENCY_NS, 3)
                .expect("valid histogram bounds"),
        }
    }
}

/// Percentiles of a histogram, as in the report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Values recorded.
    pub count: u64,
    /// Median (ns).
    pub p50_ns: u64,
    /// 90th percentile (ns).
    pub p90_ns: u64,
    /// 99th percentile (ns).
    pub p99_ns: u64,
    /// 99.9th percentile (ns).
    pub p999_ns: u64,
    /// 99.99th percentile (ns).
    pub p9999_ns: u64,
    /// Largest value (ns).
    pub max_ns: u64,
}

impl Latency {
    /// Records one latency; a negative one (clock read before the stamp, which
    /// cannot happen on one host's monotonic clock) counts as 1 ns.
    pub fn record_between(&mut self, from_ns: u64, to_ns: u64) {
        self.record(to_ns.saturating_sub(from_ns));
    }

    /// Records one latency (ns).
    pub fn record(&mut self, ns: u64) {
        self.histogram
            .saturating_record(ns.clamp(1, MAX_LATENCY_NS));
    }

    /// Adds another histogram's values.
    pub fn merge(&mut self, other: &Latency) {
        self.histogram
            .add(&other.histogram)
            .expect("histograms share bounds");
    }

    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.histogram.len()
    }

    /// The value at quantile `q` (ns).
    pub fn quantile(&self, q: f64) -> u64 {
        self.histogram.value_at_quantile(q)
    }

    /// The report's percentiles.
    pub fn summary(&self) -> LatencySummary {
        let h = &self.histogram;
        LatencySummary {
            count: h.len(),
            p50_ns: h.value_at_quantile(0.5),
            p90_ns: h.value_at_quantile(0.9),
            p99_ns: h.value_at_quantile(0.99),
            p999_ns: h.value_at_quantile(0.999),
            p9999_ns: h.value_at_quantile(0.9999),
            max_ns: h.max(),
        }
    }

    /// The non-empty buckets, for the stats file.
    pub fn buckets(&self) -> Vec<[u64; 2]> {
        self.histogram
            .iter_recorded()
            .map(|v| [v.value_iterated_to(), v.count_at_value()])
            .collect()
    }

    /// A histogram from its buckets.
    pub fn from_buckets(buckets: &[[u64; 2]]) -> Self {
        let mut l = Self::default();
        for [value, count] in buckets {
            l.histogram
                .saturating_record_n((*value).clamp(1, MAX_LATENCY_NS), *count);
        }
        l
    }

    /// HdrHistogram's percentile-distribution text (values in microseconds),
    /// as `HistogramLogProcessor` and the usual plotters read it.
    pub fn percentile_distribution(&self) -> String {
        use std::fmt::Write;
        let h = &self.histogram;
        let mut out = String::from("       Value     Percentile TotalCount 1/(1-Percentile)\n\n");
        if h.is_empty() {
            return out;
        }
        for v in h.iter_quantiles(5) {
            let p = v.quantile_iterated_to();
            let value_us = v.value_iterated_to() as f64 / 1000.0;
            if p < 1.0 {
                let _ = writeln!(
                    out,
                    "{value_us:12.3} {p:14.12} {:10} {:14.2}",
                    cumulative(h, v.value_iterated_to()),
                    1.0 / (1.0 - p)
                );
            } else {
                let _ = writeln!(
                    out,
                    "{value_us:12.3} {p:14.12} {:10}",
                    cumulative(h, v.value_iterated_to())
                );
            }
        }
        let mean = h.mean() / 1000.0;
        let sd = h.stdev() / 1000.0;
        let _ = writeln!(out, "#[Mean    = {mean:12.3}, StdDeviation   = {sd:12.3}]");
        let _ = writeln!(
            out,
            "#[Max     = {:12.3}, Total count    = {:12}]",
            h.max() as f64 / 1000.0,
            h.len()
        );
        let _ = writeln!(
            out,
            "#[Buckets = {:12}, SubBuckets     = {:12}]",
            h.buckets(),
            h.distinct_values()
        );
        out
    }
}

fn cumulative(h: &Histogram<u64>, value: u64) -> u64 {
    h.count_between(0, value)
}

/// Where the samples a consumer saw went: every sample its source published
/// is processed, superseded, rejected with a reason, or lost.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SampleCounts {
    /// Acted on.
    pub processed: u64,
    /// Overtaken by a newer sample before it was read (by design: the control
    /// path acts on the freshest sample).
    pub superseded: u64,
    /// Refused, by reason.
    pub rejected: BTreeMap<String, u64>,
    /// Never seen: gaps in the source's sequence numbers.
    pub lost: u64,
}

impl SampleCounts {
    /// Every sample accounted for.
    pub fn total(&self) -> u64 {
        self.processed + self.superseded + self.lost + self.rejected.values().sum::<u64>()
    }

    /// Counts one rejection.
    pub fn reject(&mut self, reason: &str) {
        // Only a reason seen for the first time allocates its key.
        match self.rejected.get_mut(reason) {
            Some(n) => *n += 1,
            None => {
                self.rejected.insert(reason.to_string(), 1);
            }
        }
    }

    /// Counts a pose by its status: `ok` as processed, anything else as
    /// rejected under the status's name.
    pub fn count_pose(&mut self, status: Option<crate::wire::PoseStatus>) {
        match status {
            Some(crate::wire::PoseStatus::Ok) => self.processed += 1,
            Some(s) => self.reject(s.name()),
            None => self.reject("unknown_status"),
        }
    }

    /// Adds another consumer's counts.
    pub fn merge(&mut self, other: &SampleCounts) {
        self.processed += other.processed;
        self.superseded += other.superseded;
        self.lost += other.lost;
        for (k, v) in &other.rejected {
            *self.rejected.entry(k.clone()).or_default() += v;
        }
    }
}

/// Publishers of one stream a run's account tells apart (the launcher's
/// witness and the controller, of the joint states): any after them are
/// counted with the last. A run restarts a process a few times at most.
pub const PUBLISHERS_KEPT: usize = 64;

/// Follows a source's sequence numbers and counts the gaps as lost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SequenceTracker {
    last: Option<u64>,
}

/// What a sequence number says about a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceCheck {
    /// The next in order, after `lost` missing ones.
    InOrder {
        /// Sequence numbers skipped before this one.
        lost: u64,
    },
    /// Not newer than the last one seen: a duplicate or a step back.
    NotNewer,
}

impl SequenceTracker {
    /// Checks `seq` against the last one seen and remembers it if newer.
    pub fn check(&mut self, seq: u64) -> SequenceCheck {
        match self.last {
            Some(last) if seq <= last => SequenceCheck::NotNewer,
            Some(last) => {
                self.last = Some(seq);
                SequenceCheck::InOrder {
                    lost: seq - last - 1,
                }
            }
            None => {
                self.last = Some(seq);
                SequenceCheck::InOrder { lost: 0 }
            }
        }
    }

    /// The newest sequence number seen.
    pub fn last(&self) -> Option<u64> {
        self.last
    }
}

/// Accounts for a batch of drained samples the way a control-path consumer
/// acts: the freshest is returned to act on, the ones it overtook count as
/// superseded, gaps in `seq` as lost, and a `seq` not newer than the last one
/// seen as rejected (`not_newer`).
pub fn freshest<T: Sequenced>(
    drained: &[T],
    seq: &mut SequenceTracker,
    counts: &mut SampleCounts,
) -> Option<T> {
    let mut latest: Option<T> = None;
    for s in drained {
        match seq.check(s.seq()) {
            SequenceCheck::NotNewer => counts.reject("not_newer"),
            SequenceCheck::InOrder { lost } => {
                counts.lost += lost;
                if latest.replace(*s).is_some() {
                    counts.superseded += 1;
                }
            }
        }
    }
    latest
}

/// Watches for a spell in which every pose is refused, so that a run that
/// cannot work (a calibration of another robot, a tracker that lost the
/// markers) says so and why, instead of only "stale". Pure: the caller gives
/// the time; nothing allocates.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefusalWatch {
    since_ns: Option<u64>,
    last_ns: u64,
    by_status: [u64; PoseStatus::ALL.len()],
    reported: bool,
}

/// A spell of refused poses, as [`RefusalWatch`] reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RefusalSpell {
    /// From the first refused pose of the spell to the last (ns).
    pub duration_ns: u64,
    /// Poses refused in the spell.
    pub refused: u64,
    /// The reason most of them were refused for.
    pub dominant: PoseStatus,
    /// How many were refused for it.
    pub dominant_count: u64,
}

impl std::fmt::Display for RefusalSpell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "every pose refused for {:.1} s ({} poses, {} of them {}): {}",
            self.duration_ns as f64 / 1e9,
            self.refused,
            self.dominant_count,
            self.dominant.name(),
            self.dominant.likely_cause()
        )
    }
}

impl RefusalWatch {
    /// A usable pose: the spell, if any, is over.
    pub fn usable(&mut self) {
        *self = Self::default();
    }

    /// A pose refused as `status` at `now_ns`.
    pub fn refused(&mut self, status: PoseStatus, now_ns: u64) {
        self.since_ns.get_or_insert(now_ns);
        self.last_ns = now_ns;
        if let Some(i) = PoseStatus::ALL.iter().position(|s| *s == status) {
            self.by_status[i] += 1;
        }
    }

    /// The spell so far, if every pose since the last usable one (and at
    /// least one) was refused.
    pub fn spell(&self) -> Option<RefusalSpell> {
        let since = self.since_ns?;
        let (i, &dominant_count) = self.by_status.iter().enumerate().max_by_key(|(_, n)| **n)?;
        Some(RefusalSpell {
            duration_ns: self.last_ns - since,
            refused: self.by_status.iter().sum(),
            dominant: PoseStatus::ALL[i],
            dominant_count,
        })
    }

    /// The spell, once, when it has lasted `after_ns`: to be said once per
    /// spell.
    pub fn due(&mut self, after_ns: u64) -> Option<RefusalSpell> {
        let spell = self
            .spell()
            .filter(|s| s.duration_ns >= after_ns && !self.reported)?;
        self.reported = true;
        Some(spell)
    }
}

/// What a waiter spent: for the CPU figures beside the latency.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WaitStats {
    /// Waits that slept until a due sample.
    pub timed_sleeps: u64,
    /// Waits whose spin caught the sample.
    pub caught_spinning: u64,
    /// Waits that blocked after the spin budget ran out.
    pub blocked_after_spin: u64,
    /// Time spent spinning in adaptive waits (ns).
    pub spin_ns: u64,
    /// How late the timed sleeps ended, in all (ns).
    pub oversleep_ns: u64,
    /// Timed sleeps a sample ended before their time.
    pub sleeps_ended_by_input: u64,
}

/// What a placement came to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Applied {
    /// Pinned to this CPU.
    pub cpu: Option<usize>,
    /// Running under SCHED_FIFO at this priority (absent where not permitted).
    pub fifo_priority: Option<u8>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_rebuild_the_histogram() {
        let mut l = Latency::default();
        for v in [1_000u64, 1_500, 2_000, 80_000, 3_000_000, 0] {
            l.record(v);
        }
        let back = Latency::from_buckets(&l.buckets());
        assert_eq!(back.summary(), l.summary());
        assert_eq!(back.count(), 6);
    }

    #[test]
    fn sequence_gaps_are_lost_and_repeats_are_not_newer() {
        let mut t = SequenceTracker::default();
        assert_eq!(t.check(5), SequenceCheck::InOrder { lost: 0 });
        assert_eq!(t.check(6), SequenceCheck::InOrder { lost: 0 });
        assert_eq!(t.check(10), SequenceCheck::InOrder { lost: 3 });
        assert_eq!(t.check(10), SequenceCheck::NotNewer);
        assert_eq!(t.check(2), SequenceCheck::NotNewer);
        assert_eq!(t.last(), Some(10));
    }

    impl Sequenced for u64 {
        fn seq(&self) -> u64 {
            *self
        }
    }

    #[test]
    fn freshest_counts_what_it_overtook() {
        let mut seq = SequenceTracker::default();
        let mut counts = SampleCounts::default();
        assert_eq!(freshest(&[1u64, 2, 3], &mut seq, &mut counts), Some(3));
        assert_eq!(freshest(&[6u64, 6, 5], &mut seq, &mut counts), Some(6));
        counts.processed += 2;
        assert_eq!(counts.superseded, 2);
        assert_eq!(counts.lost, 2);
        assert_eq!(counts.rejected.get("not_newer"), Some(&2));
        assert_eq!(
            counts.total(),
            8,
            "every one of the six samples and the two gaps"
        );
    }

    #[test]
    fn a_refusal_spell_is_due_once_with_its_dominant_reason() {
        const S: u64 = 1_000_000_000;
        let mut w = RefusalWatch::default();
        assert_eq!(w.spell(), None);
        for i in 0..10 {
            w.refused(PoseStatus::FreTooHigh, i * S / 10);
        }
        w.refused(PoseStatus::MarkerJump, S);
        let spell = w.due(S).expect("a second of refusals");
        assert_eq!(
            (spell.refused, spell.dominant, spell.dominant_count),
            (11, PoseStatus::FreTooHigh, 10)
        );
        assert!(
            spell.to_string().contains("does not match this robot"),
            "{spell}"
        );
        assert_eq!(w.due(S), None, "said once per spell");
        w.usable();
        assert_eq!(w.spell(), None);
        w.refused(PoseStatus::TooFewMarkers, 5 * S);
        assert_eq!(w.due(S), None, "a new spell, not yet a second long");
    }

    #[test]
    fn percentile_distribution_ends_at_the_maximum() {
        let mut l = Latency::default();
        for v in 1..=1000u64 {
            l.record(v * 1000);
        }
        let text = l.percentile_distribution();
        assert!(text.starts_with("       Value     Percentile TotalCount 1/(1-Percentile)"));
        assert!(text.contains("Total count    =         1000"), "{text}");
        let last_row = text
            .lines()
            .rfind(|l| !l.starts_with('#') && !l.trim().is_empty())
            .unwrap();
        assert!(last_row.trim_start().starts_with("1000."), "{last_row}");
    }
}
