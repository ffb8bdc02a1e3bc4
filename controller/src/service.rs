//! The controller's loop (`controller run`), written once against the
//! transport seam ([`transport::link`]), so the loop that ships is the one
//! `guidance bench` measures: stale detection, holds and the accounting stay
//! in the measured path.
//!
//! This is the one part of the crate that is not pure: it waits on a
//! transport and reads the monotonic clock. Per wake-up it hands the
//! [`Controller`] every joint state (they all go into the encoder history)
//! and the freshest pose, then asks it for the setpoint to send.

use std::time::Duration;

use shared_types::clock::{monotonic_ns, thread_cpu_ns};
use shared_types::stats::{
    Latency, PUBLISHERS_KEPT, ProcessStats, SampleCounts, SequenceCheck, SequenceTracker, freshest,
    hop,
};
use shared_types::wire::{
    JointSetpoint, JointState, NavigationCommand, NavigationKind, PoseEstimate, PoseStatus,
    SetpointStatus, TargetEvent,
};
use transport::link::{LinkError, Sink, Source, Wait, Waker};
use transport::services::SUBSCRIBER_BUFFER;

use crate::servo::{Command, Controller, HoldReason, TargetSpec, TrackedPose};

/// How the loop runs.
#[derive(Debug, Clone, Copy)]
pub struct Settings {
    /// How often the loop looks at the time when no pose comes (for the
    /// stale hold and the target timeouts).
    pub idle_check: Duration,
    /// End once every target is done (a targets file was given).
    pub until_done: bool,
    /// End when the poses' publisher has gone and its samples are taken
    /// (the benchmark).
    pub until_upstream_leaves: bool,
}

/// What the loop has to tell its user.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Notice {
    /// Poses from a new publisher (registration restarted).
    NewPublisher,
    /// Joint states from a new publisher (the feed or the robot's driver
    /// restarted): the target in hand starts again from where they put the
    /// motors (`Controller::encoders_restarted`).
    EncodersRestarted,
    /// Tracking or the encoders went stale: the loop sent this hold.
    Holding {
        /// The hold setpoint.
        command: Command,
        /// Why.
        reason: HoldReason,
        /// The stale time in force (ms).
        stale_after_ms: f64,
    },
    /// Moving again after a hold of this long.
    Back {
        /// How long it held (ms).
        held_ms: f64,
    },
}

/// The ports of the loop.
pub struct Ports<'a, P, J, T, S, E> {
    /// Pose estimates, registration → controller (they wake the loop).
    pub poses: &'a mut P,
    /// Joint states, the robot's encoders → controller (they wake the loop).
    pub joint_states: &'a mut J,
    /// Navigation commands: targets, stop, emergency (taken at each wake-up).
    pub navigation: &'a mut T,
    /// Joint setpoints to the robot.
    pub setpoints: &'a mut S,
    /// How each target ended.
    pub events: &'a mut E,
}

