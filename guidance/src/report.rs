//! The run report (JSON), merged from the processes' stats, and its tables.

use shared_types::process::Process;
use std::collections::BTreeMap;

use serde::Serialize;
use shared_types::figures::{
    ClientFigures, ControllerFigures, FeedFigures, IgtlBridgeFigures, NavigationFigures,
    ProcessFigures, TissueInsertion, TruthFigures,
};
use shared_types::process_stats::ProcessStats;
use shared_types::stats::{Latency, LatencySummary, SampleCounts, hop};

use crate::audit::{AuditSummary, Memory, Restart};
use crate::needle_report::{self, NeedleReport};
use crate::run_section::RunSection;

/// One target's outcome, combining the controller's view and the plant's truth.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TargetReport {
    /// The target's id.
    pub id: u32,
    /// Its label, where the targets file or the navigation gave one.
    pub label: Option<String>,
    /// Whether it was inside the workspace.
    pub reachable: bool,
    /// Why not.
    pub refused_reason: Option<String>,
    /// The true tip error the plant measured when the target ended (mm).
    pub true_error_mm: Option<f64>,
    /// The tip error predicted from tracking when the target ended (mm).
    pub tracked_error_mm: Option<f64>,
    /// Whether it stayed on target for the dwell (the controller's verdict,
    /// from tracking).
    pub converged: bool,
    /// Seconds from its first setpoint until the true tip came within
    /// tolerance for good (the plant's truth).
    pub time_to_converge_s: Option<f64>,
    /// The largest true error after the tip first came within tolerance (mm).
    pub overshoot_mm: Option<f64>,
    /// Seconds from its start to the controller's first on-target, as
    /// tracking saw it.
    pub tracked_time_to_converge_s: Option<f64>,
    /// Setpoints sent for it.
    pub setpoints_sent: u64,
    /// Why a reachable target did not converge, where tracking says why.
    pub note: Option<String>,
}

impl TargetReport {
    /// What a target event says of a target (a controller that was killed
    /// left no stats for the targets it had finished).
    pub fn from_event(e: &shared_types::wire::TargetEvent) -> Self {
        use shared_types::wire::TargetOutcome;
        let refused = e.outcome() == Some(TargetOutcome::Refused);
        Self {
            id: e.target_id,
            label: None,
            reachable: !refused,
            refused_reason: refused.then(|| e.reason()),
            true_error_mm: None,
            tracked_error_mm: None,
            converged: e.outcome() == Some(TargetOutcome::Converged),
            time_to_converge_s: None,
            overshoot_mm: None,
            tracked_time_to_converge_s: None,
            setpoints_sent: 0,
            note: None,
        }
    }
}

/// Where the marker samples went.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SampleReport {
    /// Published by tracker-feed.
    pub published: u64,
    /// Turned into a usable pose by registration.
    pub processed: u64,
    /// Overtaken by a newer sample before registration read it.
    pub superseded: u64,
    /// Refused by registration, by reason.
    pub rejected: BTreeMap<String, u64>,
    /// Never seen by registration: gaps in `seq`, plus any published after
    /// its last read.
    pub lost: u64,
    /// Of `lost`, those published after registration's last read.
    pub lost_at_end: u64,
}

/// Where the encoder readings went: read by the controller, or published
/// before its first read or after its last (the plant reads its encoders
/// until it is stopped, after the controller), from each feed in turn
/// where the feed was restarted. The controller's counts cover one
/// controller: after its restart they are the last one's.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EncoderReport {
    /// Published by the simulated plant: by its last instance as it counted
    /// them, by any killed before as far as the launcher saw.
    pub published: u64,
    /// Feed instances that published them (more than one after a restart).
    pub publishers: usize,
    /// As the controller consumed them.
    pub consumed: SampleCounts,
    /// Published before the first the controller read.
    pub before_first_read: u64,
    /// Published after the last the controller read.
    pub after_last_read: u64,
}

impl EncoderReport {
    /// Readings in a class: equal to `published` when every one is
    /// accounted for.
    pub fn accounted(&self) -> u64 {
        self.consumed.total() + self.before_first_read + self.after_last_read
    }
}

