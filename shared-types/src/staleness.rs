//! When a stream has gone stale, learned from the stream itself.
//!
//! A tracker at 500 Hz is stale after a fraction of a second without a
//! sample; an MR tracker at 1 Hz is not stale after 200 ms, only once its
//! next sample is overdue. So the timeout is the stream's own period
//! (learned from the arrivals) plus a margin for its jitter, and never less
//! than a configured floor:
//!
//! `stale_after = max(floor, period + max(margin, period / 2))`, counted from
//! the last arrival. Measured from the last sample's *acquisition* that is
//! the tracker's period plus its latency plus the margin, since every
//! sample arrives its latency after it was acquired.
//!
//! Until two samples have arrived the period is not known, and the rule
//! takes the slowest tracker it is made for, 1 Hz ([`UNLEARNED_PERIOD_NS`]):
//! a 1 Hz tracker is not called stale between its first two samples, and a
//! fast one that stops after its first is noticed 1.5 s on, not 200 ms.
//!
//! Pure: the caller passes the times.

/// Weight of each new interval in the learned period: a few samples follow
/// a change of rate, one late sample does not double it.
const PERIOD_WEIGHT: f64 = 0.2;

/// The period taken before one is learned (ns): the slowest MR tracking
/// rate, 1 Hz.
pub const UNLEARNED_PERIOD_NS: u64 = 1_000_000_000;

/// The stale rule of one stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Staleness {
    floor_ns: u64,
    margin_ns: u64,
    period_ns: Option<f64>,
    last_arrival_ns: Option<u64>,
}

impl Staleness {
    /// A rule that is never below `floor_ns` and allows `margin_ns` (or half
    /// a period, if more) beyond the learned period.
    pub fn new(floor_ns: u64, margin_ns: u64) -> Self {
        Self {
            floor_ns,
            margin_ns,
            period_ns: None,
            last_arrival_ns: None,
        }
    }

    /// A sample arrived at `now_ns`.
    pub fn arrived(&mut self, now_ns: u64) {
        if let Some(last) = self.last_arrival_ns {
            let interval = now_ns.saturating_sub(last) as f64;
            self.period_ns = Some(match self.period_ns {
                None => interval,
                Some(p) => p + PERIOD_WEIGHT * (interval - p),
            });
        }
        self.last_arrival_ns = Some(now_ns);
    }

    /// The stream starts again (a new publisher): its period is learned anew.
    pub fn restart(&mut self) {
        self.period_ns = None;
    }

    /// The learned period (ns), once two samples have arrived.
    pub fn period_ns(&self) -> Option<u64> {
        self.period_ns.map(|p| p as u64)
    }

    /// How long after the last arrival the stream is stale (ns).
    pub fn stale_after_ns(&self) -> u64 {
        let p = self.period_ns.map_or(UNLEARNED_PERIOD_NS, |p| p as u64);
        (p + self.margin_ns.max(p / 2)).max(self.floor_ns)
    }

    /// When the last sample arrived (ns), if any has.
    pub fn last_arrival_ns(&self) -> Option<u64> {
        self.last_arrival_ns
    }

    /// Whether the stream is stale at `now_ns`: a sample has arrived once,
    /// and none since for longer than [`Staleness::stale_after_ns`].
    pub fn is_stale(&self, now_ns: u64) -> bool {
        self.last_arrival_ns
            .is_some_and(|last| now_ns.saturating_sub(last) > self.stale_after_ns())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_fast_stream_is_stale_after_the_floor() {
        let mut s = Staleness::new(200 * MS, 100 * MS);
        assert!(!s.is_stale(10_000 * MS), "nothing arrived yet: not stale");
        s.arrived(0);
        assert_eq!(
            s.stale_after_ns(),
            1500 * MS,
            "one sample: the period could be a second's"
        );
        for i in 1..100 {
            s.arrived(i * 2 * MS);
        }
        assert_eq!(s.stale_after_ns(), 200 * MS);
        assert!(!s.is_stale(198 * MS + 200 * MS));
        assert!(s.is_stale(198 * MS + 201 * MS));
    }

    #[test]
    fn a_one_hertz_stream_is_stale_only_when_its_next_sample_is_overdue() {
        let mut s = Staleness::new(200 * MS, 100 * MS);
        for i in 0..5 {
            s.arrived(i * 1000 * MS);
        }
        // A period and half a period (more than the 100 ms margin).
        assert_eq!(s.period_ns(), Some(1000 * MS));
        assert_eq!(s.stale_after_ns(), 1500 * MS);
        assert!(!s.is_stale(4000 * MS + 1200 * MS));
        assert!(s.is_stale(4000 * MS + 1501 * MS));
    }

    #[test]
    fn one_late_sample_moves_the_period_a_fifth_of_the_way() {
        let mut s = Staleness::new(0, 0);
        s.arrived(0);
        s.arrived(100 * MS);
        s.arrived(300 * MS);
        assert_eq!(s.period_ns(), Some(120 * MS));
        s.restart();
        assert_eq!(s.period_ns(), None);
        assert_eq!(s.stale_after_ns(), 1500 * MS, "as if at 1 Hz until learned");
    }
}