/// Takes every joint state and the freshest pose of each wake-up, sends
/// the setpoint the controller makes of them, holds when tracking or the
/// encoders go stale, and publishes how each target ends, until asked to
/// stop (or done, or the upstream has gone, as `settings` says). `to_spec`
/// puts a navigation command's target into both frames; a stop or an
/// emergency sends its one hold at once, and nothing follows it until the
/// next target (or, after an emergency, until the drives are on again). Returns the
/// process's stats: the poses' classes (`consumed`), the joint states'
/// (`extra.joint_states`, and the first and last seq read from each
/// publisher in turn, `extra.joint_states_seqs`; `extra.encoder_restarts`
/// counts their new publishers after the first), the `pose_to_setpoint`, `acquired_to_setpoint`
/// and `encoders_to_setpoint` hops, and in `extra` the targets, holds and
/// CPU used (`cpu_ns`).
pub fn run<P, J, T, S, E>(
    ports: Ports<'_, P, J, T, S, E>,
    wake: &mut impl Waker,
    controller: &mut Controller,
    to_spec: impl Fn(&NavigationCommand) -> TargetSpec,
    settings: Settings,
    notice: &mut impl FnMut(Notice),
) -> Result<ProcessStats, LinkError>
where
    P: Source<PoseEstimate>,
    J: Source<JointState>,
    T: Source<NavigationCommand>,
    S: Sink<JointSetpoint>,
    E: Sink<TargetEvent>,
{
    let Ports {
        poses,
        joint_states,
        navigation,
        setpoints,
        events,
    } = ports;
    let mut navigation_counts = SampleCounts::default();
    let mut navigation_log: Vec<NavigationRecord> = Vec::new();
    let mut stats = ProcessStats::new("controller");
    let mut counts = SampleCounts::default();
    let mut encoder_counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    let mut encoder_seq = SequenceTracker::default();
    // The first and last joint-state seq read from each publisher in turn:
    // what the feed published before and after them, the controller never
    // read.
    let mut encoder_seqs: Vec<(u64, u64)> = Vec::new();
    let (mut pose_to_setpoint, mut control_path, mut encoder_path) =
        (Latency::default(), Latency::default(), Latency::default());
    let mut drained: Vec<PoseEstimate> = Vec::with_capacity(SUBSCRIBER_BUFFER * 4);
    let mut source_restarts = 0u64;
    let mut encoder_restarts = 0u64;
    let mut events_sent = 0usize;
    let mut cpu_start: Option<u64> = None;
    let mut holding = false;
    loop {
        let outcome = wake.wait(settings.idle_check)?;
        while let Some(c) = navigation.try_receive()? {
            if let Some(last) = navigation_log.last_mut() {
                last.setpoints_after = stats.published - last.published_before;
            }
            let kind = c.kind();
            let hold = match kind {
                None => {
                    navigation_counts.reject("unknown_kind");
                    None
                }
                Some(NavigationKind::Move | NavigationKind::Queue) if controller.drives_off() => {
                    navigation_counts.reject("drives_off");
                    None
                }
                Some(k @ (NavigationKind::Move | NavigationKind::Queue)) => {
                    controller.label_target(c.target_id, &c.label());
                    if k == NavigationKind::Move {
                        controller.replace_targets(to_spec(&c));
                    } else {
                        controller.add_target(to_spec(&c));
                    }
                    navigation_counts.processed += 1;
                    None
                }
                Some(k @ (NavigationKind::Stop | NavigationKind::Emergency)) => {
                    navigation_counts.processed += 1;
                    controller.stop(k == NavigationKind::Emergency)
                }
                Some(NavigationKind::Enable) => {
                    navigation_counts.processed += 1;
                    controller.drives_on()
                }
            };
            if let Some(h) = hold {
                let commanded = monotonic_ns();
                let encoders_ns = controller.encoders_ns().unwrap_or(0);
                setpoints.send(h.to_wire(stats.published, None, encoders_ns, commanded))?;
                stats.published += 1;
            }
            if navigation_log.len() < NAVIGATION_KEPT {
                navigation_log.push(NavigationRecord {
                    kind: kind.map_or("unknown", NavigationKind::name),
                    target_id: c.target_id,
                    published_before: stats.published - u64::from(hold.is_some()),
                    setpoints_after: 0,
                });
            }
        }
        let mut took_encoders = false;
        while let Some(state) = joint_states.try_receive()? {
            let new_publisher = joint_states.take_new_publishers() > 0;
            if new_publisher {
                encoder_seq = SequenceTracker::default();
                if controller.encoders_restarted() {
                    encoder_restarts += 1;
                    notice(Notice::EncodersRestarted);
                }
            }
            match encoder_seq.check(state.seq) {
                SequenceCheck::NotNewer => {
                    encoder_counts.reject("not_newer");
                    continue;
                }
                SequenceCheck::InOrder { lost } => encoder_counts.lost += lost,
            }
            let full = encoder_seqs.len() == PUBLISHERS_KEPT;
            match encoder_seqs.last_mut() {
                Some(range) if !new_publisher || full => range.1 = state.seq,
                _ => encoder_seqs.push((state.seq, state.seq)),
            }
            match controller.on_joint_state_wire(&state, monotonic_ns()) {
                Ok(()) => {
                    encoder_counts.processed += 1;
                    took_encoders = true;
                }
                Err(refused) => encoder_counts.reject(refused.name()),
            }
        }
        drained.clear();
        while let Some(p) = poses.try_receive()? {
            drained.push(p);
        }
        if poses.take_new_publishers() > 0 {
            notice(Notice::NewPublisher);
            seq = SequenceTracker::default();
            source_restarts += 1;
        }
        let now = monotonic_ns();
        let latest = freshest(&drained, |p| p.seq, &mut seq, &mut counts);
        if let Some(p) = &latest {
            cpu_start.get_or_insert_with(thread_cpu_ns);
            wake.observed(0, p.registered_ns);
        }
        let mut used: Option<PoseEstimate> = None;
        if let Some(p) = latest {
            match p.status() {
                Some(PoseStatus::Ok) => {
                    let pose = TrackedPose::from_wire(&p);
                    match controller.on_pose(&pose, now) {
                        Ok(()) => {
                            counts.processed += 1;
                            used = Some(p);
                        }
                        Err(refused) => counts.reject(refused.name()),
                    }
                }
                status => {
                    counts.reject(status.map_or("unknown_status", PoseStatus::name));
                    if let Some(status) = status {
                        controller.on_refused(status, now);
                    }
                }
            }
        }
        if took_encoders {
            cpu_start.get_or_insert_with(thread_cpu_ns);
        }
        if let Some(c) = controller.step(now) {
            let commanded = monotonic_ns();
            let encoders_ns = controller.encoders_ns().unwrap_or(0);
            let sp = c.to_wire(stats.published, used.as_ref(), encoders_ns, commanded);
            if let Some(p) = &used {
                pose_to_setpoint.record_between(p.registered_ns, commanded);
                control_path.record_between(p.acquired_ns, commanded);
            }
            if took_encoders {
                encoder_path.record_between(encoders_ns, commanded);
            }
            setpoints.send(sp)?;
            stats.published += 1;
            if c.status == SetpointStatus::Holding {
                if let Some(reason) = controller.holding() {
                    notice(Notice::Holding {
                        command: c,
                        reason,
                        stale_after_ms: controller.stale_after_ns() as f64 / 1e6,
                    });
                }
            }
        }
        let now_holding = controller.holding().is_some();
        if holding && !now_holding {
            if let Some(held_ms) = controller.hold_spells().last().and_then(|s| s.held_ms) {
                notice(Notice::Back { held_ms });
            }
        }
        holding = now_holding;
        events_sent = send_target_events(controller, events, events_sent)?;
        let finished = match outcome {
            Wait::Stop => true,
            Wait::Gone => settings.until_upstream_leaves && drained.is_empty(),
            Wait::Ready | Wait::TimedOut => false,
        } || (settings.until_done && controller.done());
        if finished {
            break;
        }
    }
    if let Some(last) = navigation_log.last_mut() {
        last.setpoints_after = stats.published - last.published_before;
    }
    controller.finish();
    send_target_events(controller, events, events_sent)?;
    stats.consumed = Some(counts);
    stats.set_hop(hop::POSE_TO_SETPOINT, &pose_to_setpoint);
    stats.set_hop(hop::ACQUIRED_TO_SETPOINT, &control_path);
    stats.set_hop(hop::ENCODERS_TO_SETPOINT, &encoder_path);
    stats.extra = serde_json::json!({
        "targets": controller.results(),
        "joint_states": encoder_counts,
        "joint_states_seqs": encoder_seqs
            .iter()
            .map(|(first, last)| serde_json::json!({ "first": first, "last": last }))
            .collect::<Vec<_>>(),
        "holds": controller.holds(),
        "hold_spells": controller.hold_spells(),
        "holding_at_exit": controller.holding(),
        "stale_after_ms": controller.stale_after_ns() as f64 / 1e6,
        "tracking_period_ms": controller.tracking_period_ns().map(|p| p as f64 / 1e6),
        "source_restarts": source_restarts,
        "encoder_restarts": encoder_restarts,
        "navigation": navigation_counts,
        "navigation_log": navigation_log,
        "drives_off_at_exit": controller.drives_off(),
        "cpu_ns": cpu_start.map_or(0, |s| thread_cpu_ns() - s),
        "wait": wake.stats(),
    });
    Ok(stats)
}

/// Navigation commands kept in the report; later ones are only counted.
const NAVIGATION_KEPT: usize = 256;

/// One navigation command, as the report shows it.
#[derive(Debug, Clone, serde::Serialize)]
struct NavigationRecord {
    kind: &'static str,
    target_id: u32,
    /// Setpoints published before it.
    #[serde(skip)]
    published_before: u64,
    /// Setpoints published from it until the next command (or the end): a
    /// stop's is its one hold, an emergency's its one drives-off.
    setpoints_after: u64,
}

/// Publishes the results after the first `sent`; returns how many are sent.
fn send_target_events(
    controller: &Controller,
    events: &mut impl Sink<TargetEvent>,
    sent: usize,
) -> Result<usize, LinkError> {
    let results = controller.results();
    for (i, r) in results.iter().enumerate().skip(sent) {
        events.send(r.to_event(i as u64, monotonic_ns()))?;
    }
    Ok(results.len())
}
