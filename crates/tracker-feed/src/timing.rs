//! When the simulated scanner acquires and when its samples arrive: an MR
//! tracker sees the markers 1–20 times a second and delivers each sample
//! 50–500 ms after it saw them.
//!
//! A sample acquired at `t` is published at `t + latency + u`, `u` uniform
//! in `[−jitter, +jitter]` (the sum never below zero), and never before the
//! one acquired before it: a scanner's images arrive in order. Pure: the
//! caller passes the times and the random source.

use std::collections::VecDeque;

use rand::{Rng, RngExt};

/// The scanner's timing, and the samples acquired but not yet delivered.
#[derive(Debug, Clone)]
pub struct TrackerTiming<T> {
    period_ns: u64,
    latency_ns: u64,
    jitter_ns: u64,
    next_acquisition_ns: u64,
    stop_acquiring_ns: Option<u64>,
    last_due_ns: u64,
    in_flight: VecDeque<(u64, T)>,
}

impl<T> TrackerTiming<T> {
    /// A tracker acquiring every `period_ns` from `start_ns`, delivering
    /// `latency_ns ± jitter_ns` later, and acquiring nothing from
    /// `stop_acquiring_ns` on (a tracker that stops).
    pub fn new(
        start_ns: u64,
        period_ns: u64,
        latency_ns: u64,
        jitter_ns: u64,
        stop_acquiring_ns: Option<u64>,
    ) -> Self {
        Self {
            period_ns: period_ns.max(1),
            latency_ns,
            jitter_ns,
            next_acquisition_ns: start_ns,
            stop_acquiring_ns,
            last_due_ns: 0,
            // At most latency + jitter over the period samples are in flight.
            in_flight: VecDeque::with_capacity(
                ((latency_ns + jitter_ns) / period_ns.max(1)) as usize + 2,
            ),
        }
    }

    /// When the next acquisition is due (ns), unless the tracker has stopped.
    pub fn next_acquisition_ns(&self) -> Option<u64> {
        Some(self.next_acquisition_ns)
            .filter(|t| self.stop_acquiring_ns.is_none_or(|stop| *t < stop))
    }

    /// When the next delivery is due (ns), if a sample is in flight.
    pub fn next_delivery_ns(&self) -> Option<u64> {
        self.in_flight.front().map(|(due, _)| *due)
    }

    /// The earlier of the two.
    pub fn next_event_ns(&self) -> Option<u64> {
        match (self.next_acquisition_ns(), self.next_delivery_ns()) {
            (Some(a), Some(d)) => Some(a.min(d)),
            (a, d) => a.or(d),
        }
    }

    /// Whether an acquisition is due at `now_ns`.
    pub fn acquisition_due(&self, now_ns: u64) -> bool {
        self.next_acquisition_ns().is_some_and(|t| t <= now_ns)
    }

    /// The sample of the acquisition due at `acquired_ns` is in hand: it is
    /// put in flight, and the next acquisition scheduled. Returns its due time.
    pub fn acquired(&mut self, acquired_ns: u64, sample: T, rng: &mut impl Rng) -> u64 {
        let jitter = if self.jitter_ns > 0 {
            rng.random_range(-(self.jitter_ns as i64)..=self.jitter_ns as i64)
        } else {
            0
        };
        let due =
            (acquired_ns as i64 + self.latency_ns as i64 + jitter).max(acquired_ns as i64) as u64;
        let due = due.max(self.last_due_ns);
        self.last_due_ns = due;
        self.in_flight.push_back((due, sample));
        self.next_acquisition_ns += self.period_ns;
        due
    }

    /// The next sample whose delivery is due at `now_ns`, oldest first.
    pub fn deliver(&mut self, now_ns: u64) -> Option<T> {
        if self.next_delivery_ns().is_some_and(|due| due <= now_ns) {
            self.in_flight.pop_front().map(|(_, s)| s)
        } else {
            None
        }
    }

    /// Samples acquired but not delivered.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    const MS: u64 = 1_000_000;

    #[test]
    fn samples_arrive_their_latency_late_in_order_and_stop_when_told() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut t = TrackerTiming::new(0, 100 * MS, 150 * MS, 40 * MS, Some(1000 * MS));
        let mut delivered = Vec::new();
        let mut last_due = 0;
        for now in (0..3000).map(|ms| ms * MS) {
            if t.acquisition_due(now) {
                let due = t.acquired(now, now, &mut rng);
                assert!(due >= last_due, "in order");
                assert!((110 * MS..=190 * MS).contains(&(due - now)) || due == last_due);
                last_due = due;
            }
            while let Some(acquired) = t.deliver(now) {
                delivered.push((acquired, now));
            }
        }
        assert_eq!(delivered.len(), 10, "acquisitions at 0, 100, … 900 ms");
        assert!(delivered.windows(2).all(|w| w[0].1 <= w[1].1));
        assert_eq!(t.next_event_ns(), None);
        assert_eq!(t.in_flight(), 0);
    }
}
