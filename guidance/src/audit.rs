//! The launcher's own account of the run, from the streams themselves: it
//! outlives any process that is killed (whose stats die with it), so every
//! marker sample published is classified here, and every restart is timed.
//!
//! The account is kept as the samples stream, so the launcher's memory stays
//! flat however long the run. A sample is keyed by its acquisition time
//! (unique per sample, and kept by the pose made from it, also across a
//! restarted feed whose sequence numbers start again). Registration takes
//! samples in order and acts on the freshest, so once a pose of a later
//! sample has been seen, a sample without a pose of its own never gets one:
//! it was superseded, or it fell in a restart's gap. Only the samples newer
//! than the last pose are held, waiting.
//!
//! The caller hands over each batch poses first, then markers ([`Audit::batch`]),
//! so the marker of every pose is in hand when the pose is counted.

use shared_types::process::Process;
use std::collections::{BTreeMap, VecDeque};

use serde::Serialize;
use shared_types::stats::PUBLISHERS_KEPT;
use shared_types::wire::{PoseStatus, SetpointStatus};

/// What became of the marker samples, as the launcher saw the streams.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AuditSummary {
    /// Marker samples seen on the markers service.
    pub published: u64,
    /// Samples that gave a usable pose.
    pub processed: u64,
    /// Samples refused by registration, by status.
    pub rejected: BTreeMap<String, u64>,
    /// Samples with no pose while registration was running: overtaken by a
    /// fresher one.
    pub superseded: u64,
    /// Samples with no pose published while a process was down (between its
    /// death and the first pose after its restart).
    pub in_gaps: u64,
    /// Joint states each feed published, in turn, as far as the launcher saw
    /// (the highest seq seen + 1: a feed counts them from 0, and a witness
    /// that fell behind still sees the later ones). A killed feed's own
    /// count dies with it; this is what stands for it.
    pub joint_states_by_publisher: Vec<u64>,
}

impl AuditSummary {
    /// Every published sample is in exactly one class.
    pub fn accounted(&self) -> u64 {
        self.processed + self.rejected.values().sum::<u64>() + self.superseded + self.in_gaps
    }
}

/// A process that died and what followed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Restart {
    /// Which process.
    pub process: Process,
    /// How it ended (`signal 9`, `exit 1`).
    pub status: String,
    /// When it was found dead, from the start of the run (s).
    pub died_at_s: f64,
    /// When its replacement was started (s); `None` until it is.
    pub restarted_at_s: Option<f64>,
    /// Dead iceoryx2 nodes whose resources the launcher removed.
    pub dead_nodes_cleaned: u64,
    /// From the death to the controller's first hold setpoint (ms), if it held.
    pub hold_after_ms: Option<f64>,
    /// From the death to the first setpoint that moves again (ms): how long
    /// the robot held. A dead controller holds the robot from its death; a
    /// dead tracking source only from the controller's hold, since the fused
    /// servo goes on moving on the encoders until tracking is stale.
    pub held_ms: Option<f64>,
    /// Samples that fell in the gap: for registration or the feed, marker
    /// samples that got no pose; for the controller, usable poses that got
    /// no setpoint.
    pub samples_in_gap: u64,
    /// The death time on the monotonic clock (ns).
    #[serde(skip)]
    pub died_ns: u64,
}

impl Restart {
    /// A death of `process` (`status`), found `died_at_s` into the run, at
    /// `died_ns`.
    pub fn death(process: Process, status: String, died_at_s: f64, died_ns: u64) -> Self {
        Self {
            process,
            status,
            died_at_s,
            restarted_at_s: None,
            dead_nodes_cleaned: 0,
            hold_after_ms: None,
            held_ms: None,
            samples_in_gap: 0,
            died_ns,
        }
    }
}

/// Usable poses the controller has not yet answered with a setpoint, kept to
/// count a controller's gap: at most this many (16 s at 500 Hz). A
/// controller that sends nothing for longer, with no target, has no gap to
/// count.
const UNANSWERED_MAX: usize = 8192;

/// Collects the streams and the restarts, as they come.
#[derive(Debug, Default)]
pub struct Audit {
    summary: AuditSummary,
    /// Acquisition times of marker samples newer than the last pose, oldest first.
    pending: VecDeque<u64>,
    /// Each restart, in order.
    pub restarts: Vec<Restart>,
    /// A registration or feed death whose gap is open: the restart it
    /// belongs to, until the first pose registered after the death.
    open_pose_gap: Option<usize>,
    /// A controller death whose gap is open, until its first moving setpoint.
    open_controller_gap: Option<usize>,
    /// Acquisition times of usable poses no setpoint has yet answered.
    unanswered: VecDeque<u64>,
    /// Poses whose marker sample the launcher never saw (its witness fell
    /// behind); not part of the classes.
    unwitnessed_poses: u64,
}