/// The encoder account of a run: each feed instance's readings (the last
/// one's as it counted them, `last_published`; the earlier ones' as the
/// launcher saw them, `witnessed`) against the seq ranges the controller
/// read from each in turn (`read`), paired from the last, since a restarted
/// controller knows only the feeds of its own time.
fn encoder_account(
    last_published: u64,
    witnessed: &[u64],
    read: &[(u64, u64)],
    consumed: SampleCounts,
) -> EncoderReport {
    let mut published: Vec<u64> = witnessed.to_vec();
    match published.last_mut() {
        Some(last) => *last = last_published,
        None => published.push(last_published),
    }
    // Feeds the controller read from but the launcher did not see (none in
    // a launched run) count from what was read.
    while published.len() < read.len() {
        published.insert(0, 0);
    }
    let unread = published.len() - read.len();
    let mut before_first_read: u64 = published[..unread].iter().sum();
    let mut after_last_read = 0;
    for (n, &(first, last)) in published[unread..].iter_mut().zip(read) {
        *n = (*n).max(last + 1);
        before_first_read += first;
        after_last_read += *n - 1 - last;
    }
    EncoderReport {
        published: published.iter().sum(),
        publishers: published.len(),
        consumed,
        before_first_read,
        after_last_read,
    }
}

/// A child process's end.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ChildReport {
    /// Its name.
    pub process: String,
    /// How it ended (`exit 0`, `signal 9`, …).
    pub status: String,
    /// Whether the launcher expected that ending.
    pub clean: bool,
    /// Times it died and was started again.
    pub restarts: u32,
}

/// The report `guidance run --report` writes.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Each target, in order.
    pub targets: Vec<TargetReport>,
    /// Each hop's percentiles, by hop name.
    pub latency: BTreeMap<String, LatencySummary>,
    /// The marker samples.
    pub samples: SampleReport,
    /// The poses, as the controller consumed them.
    pub poses: SampleCounts,
    /// The encoder readings, where the plant had encoders.
    pub encoders: Option<EncoderReport>,
    /// How the children ended.
    pub children: Vec<ChildReport>,
    /// Each process's CPU time per marker sample published (ns): from its
    /// first sample to its end (the feed: from its start, both threads).
    pub cpu_ns_per_sample: BTreeMap<String, f64>,
    /// CPU time per message a process handled (ns): registration's per
    /// marker sample it took, the controller's per pose or encoder reading
    /// it took; the feed's per marker sample published, split into its
    /// plant (`tracker-feed plant`: the simulation and its taking of
    /// setpoints) and its sends (`tracker-feed publishing`).
    pub cpu_ns_per_message: BTreeMap<String, f64>,
    /// The navigation's sessions over OpenIGTLink (the bridge's account),
    /// where the bridge ran.
    pub navigation: Option<NavigationFigures>,
    /// The OpenIGTLink bridge's connections by port (`server`: the only or
    /// the control port; `viewers`): accepted, and closed by reason (`idle`,
    /// `slow_message`, `stalled`, `gave_way`, `too_many_clients`, a framing
    /// error's kind, `disconnected`), where the bridge ran.
    pub igtl_clients: Option<IgtlClients>,
    /// The needle in tissue per target, where the controller ran a needle
    /// strategy (`[needle]`).
    pub needle: Option<NeedleReport>,
    /// How `guidance run` was set up and what came of it beside the
    /// processes' figures (none for a report built by hand).
    pub run: Option<RunSection>,
}

/// The hops of the report, in the order the tables show them, with the
/// process that measures each (the bridges' show only when they ran).
pub const HOPS: [(&str, Process); 11] = [
    (hop::MARKERS_TO_POSE, Process::Registration),
    (hop::POSE_TO_SETPOINT, Process::Controller),
    (hop::ENCODERS_TO_SETPOINT, Process::Controller),
    (hop::SETPOINT_TO_PLANT, Process::TrackerFeed),
    (hop::ACQUIRED_TO_SETPOINT, Process::Controller),
    (hop::LOOP, Process::TrackerFeed),
    (hop::POSE_TO_IGTL, Process::IgtlBridge),
    (hop::SETPOINT_TO_IGTL, Process::IgtlBridge),
    (hop::COMMAND_TO_ACK, Process::IgtlBridge),
    (ros_bridge::view::hop::ENCODERS_TO_ROS, Process::RosBridge),
    (ros_bridge::view::hop::POSE_TO_ROS, Process::RosBridge),
];

