//! The transport seam: what a process's loop needs of its transport, and
//! nothing more. A [`Sink`] sends fixed-size samples to every subscriber, a
//! [`Source`] hands them over oldest first, and a [`Waker`] sleeps until one
//! of the loop's sources may have something.
//!
//! Each process's loop is written once against these traits, so the loop
//! that ships is the loop the benchmark measures, over iceoryx2
//! ([`crate::services`]) or over the benchmark's other transports
//! (crossbeam, Unix sockets, TCP). A transport supplies its [`Inputs`] (can
//! anything be taken now, and how to sleep until it may); how to wait
//! ([`WaitMode`]: block, spin, or the adaptive mix of both) is written once,
//! here, in [`Waiter`].
//!
//! The key decision is the adaptive wait. Tracking streams are periodic, and
//! on a virtual machine waking a vCPU that went idle costs tens of µs, the
//! larger part of a hop. So an adaptive consumer learns each stream's period
//! and latency from the publish stamps the loop reports ([`Waker::observed`]),
//! sleeps until shortly before the next sample is due (on the transport's
//! event with a µs timeout where it has one, so an early sample still wakes
//! it; correcting for how late its sleeps end), spins for a budget taken from
//! the measured jitter, and only then blocks. A stream that
//! stops is no longer predicted after a few missed periods, so it costs what
//! blocking costs.

use std::time::Duration;

use crate::error::TransportError;
use shared_types::clock::{monotonic_ns, precise_sleeps};

/// How a consumer waits for input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitMode {
    /// Sleep on the transport's event until a sample is announced.
    Block,
    /// Busy-poll: lowest latency, one core per spinning process.
    Spin,
    /// Sleep until shortly before the next sample is due, spin a short
    /// budget, then block: a spinner's latency at nearly a sleeper's cost.
    Adaptive,
}

impl WaitMode {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            WaitMode::Block => "block",
            WaitMode::Spin => "spin",
            WaitMode::Adaptive => "adaptive",
        }
    }
}

/// A transport failure, with what was being done.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// iceoryx2 failed.
    #[error(transparent)]
    Iceoryx2(#[from] TransportError),
    /// A socket call failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done, with the endpoint.
        what: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A peer sent a frame that does not decode.
    #[error("{endpoint}: bad frame: {detail}")]
    Frame {
        /// The endpoint it came from.
        endpoint: String,
        /// What is wrong with it.
        detail: String,
    },
    /// The transport cannot do what the loop asks of it.
    #[error("{0}")]
    Unsupported(String),
}

/// Why a wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// Something may have arrived: drain the sources.
    Ready,
    /// The timeout passed.
    TimedOut,
    /// Every source's publisher has gone and everything it sent was taken.
    Gone,
    /// SIGINT or SIGTERM: drain and stop.
    Stop,
}

/// The sending end of a stream of samples.
pub trait Sink<T> {
    /// Sends `value` to every subscriber; returns how many it reached.
    fn send(&mut self, value: T) -> Result<usize, LinkError>;
    /// Subscribers attached now.
    fn subscribers(&mut self) -> usize;
}

/// The receiving end of a stream of samples.
pub trait Source<T> {
    /// The next sample, oldest first, if one is waiting.
    fn try_receive(&mut self) -> Result<Option<T>, LinkError>;
    /// How many times, since the last call, a sample came from another
    /// publisher than the one before (a restarted upstream, whose sequence
    /// numbers start again). Transports that cannot tell say 0.
    fn take_new_publishers(&mut self) -> u64 {
        0
    }
    /// How many publishers are attached now, where the transport can tell.
    fn publishers(&mut self) -> Option<usize> {
        None
    }
}

/// Sleeps until one of a loop's sources may have something.
pub trait Waker {
    /// Waits at most `timeout`.
    fn wait(&mut self, timeout: Duration) -> Result<Wait, LinkError>;
    /// The loop took a sample of source `input` (in the order the sources
    /// were attached) that its publisher stamped at `published_ns`: what an
    /// adaptive wait learns the stream's cadence from.
    fn observed(&mut self, input: usize, published_ns: u64) {
        let _ = (input, published_ns);
    }
    /// What the waiting did so far (the adaptive wait's sleeps and spins).
    fn stats(&self) -> WaitStats {
        WaitStats::default()
    }
}

/// A source that never has anything: a loop's input that this transport or
/// this use does not feed (the benchmark has no targets service).
#[derive(Debug, Default)]
pub struct Nothing;

impl<T> Source<T> for Nothing {
    fn try_receive(&mut self) -> Result<Option<T>, LinkError> {
        Ok(None)
    }

    fn publishers(&mut self) -> Option<usize> {
        Some(0)
    }
}