impl Audit {
    /// One batch of what the witnesses took: `poses` (acquired, registered,
    /// status) drained before `markers` (acquired), so that every pose's
    /// sample is among the markers seen.
    pub fn batch(&mut self, poses: &[(u64, u64, Option<PoseStatus>)], markers: &[u64]) {
        for &m in markers {
            self.marker(m);
        }
        for &(acquired, registered, status) in poses {
            self.pose(acquired, registered, status);
        }
    }

    /// A joint state numbered `seq` was published, by a new publisher (a
    /// started or restarted feed) if `new_publisher`.
    pub fn joint_state(&mut self, seq: u64, new_publisher: bool) {
        let by = &mut self.summary.joint_states_by_publisher;
        let full = by.len() == PUBLISHERS_KEPT;
        match by.last_mut() {
            Some(n) if !new_publisher || full => *n = (*n).max(seq + 1),
            _ => by.push(seq + 1),
        }
    }

    /// A marker sample acquired at `acquired_ns` was published.
    pub fn marker(&mut self, acquired_ns: u64) {
        self.summary.published += 1;
        self.pending.push_back(acquired_ns);
    }

    /// A pose of the sample acquired at `acquired_ns`, published at
    /// `registered_ns`: the samples before it without a pose are settled.
    pub fn pose(&mut self, acquired_ns: u64, registered_ns: u64, status: Option<PoseStatus>) {
        if let Some(i) = self.open_pose_gap {
            if registered_ns <= self.restarts[i].died_ns {
                // A pose of the dead process, read late: the gap starts after it.
            } else {
                // The first pose after the restart: what waited fell in the gap.
                while self.pending.front().is_some_and(|&t| t < acquired_ns) {
                    self.pending.pop_front();
                    self.summary.in_gaps += 1;
                    self.restarts[i].samples_in_gap += 1;
                }
                self.open_pose_gap = None;
            }
        }
        while self.pending.front().is_some_and(|&t| t < acquired_ns) {
            self.pending.pop_front();
            self.summary.superseded += 1;
        }
        if self.pending.front() == Some(&acquired_ns) {
            self.pending.pop_front();
            match status {
                Some(PoseStatus::Ok) => self.summary.processed += 1,
                other => {
                    let name = other.map_or("unknown_status", PoseStatus::name);
                    match self.summary.rejected.get_mut(name) {
                        Some(n) => *n += 1,
                        None => {
                            self.summary.rejected.insert(name.to_string(), 1);
                        }
                    }
                }
            }
        } else {
            self.unwitnessed_poses += 1;
        }
        if status == Some(PoseStatus::Ok) {
            if self.unanswered.len() == UNANSWERED_MAX && self.open_controller_gap.is_none() {
                self.unanswered.pop_front();
            }
            self.unanswered.push_back(acquired_ns);
        }
    }

    /// A setpoint published at `commanded_ns` from the sample acquired at
    /// `acquired_ns` (0 for a hold).
    pub fn setpoint(
        &mut self,
        commanded_ns: u64,
        acquired_ns: u64,
        status: Option<SetpointStatus>,
    ) {
        for r in &mut self.restarts {
            let ms = |t: u64| t.saturating_sub(r.died_ns) as f64 / 1e6;
            if commanded_ns <= r.died_ns {
                continue;
            }
            if r.hold_after_ms.is_none() && status == Some(SetpointStatus::Holding) {
                r.hold_after_ms = Some(ms(commanded_ns));
            }
            let holding = r.hold_after_ms.is_some() || r.process == Process::Controller;
            if r.held_ms.is_none() && holding && moving(status) {
                r.held_ms = Some(ms(commanded_ns));
            }
        }
        if let Some(i) = self.open_controller_gap {
            if commanded_ns > self.restarts[i].died_ns && moving(status) {
                // The restarted controller moves again: the usable poses
                // before this one got no setpoint.
                let unanswered = self.unanswered.iter().filter(|&&t| t < acquired_ns).count();
                self.restarts[i].samples_in_gap = unanswered as u64;
                self.open_controller_gap = None;
            }
        }
        if acquired_ns != 0 && self.open_controller_gap.is_none() {
            while self.unanswered.front().is_some_and(|&t| t <= acquired_ns) {
                self.unanswered.pop_front();
            }
        }
    }