/// The OpenIGTLink bridge's connections, by port.
#[derive(Debug, Clone, Serialize)]
pub struct IgtlClients {
    /// The only or the control port's.
    pub server: ClientFigures,
    /// The viewers' port's, where it had one.
    pub viewers: Option<ClientFigures>,
}

/// Merges the processes' stats into a report, with the joint states each
/// feed instance published as the launcher saw them (`witnessed`, one per
/// instance in turn). Missing stats (a process that died before writing
/// them) leave their figures empty.
pub fn build(
    stats: &[ProcessStats],
    witnessed: &[u64],
    children: Vec<ChildReport>,
    run: Option<RunSection>,
) -> (Report, BTreeMap<String, Latency>) {
    let of = |process: Process| stats.iter().find(|s| s.process() == process);
    let mut histograms = BTreeMap::new();
    for (name, process) in HOPS {
        let mut merged = Latency::default();
        for s in stats.iter().filter(|s| s.process() == process) {
            merged.merge(&s.hop(name));
        }
        histograms.insert(name.to_string(), merged);
    }
    let latency = histograms
        .iter()
        .map(|(k, v)| (k.clone(), v.summary()))
        .collect();

    let published = of(Process::TrackerFeed).map_or(0, |s| s.published);
    let consumed = of(Process::Registration)
        .and_then(|s| s.consumed.clone())
        .unwrap_or_default();
    let lost_at_end = published.saturating_sub(consumed.total());
    let samples = SampleReport {
        published,
        processed: consumed.processed,
        superseded: consumed.superseded,
        rejected: consumed.rejected.clone(),
        lost: consumed.lost + lost_at_end,
        lost_at_end,
    };
    let poses = of(Process::Controller)
        .and_then(|s| s.consumed.clone())
        .unwrap_or_default();

    let controller: Option<&ControllerFigures> = figures_of(stats);
    let feed: Option<&FeedFigures> = figures_of(stats);
    let bridge: Option<&IgtlBridgeFigures> = figures_of(stats);
    let plant = feed.and_then(|f| f.plant.as_ref());
    let truth = plant.map(|p| p.truth.clone()).unwrap_or_default();
    let encoders = encoder_report(feed, controller, witnessed);
    let targets = target_reports(controller, &truth);
    let cpu_ns_per_sample = cpu_per_sample(stats, published);
    let cpu_ns_per_message = cpu_per_message(
        stats,
        &consumed,
        &poses,
        encoders.as_ref().map(|e| &e.consumed),
        published,
    );
    (
        Report {
            targets,
            latency,
            samples,
            poses,
            encoders,
            children,
            cpu_ns_per_sample,
            cpu_ns_per_message,
            navigation: bridge.map(|b| b.navigation.clone()),
            igtl_clients: bridge.map(|b| IgtlClients {
                server: b.clients.clone(),
                viewers: b.viewer_clients.clone(),
            }),
            needle: controller.and_then(|c| {
                needle_report::build(
                    c.needle.as_ref()?,
                    plant
                        .and_then(|p| p.needle_insertions.as_deref())
                        .unwrap_or_default(),
                    &truth,
                )
            }),
            run,
        },
        histograms,
    )
}

/// The needle's line, with `[needle]`: its insertions into tissue, the
/// deepest deflection and the most sweep; nothing without.
pub fn needle_line(insertions: Option<&[TissueInsertion]>) -> String {
    let Some(list) = insertions else {
        return String::new();
    };
    let most = |of: fn(&TissueInsertion) -> f64| list.iter().map(of).fold(0.0, f64::max);
    format!(
        "needle in tissue: {} insertion(s); tip deflection up to {:.2} mm; sweep up to {:.2} mm (shaft moved sideways in tissue)\n",
        list.len(),
        most(|r| r.deflection_mm),
        most(|r| r.sweep_mm),
    )
}