/// A sink that nobody reads: a loop's output that this use does not need
/// (the benchmark's target events).
#[derive(Debug, Default)]
pub struct Discard;

impl<T> Sink<T> for Discard {
    fn send(&mut self, _value: T) -> Result<usize, LinkError> {
        Ok(0)
    }

    fn subscribers(&mut self) -> usize {
        0
    }
}

/// The sources a waker watches, as one transport sees them.
pub trait Inputs {
    /// Whether any source has something to take now.
    fn pending(&mut self) -> Result<bool, LinkError>;
    /// Whether every source's publisher has gone, once one had been there.
    fn gone(&mut self) -> bool;
    /// Sleeps until a source may have something, at most `timeout`.
    fn block(&mut self, timeout: Duration) -> Result<(), LinkError>;
    /// Takes the wake-ups that announced samples the loop took without
    /// blocking (an event that queues them, a socket, would fill up).
    fn drain(&mut self) -> Result<(), LinkError> {
        Ok(())
    }
    /// Sleeps until `deadline_ns` of the monotonic clock, or until a source
    /// may have something, whichever comes first: the adaptive wait's sleep
    /// before a due sample. Where a transport's wait cannot be timed to the
    /// µs, it sleeps to the deadline without listening.
    fn sleep_until(&mut self, deadline_ns: u64) -> Result<(), LinkError> {
        let left = deadline_ns.saturating_sub(monotonic_ns());
        self.block(Duration::from_nanos(left))
    }
}

/// The learned cadence of one stream, from its publish stamps.
#[derive(Debug, Clone, Copy, Default)]
struct Cadence {
    last_ns: Option<u64>,
    period_ns: f64,
    jitter_ns: f64,
    /// From publish stamp to the loop taking it, when it was taken at once.
    latency_ns: f64,
    samples: u32,
    prompt_samples: u32,
}

/// Samples before a stream's cadence is trusted.
const LEARN_SAMPLES: u32 = 8;
/// Weight of a new interval in the running estimates.
const LEARN_RATE: f64 = 1.0 / 16.0;
/// Periods a stream may miss before it is no longer predicted.
const MISSED_PERIODS: u64 = 3;
/// Shortest period worth sleeping between samples (ns); faster streams are
/// spun for or blocked on.
const MIN_PERIOD_NS: f64 = 200_000.0;
/// Bounds of the guard before a due sample and of the spin budget after (ns):
/// a spin is never longer than their sum, however jittery the stream.
const GUARD_NS: (f64, f64) = (5_000.0, 50_000.0);
const BUDGET_NS: (f64, f64) = (5_000.0, 50_000.0);

impl Cadence {
    /// A sample stamped `published_ns`, taken at `now_ns`; `prompt` when
    /// the wait caught it spinning, so that `now_ns − published_ns` is the
    /// transport's latency and not the consumer's own lateness (learning
    /// that would push every prediction later, and with it the lateness).
    fn observe(&mut self, published_ns: u64, now_ns: u64, prompt: bool) {
        if let Some(last) = self.last_ns {
            if published_ns <= last {
                return;
            }
            let interval = (published_ns - last) as f64;
            if self.samples < 2 {
                self.period_ns = interval;
            } else if interval < 4.0 * self.period_ns {
                // A gap of several periods (a dropped sample) says nothing of
                // the period or its jitter.
                self.jitter_ns += LEARN_RATE * ((interval - self.period_ns).abs() - self.jitter_ns);
                self.period_ns += LEARN_RATE * (interval - self.period_ns);
            }
        }
        if prompt {
            let latency = now_ns.saturating_sub(published_ns) as f64;
            if self.prompt_samples == 0 {
                self.latency_ns = latency;
            } else {
                self.latency_ns += LEARN_RATE * (latency - self.latency_ns);
            }
            self.prompt_samples = self.prompt_samples.saturating_add(1);
        }
        self.last_ns = Some(published_ns);
        self.samples = self.samples.saturating_add(1);
    }

    /// When the next sample should arrive, if the stream is learned, fast
    /// enough to sleep for, and still coming.
    fn next_arrival_ns(&self, now_ns: u64) -> Option<u64> {
        let last = self.last_ns?;
        if self.samples < LEARN_SAMPLES || self.period_ns < MIN_PERIOD_NS {
            return None;
        }
        let period = self.period_ns as u64;
        let missed = now_ns.saturating_sub(last) / period.max(1);
        if missed >= MISSED_PERIODS {
            return None;
        }
        Some(last + (missed + 1) * period + self.latency_ns as u64)
    }
}

pub use shared_types::stats::WaitStats;

