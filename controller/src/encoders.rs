//! The encoder history: what the drives' encoders read over the last few
//! seconds, so a pose that arrives late is matched against the encoders *of
//! the moment it was acquired*, not of now.
//!
//! Pure and bounded: the history holds at most `history_s` at the fastest
//! encoder rate the plant runs ([`robot_model::MAX_ENCODER_RATE_HZ`]), set at
//! construction and never grown, so a long run's memory stays flat.

use std::collections::VecDeque;

/// One encoder reading: motor-side joints (mm, rad, mm) at `acquired_ns`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderReading {
    /// When the encoders were read (ns).
    pub acquired_ns: u64,
    /// Translation (mm), rotation (rad), insertion (mm).
    pub joints: [f64; 3],
}

/// Why a reading was not taken into the history.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ReadingRefused {
    /// Not later than the newest reading held.
    #[error("not newer than the reading before it")]
    NotNewer,
    /// Stamped later than the clock when it arrived.
    #[error("stamped after it arrived: the encoders' clock runs ahead")]
    StampAhead,
    /// Not every joint was read.
    #[error("not every joint was read")]
    Incomplete,
    /// A joint reads NaN or infinite.
    #[error("a joint reads NaN or infinite")]
    NonFinite,
}

impl ReadingRefused {
    /// The name in counts and reports.
    pub fn name(self) -> &'static str {
        match self {
            ReadingRefused::NotNewer => "not_newer",
            ReadingRefused::StampAhead => "stamp_ahead",
            ReadingRefused::Incomplete => "incomplete",
            ReadingRefused::NonFinite => "non_finite",
        }
    }
}

/// Why the encoders at a moment are not known.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Unmatched {
    /// The moment is older than the oldest reading held.
    #[error("older than the encoder history")]
    TooOld,
    /// The moment is later than the newest reading by more than the
    /// encoders' stale time: they have stopped.
    #[error("newer than the last encoder reading by more than its stale time")]
    NoReading,
}

/// The readings of the last `history_s`, oldest first.
#[derive(Debug, Clone)]
pub struct EncoderHistory {
    readings: VecDeque<EncoderReading>,
    span_ns: u64,
    /// How far past the newest reading a moment may lie and still take it.
    reach_ns: u64,
}

impl EncoderHistory {
    /// A history of `history_s`, sized for `max_rate_hz` readings a second;
    /// a moment up to `reach_ns` past the newest reading takes the newest.
    pub fn new(history_s: f64, max_rate_hz: f64, reach_ns: u64) -> Self {
        let capacity = (history_s * max_rate_hz).ceil().max(2.0) as usize;
        Self {
            readings: VecDeque::with_capacity(capacity),
            span_ns: (history_s * 1e9) as u64,
            reach_ns,
        }
    }

    /// Takes a reading that arrived at `now_ns`, dropping what has fallen
    /// out of the history.
    pub fn push(&mut self, reading: EncoderReading, now_ns: u64) -> Result<(), ReadingRefused> {
        if reading.joints.iter().any(|v| !v.is_finite()) {
            return Err(ReadingRefused::NonFinite);
        }
        if reading.acquired_ns > now_ns {
            return Err(ReadingRefused::StampAhead);
        }
        if self
            .newest()
            .is_some_and(|n| reading.acquired_ns <= n.acquired_ns)
        {
            return Err(ReadingRefused::NotNewer);
        }
        let horizon = reading.acquired_ns.saturating_sub(self.span_ns);
        while self
            .readings
            .front()
            .is_some_and(|r| r.acquired_ns < horizon)
            || self.readings.len() == self.readings.capacity()
        {
            self.readings.pop_front();
        }
        self.readings.push_back(reading);
        Ok(())
    }

    /// Drops every reading: they are of encoders that are gone.
    pub fn clear(&mut self) {
        self.readings.clear();
    }

    /// The newest reading.
    pub fn newest(&self) -> Option<&EncoderReading> {
        self.readings.back()
    }

    /// The readings acquired at or after `t_ns`, oldest first.
    pub fn since(&self, t_ns: u64) -> impl Iterator<Item = &EncoderReading> {
        let first = self.readings.partition_point(|r| r.acquired_ns < t_ns);
        self.readings.range(first..)
    }

    /// The newest reading acquired at or before `t_ns`.
    pub fn newest_at_or_before(&self, t_ns: u64) -> Option<&EncoderReading> {
        let after = self.readings.partition_point(|r| r.acquired_ns <= t_ns);
        after.checked_sub(1).and_then(|i| self.readings.get(i))
    }

    /// Whether any reading is held.
    pub fn is_empty(&self) -> bool {
        self.readings.is_empty()
    }

    /// The encoders at `t_ns`, interpolated between the readings around it.
    pub fn at(&self, t_ns: u64) -> Result<[f64; 3], Unmatched> {
        let (Some(oldest), Some(newest)) = (self.readings.front(), self.readings.back()) else {
            return Err(Unmatched::NoReading);
        };
        if t_ns < oldest.acquired_ns {
            return Err(Unmatched::TooOld);
        }
        if t_ns >= newest.acquired_ns {
            return if t_ns - newest.acquired_ns <= self.reach_ns {
                Ok(newest.joints)
            } else {
                Err(Unmatched::NoReading)
            };
        }
        // The first reading after t; the one before it is at or before t.
        let i = self.readings.partition_point(|r| r.acquired_ns <= t_ns);
        let (a, b) = (&self.readings[i - 1], &self.readings[i]);
        let w = (t_ns - a.acquired_ns) as f64 / (b.acquired_ns - a.acquired_ns) as f64;
        Ok(std::array::from_fn(|j| {
            a.joints[j] + w * (b.joints[j] - a.joints[j])
        }))
    }