/// [`Report::cpu_ns_per_sample`]: each process's CPU time over the samples
/// the feed published.
fn cpu_per_sample(stats: &[ProcessStats], published: u64) -> BTreeMap<String, f64> {
    stats
        .iter()
        .filter_map(|s| {
            let ns = s.figures.cpu_ns()?;
            Some((
                s.process().name().to_string(),
                ns as f64 / published.max(1) as f64,
            ))
        })
        .collect()
}

/// [`Report::cpu_ns_per_message`] from the processes' CPU time and what
/// each took from its inputs (every sample accounted for but the lost).
fn cpu_per_message(
    stats: &[ProcessStats],
    markers: &SampleCounts,
    poses: &SampleCounts,
    readings: Option<&SampleCounts>,
    published: u64,
) -> BTreeMap<String, f64> {
    let taken = |c: &SampleCounts| c.total() - c.lost;
    let cpu = |process: Process| {
        stats
            .iter()
            .find(|s| s.process() == process)
            .and_then(|s| s.figures.cpu_ns())
    };
    let plant = figures_of::<FeedFigures>(stats).and_then(|f| f.plant.as_ref());
    let per = |ns: Option<u64>, n: u64| ns.filter(|_| n > 0).map(|ns| ns as f64 / n as f64);
    [
        (
            "registration",
            per(cpu(Process::Registration), taken(markers)),
        ),
        (
            "controller",
            per(
                cpu(Process::Controller),
                taken(poses) + readings.map_or(0, taken),
            ),
        ),
        (
            "tracker-feed plant",
            per(plant.map(|p| p.cpu_plant_ns), published),
        ),
        (
            "tracker-feed publishing",
            per(plant.map(|p| p.cpu_publishing_ns), published),
        ),
    ]
    .into_iter()
    .filter_map(|(k, v)| Some((k.to_string(), v?)))
    .collect()
}

/// A process's figures (the first of its stats with them), as `F`.
pub fn figures_of<F: ProcessFigures>(stats: &[ProcessStats]) -> Option<&F> {
    stats.iter().find_map(ProcessStats::figures)
}

/// The encoders' account, where the feed published joint states: what the
/// controller read of each feed instance against what it published.
fn encoder_report(
    feed: Option<&FeedFigures>,
    controller: Option<&ControllerFigures>,
    witnessed: &[u64],
) -> Option<EncoderReport> {
    let published = feed
        .and_then(|f| f.joint_states_published)
        .filter(|n| *n > 0)?;
    let consumed = controller
        .map(|c| c.joint_states.clone())
        .unwrap_or_default();
    let read: Vec<(u64, u64)> = controller
        .map(|c| {
            c.joint_states_seqs
                .iter()
                .map(|r| (r.first, r.last))
                .collect()
        })
        .unwrap_or_default();
    Some(encoder_account(published, witnessed, &read, consumed))
}

/// Each target as the controller ended it, with the plant's truth of it.
fn target_reports(
    controller: Option<&ControllerFigures>,
    truth: &BTreeMap<u32, TruthFigures>,
) -> Vec<TargetReport> {
    controller
        .map_or(&[][..], |c| c.targets.as_slice())
        .iter()
        .map(|t| {
            let truth = truth.get(&t.id);
            TargetReport {
                id: t.id,
                label: t.label.clone(),
                reachable: t.reachable,
                refused_reason: t.refused_reason.clone(),
                true_error_mm: truth.map(|t| t.error_mm),
                tracked_error_mm: t.tracked_error_mm,
                converged: t.converged,
                time_to_converge_s: truth.and_then(|t| t.time_to_converge_s),
                overshoot_mm: truth.and_then(|t| t.overshoot_mm),
                tracked_time_to_converge_s: t.time_to_converge_s,
                setpoints_sent: t.setpoints_sent,
                note: t.note.clone(),
            }
        })
        .collect()
}

