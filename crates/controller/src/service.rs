//! The controller's loop (`controller run`), written once against the
//! transport seam ([`shared_types::link`]), so the loop that ships is the one
//! `guidance bench` measures: stale detection, holds and the accounting stay
//! in the measured path.
//!
//! This is the one part of the crate that is not pure: it waits on a
//! transport and reads the monotonic clock. The work is one call into the
//! [`Controller`] per usable pose (or per idle wake-up).

use std::time::Duration;

use shared_types::clock::{monotonic_ns, thread_cpu_ns};
use shared_types::link::{LinkError, Sink, Source, Wait, Waker};
use shared_types::stats::{Latency, ProcessStats, SampleCounts, SequenceTracker, freshest, hop};
use shared_types::transport::SUBSCRIBER_BUFFER;
use shared_types::wire::{JointSetpoint, PoseEstimate, PoseStatus, TargetCommand, TargetEvent};

use crate::servo::{Command, Controller, TargetSpec, Tracking};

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
    /// Tracking is stale: the loop sent this hold.
    Holding(Command),
    /// Tracking is back after a hold of this long.
    Back {
        /// How long it held (ms).
        held_ms: f64,
    },
}

/// The ports of the loop.
pub struct Ports<'a, P, T, S, E> {
    /// Pose estimates, registration → controller (they wake the loop).
    pub poses: &'a mut P,
    /// Targets from anyone (taken at each wake-up).
    pub targets: &'a mut T,
    /// Joint setpoints to the robot.
    pub setpoints: &'a mut S,
    /// How each target ended.
    pub events: &'a mut E,
}

/// Servos on the freshest usable pose of each wake-up, holds when tracking
/// goes stale, publishes how each target ends, until asked to stop (or done,
/// or the upstream has gone, as `settings` says). `to_spec` puts a target
/// from the targets service into both frames. Returns the process's stats:
/// the poses' classes, the `pose_to_setpoint` and `acquired_to_setpoint`
/// hops, and in `extra` the targets, holds and CPU used (`cpu_ns`).
pub fn run<P, T, S, E>(
    ports: Ports<'_, P, T, S, E>,
    wake: &mut impl Waker,
    controller: &mut Controller,
    to_spec: impl Fn(&TargetCommand) -> TargetSpec,
    settings: Settings,
    notice: &mut impl FnMut(Notice),
) -> Result<ProcessStats, LinkError>
where
    P: Source<PoseEstimate>,
    T: Source<TargetCommand>,
    S: Sink<JointSetpoint>,
    E: Sink<TargetEvent>,
{
    let Ports {
        poses,
        targets,
        setpoints,
        events,
    } = ports;
    let mut stats = ProcessStats::new("controller");
    let mut counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    let (mut pose_to_setpoint, mut control_path) = (Latency::default(), Latency::default());
    let mut drained: Vec<PoseEstimate> = Vec::with_capacity(SUBSCRIBER_BUFFER * 4);
    let mut hold_started: Option<u64> = None;
    let mut source_restarts = 0u64;
    let mut hold_spells: Vec<f64> = Vec::new();
    let mut events_sent = 0usize;
    let mut cpu_start: Option<u64> = None;
    loop {
        let outcome = wake.wait(settings.idle_check)?;
        while let Some(t) = targets.try_receive()? {
            controller.add_target(to_spec(&t));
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
        let usable = latest.filter(|p| p.status() == Some(PoseStatus::Ok));
        if let Some(p) = latest.filter(|p| p.status() != Some(PoseStatus::Ok)) {
            counts.reject(p.status().map_or("unknown_status", PoseStatus::name));
            if let Some(status) = p.status() {
                controller.on_refused(status, now);
            }
        }
        let command = match &usable {
            Some(p) => {
                counts.processed += 1;
                if let Some(since) = hold_started.take() {
                    let held_ms = (now - since) as f64 / 1e6;
                    notice(Notice::Back { held_ms });
                    hold_spells.push(held_ms);
                }
                controller.on_tracking(
                    &Tracking {
                        translation_mm: p.measured_translation_mm,
                        rotation_rad: p.measured_rotation_rad,
                        insertion_mm: (p.has_insertion != 0).then_some(p.measured_insertion_mm),
                    },
                    now,
                )
            }
            None => {
                let hold = controller.on_idle(now);
                if let Some(h) = hold {
                    hold_started = Some(now);
                    notice(Notice::Holding(h));
                }
                hold
            }
        };
        if let Some(c) = command {
            let commanded = monotonic_ns();
            let sp = c.to_wire(stats.published, usable.as_ref(), commanded);
            if let Some(p) = &usable {
                pose_to_setpoint.record_between(p.registered_ns, commanded);
                control_path.record_between(p.acquired_ns, commanded);
            }
            setpoints.send(sp)?;
            stats.published += 1;
        }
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
    controller.finish();
    send_target_events(controller, events, events_sent)?;
    stats.consumed = Some(counts);
    stats.set_hop(hop::POSE_TO_SETPOINT, &pose_to_setpoint);
    stats.set_hop(hop::ACQUIRED_TO_SETPOINT, &control_path);
    stats.extra = serde_json::json!({
        "targets": controller.results(),
        "holds": controller.holds(),
        "hold_spells": hold_spells.iter().map(|ms| serde_json::json!({ "held_ms": ms })).collect::<Vec<_>>(),
        "holding_at_exit": controller.holding(),
        "source_restarts": source_restarts,
        "cpu_ns": cpu_start.map_or(0, |s| thread_cpu_ns() - s),
        "wait": wake.stats(),
    });
    Ok(stats)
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