/// The wait of [`WaitMode`] over a transport's [`Inputs`]: written once for
/// every transport.
pub struct Waiter<I: Inputs> {
    inputs: I,
    mode: WaitMode,
    stop: fn() -> bool,
    cadence: Vec<Cadence>,
    /// How late an absolute sleep ends, running estimate (ns).
    oversleep_ns: f64,
    oversleep_jitter_ns: f64,
    /// A wait ended without blocking, so wake-ups may wait to be taken.
    undrained: bool,
    /// The last wait caught its sample spinning: the sample was taken the
    /// moment it came.
    prompt: bool,
    stats: WaitStats,
}

impl<I: Inputs> Waiter<I> {
    /// A waiter over `inputs` that waits as `mode` says and ends a wait with
    /// [`Wait::Stop`] when `stop` says so.
    pub fn new(inputs: I, mode: WaitMode, stop: fn() -> bool) -> Self {
        if mode == WaitMode::Adaptive {
            precise_sleeps();
        }
        Self {
            inputs,
            mode,
            stop,
            cadence: Vec::new(),
            oversleep_ns: 0.0,
            oversleep_jitter_ns: 0.0,
            undrained: false,
            prompt: false,
            stats: WaitStats::default(),
        }
    }

    /// The inputs, to change.
    pub fn inputs_mut(&mut self) -> &mut I {
        &mut self.inputs
    }

    /// The mode.
    pub fn mode(&self) -> WaitMode {
        self.mode
    }

    /// What the adaptive wait did so far.
    pub fn stats(&self) -> WaitStats {
        self.stats
    }

    fn spin_until(&mut self, until_ns: u64) -> Result<Option<Wait>, LinkError> {
        let mut polls = 0u32;
        loop {
            if self.inputs.pending()? {
                return Ok(Some(Wait::Ready));
            }
            polls = polls.wrapping_add(1);
            if polls % 64 == 0 {
                if (self.stop)() {
                    return Ok(Some(Wait::Stop));
                }
                if monotonic_ns() >= until_ns {
                    return Ok(None);
                }
            }
            std::hint::spin_loop();
        }
    }

    fn block(&mut self, timeout: Duration) -> Result<Wait, LinkError> {
        self.inputs.block(timeout)?;
        Ok(if (self.stop)() {
            Wait::Stop
        } else if self.inputs.pending()? {
            Wait::Ready
        } else if self.inputs.gone() {
            Wait::Gone
        } else {
            Wait::TimedOut
        })
    }

    /// The adaptive wait: sleep to just before the next due sample, spin a
    /// budget, block for the rest.
    fn adaptive(&mut self, timeout: Duration) -> Result<Wait, LinkError> {
        let now = monotonic_ns();
        let deadline = now + timeout.as_nanos() as u64;
        let due = self
            .cadence
            .iter()
            .filter_map(|c| c.next_arrival_ns(now).map(|t| (t, c.jitter_ns)))
            .min_by_key(|(t, _)| *t);
        let Some((due, jitter)) = due.filter(|(t, _)| *t < deadline) else {
            return self.block(timeout);
        };
        let guard = (self.oversleep_jitter_ns + jitter + GUARD_NS.0).clamp(GUARD_NS.0, GUARD_NS.1);
        let budget = (2.0 * jitter + BUDGET_NS.0).clamp(BUDGET_NS.0, BUDGET_NS.1);
        let wake_at = due.saturating_sub(guard as u64);
        let request = wake_at.saturating_sub(self.oversleep_ns as u64);
        if request > now + GUARD_NS.0 as u64 {
            self.stats.timed_sleeps += 1;
            self.inputs.sleep_until(request)?;
            let woke = monotonic_ns();
            if woke < request {
                // Ended before its time (a transport whose sleep listens):
                // a sample that came early is taken as a blocking wait would
                // take it, and says nothing of how late sleeps end.
                if !(self.stop)() && self.inputs.pending()? {
                    self.stats.sleeps_ended_by_input += 1;
                    return Ok(Wait::Ready);
                }
            } else {
                let late = (woke - request) as f64;
                self.stats.oversleep_ns += late as u64;
                self.oversleep_jitter_ns +=
                    LEARN_RATE * ((late - self.oversleep_ns).abs() - self.oversleep_jitter_ns);
                self.oversleep_ns += LEARN_RATE * (late - self.oversleep_ns);
            }
            if (self.stop)() {
                return Ok(Wait::Stop);
            }
        }
        if self.inputs.pending()? {
            return Ok(Wait::Ready);
        }
        let spin_end = (due + budget as u64).min(deadline);
        let spin_start = monotonic_ns();
        let spun = self.spin_until(spin_end);
        self.stats.spin_ns += monotonic_ns() - spin_start;
        if let Some(w) = spun? {
            if w == Wait::Ready {
                self.stats.caught_spinning += 1;
                self.prompt = true;
            }
            return Ok(w);
        }
        self.stats.blocked_after_spin += 1;
        let left = deadline.saturating_sub(monotonic_ns());
        self.block(Duration::from_nanos(left))
    }
}