/// The navigation's sessions, one paragraph each: what it sent, the
/// phases it went through, its targets and how the motions ended.
fn navigation_lines(n: &NavigationFigures) -> String {
    let mut out = String::new();
    if !n.control && n.sessions.is_empty() {
        return out;
    }
    out.push_str(&format!(
        "\nnavigation: {} session(s); {} command(s) refused (not the controlling client, or control off)\n",
        n.sessions.len(),
        n.commands_refused
    ));
    for s in &n.sessions {
        let received: Vec<String> = s.received.iter().map(|(k, v)| format!("{k} {v}")).collect();
        out.push_str(&format!(
            "  {} ({} dialect): received {}; phases {}; {} transition(s) refused; targets {} accepted, {} refused; motions {} converged, {} not\n",
            s.client,
            s.dialect.as_deref().unwrap_or("?"),
            received.join(", "),
            if s.phases.is_empty() { "none".to_string() } else { s.phases.join(" → ") },
            s.denied,
            s.targets_accepted,
            s.targets_refused,
            s.motions_converged,
            s.motions_not_converged,
        ));
    }
    out
}

/// The encoders' account line, and what it leaves unaccounted for.
fn encoder_lines(e: &EncoderReport) -> String {
    let mut out = String::new();
    let c = &e.consumed;
    out.push_str(&format!(
        "encoder readings: {} published{} = {} processed + {} superseded + {} rejected {:?} + {} lost + {} before the controller's first read + {} after its last\n",
        e.published,
        if e.publishers > 1 {
            format!(" by {} feeds in turn", e.publishers)
        } else {
            String::new()
        },
        c.processed,
        c.superseded,
        c.rejected.values().sum::<u64>(),
        c.rejected,
        c.lost,
        e.before_first_read,
        e.after_last_read
    ));
    if e.accounted() != e.published {
        out.push_str(&format!(
            "encoder readings: {} unaccounted for (a restarted controller's counts are its own)\n",
            e.published.abs_diff(e.accounted())
        ));
    }
    out
}

