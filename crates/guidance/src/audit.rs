//! The launcher's own account of the run, from the streams themselves: it
//! outlives any process that is killed (whose stats die with it), so every
//! marker sample published is classified here, and every restart is timed.
//!
//! A sample is keyed by its acquisition time (unique per sample, and kept
//! by the pose made from it, also across a restarted feed whose sequence
//! numbers start again). The launcher keeps 8 bytes per sample and 16 per
//! pose for this, about 14 MB over ten minutes at 1 kHz: it grows, by
//! design, where the loop's processes must not.

use std::collections::BTreeMap;

use serde::Serialize;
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
    pub process: String,
    /// How it ended (`signal 9`, `exit 1`).
    pub status: String,
    /// When it was found dead, from the start of the run (s).
    pub died_at_s: f64,
    /// When its replacement was started (s).
    pub restarted_at_s: f64,
    /// Dead iceoryx2 nodes whose resources the launcher removed.
    pub dead_nodes_cleaned: u64,
    /// From the death to the controller's first hold setpoint (ms), if it held.
    pub hold_after_ms: Option<f64>,
    /// From the death to the first setpoint that moves again (ms): how long
    /// the robot held.
    pub held_ms: Option<f64>,
    /// Samples that fell in the gap: for registration or the feed, marker
    /// samples that got no pose; for the controller, usable poses that got
    /// no setpoint.
    pub samples_in_gap: u64,
    /// The death time on the monotonic clock (ns).
    #[serde(skip)]
    pub died_ns: u64,
}

/// Collects the streams and the restarts.
#[derive(Debug, Default)]
pub struct Audit {
    markers: Vec<u64>,
    poses: Vec<(u64, Option<PoseStatus>)>,
    /// Each restart, in order.
    pub restarts: Vec<Restart>,
    /// Per restart: the acquisition time of the last pose before the death,
    /// and of the first pose registered after it.
    pose_gaps: Vec<(u64, Option<u64>)>,
    last_pose_acquired_ns: u64,
    setpoints: Vec<Setpoint>,
}

/// A setpoint as the audit keeps it.
#[derive(Debug, Clone, Copy)]
struct Setpoint {
    commanded_ns: u64,
    acquired_ns: u64,
    status: Option<SetpointStatus>,
}

impl Audit {
    /// A marker sample acquired at `acquired_ns` was published.
    pub fn marker(&mut self, acquired_ns: u64) {
        self.markers.push(acquired_ns);
    }