impl<I: Inputs> Waker for Waiter<I> {
    fn wait(&mut self, timeout: Duration) -> Result<Wait, LinkError> {
        if (self.stop)() {
            return Ok(Wait::Stop);
        }
        // The wake-ups that announced what the last wait returned for are
        // taken now, off that sample's path, and before looking for input:
        // taken after the look, they could be the wake-up of a sample that
        // came in between, and the wait below would sleep through it.
        self.prompt = false;
        if std::mem::take(&mut self.undrained) {
            self.inputs.drain()?;
        }
        if self.inputs.pending()? {
            self.undrained = true;
            return Ok(Wait::Ready);
        }
        let outcome = match self.mode {
            WaitMode::Block => self.block(timeout),
            WaitMode::Spin => {
                let until = monotonic_ns() + timeout.as_nanos() as u64;
                match self.spin_until(until)? {
                    Some(w) => Ok(w),
                    None if self.inputs.gone() => Ok(Wait::Gone),
                    None => Ok(Wait::TimedOut),
                }
            }
            WaitMode::Adaptive => self.adaptive(timeout),
        }?;
        // The wake-ups that announced what came (or woke a wait that then
        // found nothing) are taken at the next wait: two system calls on a
        // socket event. Left queued, they would end every later select at
        // once.
        self.undrained = true;
        Ok(outcome)
    }

    fn stats(&self) -> WaitStats {
        self.stats
    }

    fn observed(&mut self, input: usize, published_ns: u64) {
        if self.mode != WaitMode::Adaptive {
            return;
        }
        if self.cadence.len() <= input {
            self.cadence.resize(input + 1, Cadence::default());
        }
        self.cadence[input].observe(published_ns, monotonic_ns(), self.prompt);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const US: u64 = 1_000;

    #[test]
    fn a_cadence_learns_period_and_predicts_the_next_arrival() {
        let mut c = Cadence::default();
        for i in 0..20u64 {
            // 2 ms apart, taken 30 µs after the stamp.
            c.observe(i * 2_000 * US, i * 2_000 * US + 30 * US, true);
        }
        assert!((c.period_ns - 2e6).abs() < 1.0, "{c:?}");
        let last = 19 * 2_000 * US;
        assert_eq!(
            c.next_arrival_ns(last + 100 * US),
            Some(last + 2_000 * US + 30 * US)
        );
        // A sample dropped: the one after is predicted.
        assert_eq!(
            c.next_arrival_ns(last + 2_500 * US),
            Some(last + 4_000 * US + 30 * US)
        );
    }

    #[test]
    fn a_stream_that_stops_is_no_longer_predicted() {
        let mut c = Cadence::default();
        for i in 0..20u64 {
            c.observe(i * 2_000 * US, i * 2_000 * US + 30 * US, true);
        }
        let last = 19 * 2_000 * US;
        assert!(c.next_arrival_ns(last + 5_000 * US).is_some());
        assert_eq!(
            c.next_arrival_ns(last + 6_000 * US),
            None,
            "three periods missed"
        );
    }

    #[test]
    fn a_stream_too_fast_to_sleep_for_or_not_yet_learned_is_not_predicted() {
        let mut fast = Cadence::default();
        for i in 0..20u64 {
            fast.observe(i * 100 * US, i * 100 * US + 5 * US, true);
        }
        assert_eq!(fast.next_arrival_ns(19 * 100 * US + 10 * US), None);
        let mut young = Cadence::default();
        for i in 0..(LEARN_SAMPLES as u64 - 1) {
            young.observe(i * 2_000 * US, i * 2_000 * US, true);
        }
        assert_eq!(young.next_arrival_ns(0), None);
    }

    #[test]
    fn a_sample_taken_late_does_not_teach_a_longer_latency() {
        let mut c = Cadence::default();
        for i in 0..20u64 {
            c.observe(i * 2_000 * US, i * 2_000 * US + 30 * US, true);
        }
        let before = c.latency_ns;
        // The consumer was asleep: it took these a millisecond late.
        for i in 20..40u64 {
            c.observe(i * 2_000 * US, i * 2_000 * US + 1_000 * US, false);
        }
        assert_eq!(c.latency_ns, before);
    }

    #[test]
    fn a_gap_does_not_teach_a_longer_period() {
        let mut c = Cadence::default();
        for i in 0..20u64 {
            c.observe(i * 2_000 * US, i * 2_000 * US, true);
        }
        c.observe(40 * 2_000 * US, 40 * 2_000 * US, true);
        assert!((c.period_ns - 2e6).abs() < 1.0, "{c:?}");
    }
}
