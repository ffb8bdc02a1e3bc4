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

/// What a tracker stamps its samples with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stamps {
    /// When the markers were seen (a tracker on this host's clock).
    Acquisition,
    /// When the sample arrived: a tracker whose own stamps cannot be
    /// mapped to this host's clock. The controller then needs the delay
    /// (`controller run --tracking-delay-ms`, from a temporal calibration).
    Arrival,
}

impl Stamps {
    /// As the flag spells it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Acquisition => "acquisition",
            Self::Arrival => "arrival",
        }
    }
}

/// The most latency, jitter or stamp offset a tracker is taken to have (ms).
pub const MAX_DELAY_MS: f64 = 10_000.0;
/// The fastest tracking rate (Hz).
pub const MAX_TRACKING_RATE_HZ: f64 = 100_000.0;

/// The simulated scanner's and encoders' flags, as `tracker-feed sim` and
/// `guidance run` take them (the one passes them on to the other).
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct ScannerArgs {
    /// Tracking samples per second (an MR scanner tracks at 1–20).
    #[arg(long, default_value_t = 500.0, allow_negative_numbers = true)]
    pub rate: f64,
    /// Each tracking sample arrives this long after it was acquired (ms;
    /// MR tracking is 50–500 ms late).
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub tracking_latency_ms: f64,
    /// … give or take up to this much, uniformly (ms); samples stay in order.
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub tracking_jitter_ms: f64,
    /// What the tracking samples are stamped with.
    #[arg(long, value_enum, default_value_t = Stamps::Acquisition)]
    pub stamps: Stamps,
    /// The tracker's clock runs this far ahead of this host's (ms): its
    /// stamps are that much in the future (a fault, for tests).
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 0.0,
        allow_negative_numbers = true,
        hide = true
    )]
    pub stamp_offset_ms: f64,
    /// The scanner stops tracking this many seconds in; the encoders go on.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub tracking_stops_after: Option<f64>,
    /// Encoder readings per second [default: the configuration's
    /// `plant.encoder_rate_hz`, 1000]; 0 for a robot without encoders.
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    pub encoder_rate: Option<f64>,
}

impl ScannerArgs {
    /// The flags, the encoder rate defaulting to `default_encoder_rate_hz`.
    pub fn flags(&self, default_encoder_rate_hz: f64) -> TrackerFlags {
        TrackerFlags {
            rate_hz: self.rate,
            latency_ms: self.tracking_latency_ms,
            jitter_ms: self.tracking_jitter_ms,
            stamp_offset_ms: self.stamp_offset_ms,
            stops_after_s: self.tracking_stops_after,
            encoder_rate_hz: self.encoder_rate.unwrap_or(default_encoder_rate_hz),
        }
    }
}

/// The simulated tracker and encoders as a user gives them (the flags of
/// `tracker-feed sim`, which `guidance run` passes on).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerFlags {
    /// `--rate`: tracking samples per second.
    pub rate_hz: f64,
    /// `--tracking-latency-ms`.
    pub latency_ms: f64,
    /// `--tracking-jitter-ms`.
    pub jitter_ms: f64,
    /// `--stamp-offset-ms`: the tracker's clock ahead of the host's.
    pub stamp_offset_ms: f64,
    /// `--tracking-stops-after` (s).
    pub stops_after_s: Option<f64>,
    /// `--encoder-rate` (Hz; 0 for none).
    pub encoder_rate_hz: f64,
}

/// [`TrackerFlags`] as times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackerSchedule {
    /// Between acquisitions (ns).
    pub tracking_period_ns: u64,
    /// From acquisition to delivery (ns).
    pub latency_ns: u64,
    /// Either side of the latency (ns).
    pub jitter_ns: u64,
    /// Added to every stamp (ns).
    pub stamp_offset_ns: i64,
    /// Acquisitions stop this long after the start (ns).
    pub stops_after_ns: Option<u64>,
    /// Between encoder readings (ns); none without encoders.
    pub encoder_period_ns: Option<u64>,
}

/// A flag whose value cannot be: named, with the value and what it may be.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{flag} {value}: {expected}")]
pub struct FlagError {
    /// The flag, as typed.
    pub flag: &'static str,
    /// Its value.
    pub value: f64,
    /// What it may be.
    pub expected: String,
}