    /// For each joint, whether its encoder stayed within `tolerance[j]` over
    /// `[t_ns − window_ns, t_ns]` (false where the history does not reach
    /// back that far).
    pub fn still(&self, t_ns: u64, window_ns: u64, tolerance: [f64; 3]) -> [bool; 3] {
        let Some(from) = t_ns.checked_sub(window_ns) else {
            return [false; 3];
        };
        let (Ok(start), Ok(end)) = (self.at(from), self.at(t_ns)) else {
            return [false; 3];
        };
        let mut lo = start;
        let mut hi = start;
        for j in 0..3 {
            lo[j] = lo[j].min(end[j]);
            hi[j] = hi[j].max(end[j]);
        }
        let first = self.readings.partition_point(|r| r.acquired_ns < from);
        for r in self
            .readings
            .range(first..)
            .take_while(|r| r.acquired_ns <= t_ns)
        {
            for j in 0..3 {
                lo[j] = lo[j].min(r.joints[j]);
                hi[j] = hi[j].max(r.joints[j]);
            }
        }
        std::array::from_fn(|j| hi[j] - lo[j] <= tolerance[j])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn reading(t_ms: u64, x: f64) -> EncoderReading {
        EncoderReading {
            acquired_ns: t_ms * MS,
            joints: [x, 0.0, 40.0],
        }
    }

    #[test]
    fn a_moment_between_readings_is_interpolated_and_one_too_old_refused() {
        let mut h = EncoderHistory::new(0.1, 1000.0, 5 * MS);
        for t in 0..200 {
            h.push(reading(t, t as f64), t * MS).unwrap();
        }
        // 100 ms of history: readings from 99 ms on are held.
        assert_eq!(h.at(150 * MS + MS / 2).unwrap()[0], 150.5);
        assert_eq!(h.at(98 * MS), Err(Unmatched::TooOld));
        assert_eq!(
            h.at(203 * MS).unwrap()[0],
            199.0,
            "within reach of the newest"
        );
        assert_eq!(h.at(210 * MS), Err(Unmatched::NoReading));
    }

    #[test]
    fn the_newest_reading_at_or_before_a_moment_is_the_one_read_then() {
        let mut h = EncoderHistory::new(0.1, 1000.0, 0);
        for t in [10, 20, 30] {
            h.push(reading(t, t as f64), t * MS).unwrap();
        }
        assert_eq!(h.newest_at_or_before(9 * MS), None);
        assert_eq!(h.newest_at_or_before(20 * MS).unwrap().joints[0], 20.0);
        assert_eq!(h.newest_at_or_before(29 * MS).unwrap().joints[0], 20.0);
        assert_eq!(h.newest_at_or_before(99 * MS).unwrap().joints[0], 30.0);
    }

    #[test]
    fn the_history_never_grows_past_its_capacity() {
        let mut h = EncoderHistory::new(0.01, 1000.0, 0);
        let capacity = h.readings.capacity();
        // Readings ten times faster than the history was sized for.
        for i in 0..10_000u64 {
            h.push(
                EncoderReading {
                    acquired_ns: i * MS / 10,
                    joints: [0.0; 3],
                },
                i * MS,
            )
            .unwrap();
            assert!(h.readings.len() <= capacity);
        }
        assert_eq!(h.readings.capacity(), capacity);
    }

    #[test]
    fn refusals_are_named() {
        let mut h = EncoderHistory::new(1.0, 1000.0, 0);
        h.push(reading(10, 0.0), 10 * MS).unwrap();
        assert_eq!(
            h.push(reading(10, 1.0), 11 * MS),
            Err(ReadingRefused::NotNewer)
        );
        assert_eq!(
            h.push(reading(30, 1.0), 20 * MS),
            Err(ReadingRefused::StampAhead)
        );
        assert_eq!(
            h.push(reading(40, f64::NAN), 40 * MS),
            Err(ReadingRefused::NonFinite)
        );
        assert_eq!(ReadingRefused::StampAhead.name(), "stamp_ahead");
    }

    #[test]
    fn a_joint_is_still_when_its_encoder_stayed_put_over_the_window() {
        let mut h = EncoderHistory::new(1.0, 1000.0, 0);
        // Translation moves until 100 ms, then rests; insertion never moves.
        for t in 0..300 {
            let x = (t.min(100)) as f64 * 0.1;
            h.push(reading(t, x), t * MS).unwrap();
        }
        let tol = [0.01; 3];
        assert_eq!(h.still(150 * MS, 100 * MS, tol), [false, true, true]);
        assert_eq!(h.still(250 * MS, 100 * MS, tol), [true, true, true]);
        assert_eq!(
            h.still(50 * MS, 100 * MS, tol),
            [false; 3],
            "before the history"
        );
    }
}