    /// A pose of the sample acquired at `acquired_ns`, published at `registered_ns`.
    pub fn pose(&mut self, acquired_ns: u64, registered_ns: u64, status: Option<PoseStatus>) {
        self.poses.push((acquired_ns, status));
        self.last_pose_acquired_ns = self.last_pose_acquired_ns.max(acquired_ns);
        for (r, (_, first)) in self.restarts.iter().zip(&mut self.pose_gaps) {
            if first.is_none() && registered_ns > r.died_ns {
                *first = Some(acquired_ns);
            }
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
        self.setpoints.push(Setpoint {
            commanded_ns,
            acquired_ns,
            status,
        });
    }

    /// A process died (found at `died_ns`) and was restarted.
    pub fn restart(&mut self, restart: Restart) {
        self.restarts.push(restart);
        self.pose_gaps.push((self.last_pose_acquired_ns, None));
    }

    /// The classes of every sample, and the restarts' holds and gaps.
    ///
    /// A registration or feed death leaves a gap in the poses: the samples
    /// acquired after the last pose before it and before the first pose after
    /// it, with no pose, fell in the gap. A controller death leaves a gap in
    /// the setpoints: its `samples_in_gap` are the usable poses no setpoint
    /// was computed from (they count as processed in the sample classes).
    pub fn finish(&mut self) -> AuditSummary {
        let pose_gap = |r: &Restart, &(from, to): &(u64, Option<u64>)| {
            (r.process != "controller").then_some((from, to.unwrap_or(u64::MAX)))
        };
        let gaps: Vec<Option<(u64, u64)>> = self
            .restarts
            .iter()
            .zip(&self.pose_gaps)
            .map(|(r, g)| pose_gap(r, g))
            .collect();
        let mut s = AuditSummary {
            published: self.markers.len() as u64,
            ..AuditSummary::default()
        };
        self.poses.sort_unstable_by_key(|(t, _)| *t);
        for r in &mut self.restarts {
            let died = r.died_ns;
            let ms = |t: u64| t.saturating_sub(died) as f64 / 1e6;
            r.samples_in_gap = 0;
            r.hold_after_ms = self
                .setpoints
                .iter()
                .find(|sp| sp.commanded_ns > died && sp.status == Some(SetpointStatus::Holding))
                .map(|sp| ms(sp.commanded_ns));
            let resumed = self
                .setpoints
                .iter()
                .find(|sp| sp.commanded_ns > died && moving(sp.status));
            r.held_ms = resumed.map(|sp| ms(sp.commanded_ns));
            if r.process == "controller" {
                let before = self
                    .setpoints
                    .iter()
                    .filter(|sp| sp.commanded_ns < died && sp.acquired_ns != 0)
                    .map(|sp| sp.acquired_ns)
                    .max()
                    .unwrap_or(0);
                let after = resumed.map_or(u64::MAX, |sp| sp.acquired_ns);
                r.samples_in_gap = self
                    .poses
                    .iter()
                    .filter(|(t, st)| *t > before && *t < after && *st == Some(PoseStatus::Ok))
                    .count() as u64;
            }
        }
        let pose_of = |t: u64| {
            self.poses
                .binary_search_by_key(&t, |(at, _)| *at)
                .ok()
                .map(|i| self.poses[i].1)
        };
        for &t in &self.markers {
            match pose_of(t) {
                Some(Some(PoseStatus::Ok)) => s.processed += 1,
                Some(status) => {
                    let name = status.map_or("unknown_status", PoseStatus::name);
                    *s.rejected.entry(name.to_string()).or_default() += 1;
                }
                None => match gaps
                    .iter()
                    .position(|g| g.is_some_and(|(from, to)| t > from && t < to))
                {
                    Some(i) => {
                        s.in_gaps += 1;
                        self.restarts[i].samples_in_gap += 1;
                    }
                    None => s.superseded += 1,
                },
            }
        }
        s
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

    #[test]
    fn every_sample_lands_in_one_class_and_the_gap_is_timed() {
        let mut a = Audit::default();
        // 0..100 ms: a sample every 2 ms, each registered 0.1 ms later.
        for i in 0..50u64 {
            let t = i * 2 * MS;
            a.marker(t);
            if i == 3 {
                continue; // superseded
            }
            if (20..30).contains(&i) {
                continue; // registration was down
            }
            let status = if i == 5 {
                PoseStatus::MarkerJump
            } else {
                PoseStatus::Ok
            };
            a.pose(t, t + MS / 10, Some(status));
            a.setpoint(t + MS / 5, t, Some(SetpointStatus::Servo));
            if i == 19 {
                a.restart(Restart {
                    process: "registration".into(),
                    status: "signal 9".into(),
                    died_at_s: 0.04,
                    restarted_at_s: 0.05,
                    dead_nodes_cleaned: 1,
                    hold_after_ms: None,
                    held_ms: None,
                    samples_in_gap: 0,
                    died_ns: 39 * MS,
                });
                a.setpoint(45 * MS, 0, Some(SetpointStatus::Holding));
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
        // The first moving setpoint after the death: sample 30 at 60.2 ms.
        assert!((r.held_ms.unwrap() - 21.2).abs() < 1e-9, "{:?}", r.held_ms);
    }

    #[test]
    fn a_controller_gap_counts_the_poses_no_setpoint_came_from() {
        let mut a = Audit::default();
        for i in 0..20u64 {
            let t = i * 2 * MS;
            a.marker(t);
            a.pose(t, t + MS / 10, Some(PoseStatus::Ok));
            if i == 10 {
                a.restart(Restart {
                    process: "controller".into(),
                    status: "signal 9".into(),
                    died_at_s: 0.0,
                    restarted_at_s: 0.0,
                    dead_nodes_cleaned: 1,
                    hold_after_ms: None,
                    held_ms: None,
                    samples_in_gap: 0,
                    died_ns: t,
                });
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
}