    /// A process was found dead: its gap opens now. Returns the restart's
    /// index, for [`Audit::restarted`].
    ///
    /// Only a consumer's death leaves a gap: registration's in the poses
    /// (samples that found nobody to register them), the controller's in the
    /// setpoints. A dead feed publishes nothing, and what it published
    /// before registration took, superseded or not, while it lived on.
    pub fn died(&mut self, death: Restart) -> usize {
        let process = death.process;
        self.restarts.push(death);
        let i = self.restarts.len() - 1;
        match process {
            Process::Controller => self.open_controller_gap = Some(i),
            Process::Registration => self.open_pose_gap = Some(i),
            _ => {}
        }
        i
    }

    /// The process of restart `i` was started again `at_s` into the run,
    /// after `dead_nodes_cleaned` dead nodes' resources were removed.
    pub fn restarted(&mut self, i: usize, at_s: f64, dead_nodes_cleaned: u64) {
        if let Some(r) = self.restarts.get_mut(i) {
            r.restarted_at_s = Some(at_s);
            r.dead_nodes_cleaned = dead_nodes_cleaned;
        }
    }

    /// Marker samples seen so far.
    pub fn published(&self) -> u64 {
        self.summary.published
    }

    /// Poses whose marker sample the launcher's witness never saw.
    pub fn unwitnessed_poses(&self) -> u64 {
        self.unwitnessed_poses
    }

    /// Samples waiting for a pose (the launcher's memory for the account).
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// The classes of every sample so far, settling those still waiting:
    /// at the end of the run no pose will come for them, so they were
    /// superseded, or in the gap of a process that did not come back.
    pub fn finish(&mut self) -> AuditSummary {
        while self.pending.pop_front().is_some() {
            match self.open_pose_gap {
                Some(i) => {
                    self.summary.in_gaps += 1;
                    self.restarts[i].samples_in_gap += 1;
                }
                None => self.summary.superseded += 1,
            }
        }
        if let Some(i) = self.open_controller_gap.take() {
            self.restarts[i].samples_in_gap = self.unanswered.len() as u64;
        }
        self.summary.clone()
    }
}

/// One process's resident memory over the run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Memory {
    /// Resident set at the first reading after the warm-up (KiB).
    pub after_warmup_kib: Option<u64>,
    /// The largest reading after the warm-up (KiB).
    pub max_kib: Option<u64>,
    /// The last reading (KiB).
    pub end_kib: Option<u64>,
    /// `max_kib − after_warmup_kib`: what it grew by after warming up (KiB).
    pub growth_kib: Option<u64>,
    /// Readings taken (one a second), and of those after the warm-up.
    pub readings: u64,
    /// Readings after the warm-up.
    pub readings_after_warmup: u64,
}

impl Memory {
    /// A reading of `rss_kib` at `t_s` into the run; readings before
    /// `warmup_s` only count. A restarted process starts over.
    pub fn read(&mut self, t_s: f64, rss_kib: u64, warmup_s: f64) {
        self.readings += 1;
        self.end_kib = Some(rss_kib);
        if t_s < warmup_s {
            return;
        }
        self.readings_after_warmup += 1;
        let first = *self.after_warmup_kib.get_or_insert(rss_kib);
        let max = self.max_kib.map_or(rss_kib, |m| m.max(rss_kib));
        self.max_kib = Some(max);
        self.growth_kib = Some(max.saturating_sub(first));
    }

    /// Forgets the readings after the warm-up (the process was restarted).
    pub fn restarted(&mut self) {
        *self = Memory {
            readings: self.readings,
            ..Memory::default()
        };
    }
}

/// Resident set of process `pid` (KiB), from `/proc/<pid>/status`.
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
}