impl TrackerFlags {
    /// The flags as times, or the first that cannot be.
    pub fn schedule(&self, max_encoder_rate_hz: f64) -> Result<TrackerSchedule, FlagError> {
        let refuse = |flag, value, expected: &str| FlagError {
            flag,
            value,
            expected: expected.to_string(),
        };
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= MAX_TRACKING_RATE_HZ)
        {
            return Err(refuse(
                "--rate",
                self.rate_hz,
                &format!("a tracking rate lies in (0, {MAX_TRACKING_RATE_HZ}] Hz"),
            ));
        }
        let delay = |flag, ms: f64| {
            if ms.is_finite() && (0.0..=MAX_DELAY_MS).contains(&ms) {
                Ok((ms * 1e6).round() as u64)
            } else {
                Err(refuse(
                    flag,
                    ms,
                    &format!("a delay lies in 0 … {MAX_DELAY_MS} ms"),
                ))
            }
        };
        let latency_ns = delay("--tracking-latency-ms", self.latency_ms)?;
        let jitter_ns = delay("--tracking-jitter-ms", self.jitter_ms)?;
        if !(self.stamp_offset_ms.is_finite() && self.stamp_offset_ms.abs() <= MAX_DELAY_MS) {
            return Err(refuse(
                "--stamp-offset-ms",
                self.stamp_offset_ms,
                &format!("an offset lies within ±{MAX_DELAY_MS} ms"),
            ));
        }
        let stops_after_ns = match self.stops_after_s {
            Some(s) if !(s.is_finite() && s > 0.0) => {
                return Err(refuse("--tracking-stops-after", s, "expected a time > 0 s"));
            }
            s => s.map(|s| (s * 1e9) as u64),
        };
        let e = self.encoder_rate_hz;
        if !(e.is_finite() && (0.0..=max_encoder_rate_hz).contains(&e)) {
            return Err(refuse(
                "--encoder-rate",
                e,
                &format!("an encoder rate lies in 0 … {max_encoder_rate_hz} Hz (0: no encoders)"),
            ));
        }
        Ok(TrackerSchedule {
            tracking_period_ns: (1e9 / self.rate_hz).round().max(1.0) as u64,
            latency_ns,
            jitter_ns,
            stamp_offset_ns: (self.stamp_offset_ms * 1e6).round() as i64,
            stops_after_ns,
            encoder_period_ns: (e > 0.0).then(|| (1e9 / e).round() as u64),
        })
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

    #[test]
    fn flags_become_times_and_a_bad_one_is_refused_by_name() {
        let good = TrackerFlags {
            rate_hz: 10.0,
            latency_ms: 150.0,
            jitter_ms: 20.0,
            stamp_offset_ms: -5.0,
            stops_after_s: Some(2.0),
            encoder_rate_hz: 1000.0,
        };
        let s = good.schedule(2000.0).unwrap();
        assert_eq!(
            (
                s.tracking_period_ns,
                s.latency_ns,
                s.jitter_ns,
                s.stamp_offset_ns
            ),
            (100_000_000, 150_000_000, 20_000_000, -5_000_000)
        );
        assert_eq!(s.stops_after_ns, Some(2_000_000_000));
        assert_eq!(s.encoder_period_ns, Some(1_000_000));
        let none = TrackerFlags {
            encoder_rate_hz: 0.0,
            ..good
        };
        assert_eq!(none.schedule(2000.0).unwrap().encoder_period_ns, None);
        for (bad, flag) in [
            (
                TrackerFlags {
                    rate_hz: 0.0,
                    ..good
                },
                "--rate",
            ),
            (
                TrackerFlags {
                    latency_ms: -1.0,
                    ..good
                },
                "--tracking-latency-ms",
            ),
            (
                TrackerFlags {
                    jitter_ms: f64::NAN,
                    ..good
                },
                "--tracking-jitter-ms",
            ),
            (
                TrackerFlags {
                    stamp_offset_ms: 2e4,
                    ..good
                },
                "--stamp-offset-ms",
            ),
            (
                TrackerFlags {
                    stops_after_s: Some(0.0),
                    ..good
                },
                "--tracking-stops-after",
            ),
            (
                TrackerFlags {
                    encoder_rate_hz: 5000.0,
                    ..good
                },
                "--encoder-rate",
            ),
        ] {
            let e = bad.schedule(2000.0).unwrap_err();
            assert_eq!(e.flag, flag);
            assert!(e.to_string().starts_with(flag), "{e}");
        }
    }
}