fn mm(v: Option<f64>) -> String {
    v.map_or("—".into(), |v| format!("{v:.3}"))
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

impl Report {
    /// The targets, latency and sample tables, as text.
    pub fn tables(&self) -> String {
        let mut out = String::new();
        out.push_str(
            "target  reachable  converged  true err mm  tracked err mm  time s  overshoot mm  setpoints  note\n",
        );
        // The needle strategy's own motions show in its table instead.
        let motion = |id: u32| self.needle.is_some() && id >= controller::needle::INSERTION_IDS;
        for t in self.targets.iter().filter(|t| !motion(t.id)) {
            out.push_str(&format!(
                "{:>6}  {:<9}  {:<9}  {:>11}  {:>14}  {:>6}  {:>12}  {:>9}  {}\n",
                t.label.clone().unwrap_or_else(|| t.id.to_string()),
                if t.reachable { "yes" } else { "no" },
                if t.converged { "yes" } else { "no" },
                mm(t.true_error_mm),
                mm(t.tracked_error_mm),
                t.time_to_converge_s
                    .map_or("—".into(), |s| format!("{s:.2}")),
                mm(t.overshoot_mm),
                t.setpoints_sent,
                t.refused_reason
                    .as_deref()
                    .or(t.note.as_deref())
                    .unwrap_or(""),
            ));
        }
        out.push_str("\nhop                       count      p50 µs    p90 µs    p99 µs  p99.9 µs    max µs\n");
        for (name, process) in HOPS {
            if let Some(l) = self.latency.get(name).filter(|l| {
                l.count > 0 || !matches!(process, Process::IgtlBridge | Process::RosBridge)
            }) {
                out.push_str(&format!(
                    "{name:<22} {:>8}  {:>10} {:>9} {:>9} {:>9} {:>9}\n",
                    l.count,
                    us(l.p50_ns),
                    us(l.p90_ns),
                    us(l.p99_ns),
                    us(l.p999_ns),
                    us(l.max_ns)
                ));
            }
        }
        if let Some(n) = &self.needle {
            out.push_str(&needle_report::table(n));
        }
        if let Some(n) = &self.navigation {
            out.push_str(&navigation_lines(n));
        }
        if !self.cpu_ns_per_sample.is_empty() {
            out.push_str("\ncpu per marker sample, µs:");
            for (process, ns) in &self.cpu_ns_per_sample {
                out.push_str(&format!(" {process} {:.1};", ns / 1e3));
            }
            out.push('\n');
        }
        if !self.cpu_ns_per_message.is_empty() {
            out.push_str("cpu per message handled, µs:");
            for (process, ns) in &self.cpu_ns_per_message {
                out.push_str(&format!(" {process} {:.1};", ns / 1e3));
            }
            out.push_str(
                " (registration: a marker sample; controller: a pose or an encoder reading; \
                 tracker-feed: a marker sample published)\n",
            );
        }
        let s = &self.samples;
        let rejected: u64 = s.rejected.values().sum();
        out.push_str(&format!(
            "\nmarker samples: {} published = {} processed + {} superseded + {} rejected {:?} + {} lost ({} at the end)\n",
            s.published, s.processed, s.superseded, rejected, s.rejected, s.lost, s.lost_at_end
        ));
        if let Some(e) = &self.encoders {
            out.push_str(&encoder_lines(e));
        }
        out
    }
}

/// The lines after the tables: each restart, the launcher's own account of
/// the samples, and the processes' memory after the warm-up.
pub fn run_lines(
    restarts: &[Restart],
    account: &AuditSummary,
    memory: &BTreeMap<Process, Memory>,
    warmup_s: f64,
) -> String {
    let mut out = String::new();
    let ms = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.0} ms"));
    for r in restarts {
        out.push_str(&format!(
            "restart: {} died ({}) at {:.2} s, restarted at {}; hold {} after, moving again {} after; {} samples in the gap\n",
            r.process,
            r.status,
            r.died_at_s,
            r.restarted_at_s.map_or("—".to_string(), |s| format!("{s:.2} s")),
            ms(r.hold_after_ms),
            ms(r.held_ms),
            r.samples_in_gap
        ));
    }
    let a = account;
    out.push_str(&format!(
        "launcher's account: {} published = {} processed + {} superseded + {} rejected {:?} + {} in restart gaps\n",
        a.published,
        a.processed,
        a.superseded,
        a.rejected.values().sum::<u64>(),
        a.rejected,
        a.in_gaps
    ));
    if a.accounted() != a.published {
        out.push_str(&format!(
            "launcher's account: {} samples unaccounted for\n",
            a.published.abs_diff(a.accounted())
        ));
    }
    if memory.values().all(|m| m.readings_after_warmup == 0) {
        out.push_str(&format!(
            "memory: the run was shorter than the {warmup_s} s warm-up (--warmup-s); no growth figures\n"
        ));
    }
    for (name, m) in memory.iter().filter(|(_, m)| m.readings_after_warmup > 0) {
        let kib = |v: Option<u64>| v.map_or("—".to_string(), |v| format!("{v} KiB"));
        out.push_str(&format!(
            "memory {name}: {} after the {warmup_s} s warm-up, max {}, growth {} ({} readings after it)\n",
            kib(m.after_warmup_kib),
            kib(m.max_kib),
            kib(m.growth_kib),
            m.readings_after_warmup
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::figures::{PlantFigures, SeqRange, TargetResult};

    #[test]
    fn a_restarted_feeds_readings_are_accounted_for_feed_by_feed() {
        // The killed feed published 1 000 as the launcher saw them; the
        // controller read 3 … 990 of them, then 0 … 480 of the new feed's
        // 500, losing 2 on the way and refusing 1.
        let consumed = SampleCounts {
            processed: 1_466,
            lost: 2,
            rejected: [("not_newer".to_string(), 1)].into(),
            ..Default::default()
        };
        let e = encoder_account(500, &[1_000, 470], &[(3, 990), (0, 480)], consumed.clone());
        assert_eq!((e.published, e.publishers), (1_500, 2));
        assert_eq!((e.before_first_read, e.after_last_read), (3, 9 + 19));
        assert_eq!(e.accounted(), e.published);
        // A restarted controller read only from the second feed: the first
        // feed's readings are all before its first read.
        let e = encoder_account(500, &[1_000, 470], &[(10, 480)], consumed);
        assert_eq!(
            (e.published, e.before_first_read, e.after_last_read),
            (1_500, 1_010, 19)
        );
        // The launcher fell behind at a feed's death: what the controller
        // read of it is published, at least.
        let e = encoder_account(
            500,
            &[980, 470],
            &[(3, 990), (0, 480)],
            SampleCounts::default(),
        );
        assert_eq!((e.published, e.after_last_read), (991 + 500, 19));
    }

    /// A controller's stats that read 43 joint states (3 … 45) and ended
    /// one target converged and one refused.
    fn controller_with_two_targets() -> ProcessStats {
        let mut ctl = ProcessStats::new(Process::Controller);
        let mut joint_states = SampleCounts {
            processed: 40,
            lost: 1,
            ..Default::default()
        };
        joint_states.reject("too_old");
        joint_states.reject("too_old");
        let converged = TargetResult {
            id: 1,
            reachable: true,
            converged: true,
            tracked_error_mm: Some(0.1),
            time_to_converge_s: Some(0.5),
            setpoints_sent: 40,
            ..Default::default()
        };
        let refused = TargetResult {
            id: 2,
            refused_reason: Some("rotation …".into()),
            ..Default::default()
        };
        ctl.set_figures(ControllerFigures {
            joint_states,
            joint_states_seqs: vec![SeqRange { first: 3, last: 45 }],
            targets: vec![converged, refused],
            ..Default::default()
        });
        ctl
    }

    #[test]
    fn report_merges_hops_targets_and_accounting() {
        let mut feed = ProcessStats::new(Process::TrackerFeed);
        feed.published = 100;
        let mut l = Latency::default();
        l.record(50_000);
        feed.set_hop(hop::LOOP, &l);
        let truth = TruthFigures {
            error_mm: 0.2,
            time_to_converge_s: Some(0.4),
            overshoot_mm: Some(0.25),
        };
        feed.set_figures(FeedFigures {
            cpu_ns: Some(1_000_000),
            joint_states_published: Some(50),
            plant: Some(PlantFigures {
                truth: [(1, truth)].into(),
                ..Default::default()
            }),
            ..Default::default()
        });
        let mut reg = ProcessStats::new(Process::Registration);
        let mut c = SampleCounts {
            processed: 90,
            superseded: 3,
            lost: 2,
            ..Default::default()
        };
        c.reject("fre_too_high");
        reg.consumed = Some(c);
        let ctl = controller_with_two_targets();
        let (r, h) = build(&[feed, reg, ctl], &[46], vec![], None);
        assert_eq!(
            r.samples.lost_at_end, 4,
            "100 published, 96 accounted for by registration"
        );
        assert_eq!(r.samples.lost, 6);
        assert_eq!(
            r.samples.processed + r.samples.superseded + r.samples.lost + 1,
            100
        );
        assert_eq!(r.targets[0].true_error_mm, Some(0.2));
        assert_eq!(r.targets[0].time_to_converge_s, Some(0.4), "the truth's");
        assert_eq!(r.targets[0].tracked_time_to_converge_s, Some(0.5));
        assert_eq!(r.targets[0].overshoot_mm, Some(0.25));
        assert_eq!(r.targets[1].true_error_mm, None, "never set out");
        let e = r.encoders.as_ref().expect("the plant had encoders");
        assert_eq!(
            (
                e.published,
                e.consumed.total(),
                e.before_first_read,
                e.after_last_read
            ),
            (50, 43, 3, 4)
        );
        assert_eq!(e.accounted(), 50);
        assert_eq!(r.targets[1].refused_reason.as_deref(), Some("rotation …"));
        assert_eq!(r.latency[hop::LOOP].count, 1);
        assert_eq!(h[hop::MARKERS_TO_POSE].count(), 0);
        assert_eq!(
            r.cpu_ns_per_sample["tracker-feed"], 10_000.0,
            "1 ms over 100 samples"
        );
        assert!(
            r.tables()
                .contains("100 published = 90 processed + 3 superseded + 1 rejected")
        );
        assert!(r.tables().contains(
            "encoder readings: 50 published = 40 processed + 0 superseded + 2 rejected {\"too_old\": 2} + 1 lost + 3 before the controller's first read + 4 after its last\n"
        ));
        assert!(!r.tables().contains("unaccounted"));
    }
}