fn moving(status: Option<SetpointStatus>) -> bool {
    matches!(
        status,
        Some(SetpointStatus::Servo | SetpointStatus::OnTarget | SetpointStatus::OpenLoop)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn memory_growth_counts_from_the_warm_up() {
        let mut m = Memory::default();
        m.read(1.0, 5_000, 30.0);
        m.read(31.0, 6_000, 30.0);
        m.read(32.0, 6_400, 30.0);
        m.read(33.0, 6_200, 30.0);
        assert_eq!(
            (m.after_warmup_kib, m.max_kib, m.end_kib, m.growth_kib),
            (Some(6_000), Some(6_400), Some(6_200), Some(400))
        );
        assert_eq!((m.readings, m.readings_after_warmup), (4, 3));
        assert!(rss_kib(std::process::id()).is_some_and(|k| k > 0));
    }

    fn death(process: Process, died_ns: u64) -> Restart {
        Restart::death(process, "signal 9".into(), 0.04, died_ns)
    }

    #[test]
    fn every_sample_lands_in_one_class_and_the_gap_is_timed() {
        let mut a = Audit::default();
        // 0..100 ms: a sample every 2 ms, each registered 0.1 ms later.
        for i in 0..50u64 {
            let t = i * 2 * MS;
            let mut poses = Vec::new();
            if i != 3 && !(20..30).contains(&i) {
                // 3 is superseded; from 20 to 29 registration was down.
                let status = if i == 5 {
                    PoseStatus::MarkerJump
                } else {
                    PoseStatus::Ok
                };
                poses.push((t, t + MS / 10, Some(status)));
            }
            a.batch(&poses, &[t]);
            if !poses.is_empty() {
                a.setpoint(t + MS / 5, t, Some(SetpointStatus::Servo));
            }
            if i == 19 {
                let r = a.died(death(Process::Registration, 39 * MS));
                // The servo moves on the encoders until tracking is stale.
                a.setpoint(41 * MS, 38 * MS, Some(SetpointStatus::Servo));
                a.setpoint(45 * MS, 0, Some(SetpointStatus::Holding));
                a.restarted(r, 0.05, 1);
            }
        }
        let s = a.finish();
        assert_eq!(s.published, 50);
        assert_eq!(s.in_gaps, 10);
        assert_eq!(s.superseded, 1);
        assert_eq!(s.rejected["marker_jump"], 1);
        assert_eq!(s.accounted(), 50);
        let r = &a.restarts[0];
        assert_eq!(r.samples_in_gap, 10);
        assert_eq!(r.hold_after_ms, Some(6.0));
        assert_eq!(r.restarted_at_s, Some(0.05));
        // The first moving setpoint after the hold: sample 30 at 60.2 ms.
        assert!((r.held_ms.unwrap() - 21.2).abs() < 1e-9, "{:?}", r.held_ms);
        assert_eq!(a.pending(), 0);
    }

    #[test]
    fn joint_states_are_counted_feed_by_feed_from_the_highest_seq_seen() {
        let mut a = Audit::default();
        // The first feed: 0 … 6, the witness missing 4 and 5 (it fell behind).
        for (seq, new) in [(0, true), (1, false), (2, false), (3, false), (6, false)] {
            a.joint_state(seq, new);
        }
        // The restarted feed counts from 0 again.
        for (seq, new) in [(0, true), (1, false), (2, false)] {
            a.joint_state(seq, new);
        }
        assert_eq!(a.finish().joint_states_by_publisher, vec![7, 3]);
    }

    #[test]
    fn a_pose_read_before_its_marker_batch_is_still_matched() {
        let mut a = Audit::default();
        // The witness drains poses, then markers: a pose is never handed over
        // before its sample, even when the markers are drained in a later batch.
        a.batch(&[], &[10, 12]);
        a.batch(&[(12, 13, Some(PoseStatus::Ok))], &[14]);
        a.batch(&[(14, 15, Some(PoseStatus::FreTooHigh))], &[]);
        let s = a.finish();
        assert_eq!(
            (
                s.published,
                s.processed,
                s.superseded,
                s.rejected["fre_too_high"]
            ),
            (3, 1, 1, 1)
        );
        assert_eq!(a.unwitnessed_poses(), 0);
    }

    #[test]
    fn a_controller_gap_counts_the_poses_no_setpoint_came_from() {
        let mut a = Audit::default();
        for i in 0..20u64 {
            let t = i * 2 * MS;
            a.batch(&[(t, t + MS / 10, Some(PoseStatus::Ok))], &[t]);
            if i == 10 {
                a.died(death(Process::Controller, t + MS / 10));
            }
            if !(10..15).contains(&i) {
                a.setpoint(t + MS / 5, t, Some(SetpointStatus::Servo));
            }
        }
        let s = a.finish();
        assert_eq!(
            (s.processed, s.in_gaps),
            (20, 0),
            "the samples were registered"
        );
        assert_eq!(a.restarts[0].samples_in_gap, 5);
    }

    #[test]
    fn the_account_holds_only_what_waits_for_a_pose() {
        let mut a = Audit::default();
        for i in 0..100_000u64 {
            let t = i * MS;
            a.batch(&[(t, t + 1, Some(PoseStatus::Ok))], &[t]);
            a.setpoint(t + 2, t, Some(SetpointStatus::Servo));
            assert!(a.pending() <= 1 && a.unanswered.len() <= 1);
        }
        assert_eq!(a.finish().processed, 100_000);
    }
}
