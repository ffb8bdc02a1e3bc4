//! The controller's loop (`controller run`), written once against the
//! transport seam ([`transport::link`]), so the loop that ships is the one
//! `guidance bench` measures: stale detection, holds and the accounting stay
//! in the measured path.
//!
//! This is the one part of the crate that is not pure: it waits on a
//! transport and reads the monotonic clock. Per wake-up it hands the
//! [`Controller`] every joint state (they all go into the encoder history)
//! and the freshest pose, then asks it for the setpoint to send.

use shared_types::process::Process;
use std::time::Duration;

use shared_types::clock::{monotonic_ns, thread_cpu_ns};
use shared_types::figures::{ControllerFigures, FaultRecord, NavigationRecord, SeqRange};
use shared_types::process_stats::ProcessStats;
use shared_types::stats::{Latency, PUBLISHERS_KEPT, SampleCounts, hop};
use shared_types::wire::{
    DriveEvent, JointSetpoint, JointState, NavigationCommand, NavigationKind, PoseEstimate,
    PoseStatus, SetpointStatus, TargetEvent,
};
use transport::link::{LinkError, Sink, Source, Wait, Waker};
use transport::sequenced::{SequencedInput, Taken};
use transport::services::SUBSCRIBER_BUFFER;

use crate::needle::NeedleStrategy;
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
    /// The drives' state changed, or a START_UP was answered.
    Drives(DriveEvent),
}

/// The ports of the loop.
pub struct Ports<'a, P, J, T, S, E, D> {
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
    /// The drives' state: faults, and START_UP's answers.
    pub drive_events: &'a mut D,
    /// A needle strategy for a needle in tissue, which gives the controller
    /// its motions and is handed each wake-up's tip readings; `None`: the
    /// targets go to the controller as they come.
    pub needle: Option<&'a mut NeedleStrategy>,
}

/// Takes every joint state, then the navigation's commands, then the
/// freshest pose of each wake-up, sends the setpoint the controller makes
/// of them, holds when tracking or the encoders go stale, and publishes how
/// each target ends, until asked to
/// stop (or done, or the upstream has gone, as `settings` says). `to_spec`
/// puts a navigation command's target into both frames; a stop or an
/// emergency sends its one hold at once, and nothing follows it until the
/// next target (or, after an emergency, until the drives are on again). Returns the
/// process's stats: the poses' classes (`consumed`), the joint states'
/// (`extra.joint_states`, and the first and last seq read from each
/// publisher in turn, `extra.joint_states_seqs`; `extra.encoder_restarts`
/// counts their new publishers after the first), the `pose_to_setpoint`, `acquired_to_setpoint`
/// and `encoders_to_setpoint` hops; and its figures (the targets, holds,
/// faults, CPU used), for `extra`.
pub fn run<P, J, T, S, E, D>(
    ports: Ports<'_, P, J, T, S, E, D>,
    wake: &mut impl Waker,
    controller: &mut Controller,
    to_spec: impl Fn(&NavigationCommand) -> TargetSpec,
    settings: Settings,
    notice: &mut impl FnMut(Notice),
) -> Result<(ProcessStats, ControllerFigures), LinkError>
where
    P: Source<PoseEstimate>,
    J: Source<JointState>,
    T: Source<NavigationCommand>,
    S: Sink<JointSetpoint>,
    E: Sink<TargetEvent>,
    D: Sink<DriveEvent>,
{
    let Ports {
        poses,
        joint_states,
        navigation,
        setpoints,
        events,
        drive_events,
        mut needle,
    } = ports;
    let mut state = LoopState::new();
    loop {
        let outcome = wake.wait(settings.idle_check)?;
        // The readings first: a STOP that waited with them brakes from
        // where the motors were last read, not from the wake-up before.
        let took_encoders = state.take_joint_states(joint_states, controller, notice)?;
        state.take_navigation(
            navigation,
            (controller, needle.as_deref_mut()),
            &to_spec,
            setpoints,
        )?;
        if controller.encoders_ns().is_none() {
            // Before any reading: is there anyone to wait for?
            if let Some(n) = joint_states.publishers() {
                controller.encoder_publisher_exists(n > 0);
            }
        }
        state.drain_poses(poses, notice)?;
        let now = monotonic_ns();
        let used = state.use_freshest_pose(controller, wake, now);
        if took_encoders {
            state.cpu_start.get_or_insert_with(thread_cpu_ns);
        }
        state.step_and_send(
            controller,
            setpoints,
            used.as_ref(),
            took_encoders,
            now,
            notice,
        )?;
        if let Some(strategy) = needle.as_deref_mut() {
            state.steer(strategy, controller);
        }
        state.tell_when_back(controller, notice);
        // A fault's drive event goes before the event of the target it
        // ended, so the navigation hears the fault first.
        state.send_drive_events(controller, drive_events, notice)?;
        state.events_sent = send_target_events(controller, events, state.events_sent)?;
        let finished = match outcome {
            Wait::Stop => true,
            Wait::Gone => settings.until_upstream_leaves && state.drained.is_empty(),
            Wait::Ready | Wait::TimedOut => false,
        } || (settings.until_done
            && controller.done()
            && needle.as_deref().is_none_or(NeedleStrategy::done));
        if finished {
            break;
        }
    }
    state.close_navigation_log();
    controller.finish();
    state.send_drive_events(controller, drive_events, notice)?;
    send_target_events(controller, events, state.events_sent)?;
    let (stats, mut figures) = state.into_stats(controller, wake);
    figures.needle = needle.as_deref().map(NeedleStrategy::figures);
    Ok((stats, figures))
}

/// What the loop counts and measures between its wake-ups.
struct LoopState {
    stats: ProcessStats,
    /// The poses' classes.
    counts: SampleCounts,
    pose_input: SequencedInput,
    encoder_counts: SampleCounts,
    encoder_input: SequencedInput,
    /// The first and last joint-state seq read from each publisher in turn:
    /// what the feed published before and after them, the controller never
    /// read.
    encoder_seqs: Vec<(u64, u64)>,
    navigation_counts: SampleCounts,
    navigation_log: Vec<NavigationRecord>,
    pose_to_setpoint: Latency,
    control_path: Latency,
    encoder_path: Latency,
    /// This wake-up's poses, oldest first.
    drained: Vec<PoseEstimate>,
    source_restarts: u64,
    encoder_restarts: u64,
    events_sent: usize,
    cpu_start: Option<u64>,
    holding: bool,
    drive_events_sent: u64,
    /// Setpoints sent while a fault was latched that were not its hold: a
    /// fault holds every joint, so none.
    moved_while_faulted: u64,
    /// This wake-up's tip readings (robot frame), for a needle strategy.
    tips: Vec<nalgebra::Point3<f64>>,
    /// This wake-up's targets seen on confirmation images (robot frame).
    images: Vec<nalgebra::Point3<f64>>,
}

impl LoopState {
    fn new() -> Self {
        Self {
            stats: ProcessStats::new(Process::Controller),
            counts: SampleCounts::default(),
            pose_input: SequencedInput::default(),
            encoder_counts: SampleCounts::default(),
            encoder_input: SequencedInput::default(),
            encoder_seqs: Vec::new(),
            navigation_counts: SampleCounts::default(),
            navigation_log: Vec::new(),
            pose_to_setpoint: Latency::default(),
            control_path: Latency::default(),
            encoder_path: Latency::default(),
            drained: Vec::with_capacity(SUBSCRIBER_BUFFER * 4),
            source_restarts: 0,
            encoder_restarts: 0,
            events_sent: 0,
            cpu_start: None,
            holding: false,
            drive_events_sent: 0,
            moved_while_faulted: 0,
            tips: Vec::with_capacity(SUBSCRIBER_BUFFER * 4),
            images: Vec::with_capacity(SUBSCRIBER_BUFFER * 4),
        }
    }

    /// Hands the needle strategy this wake-up's tip readings and images
    /// (those of usable poses), after the controller's step: its next
    /// motion where one ended, the judging of an insertion under way.
    fn steer(&mut self, strategy: &mut NeedleStrategy, controller: &mut Controller) {
        let usable = |p: &&PoseEstimate| p.status() == Some(PoseStatus::Ok);
        self.tips.clear();
        self.tips.extend(
            self.drained
                .iter()
                .filter(usable)
                .filter_map(PoseEstimate::tip_robot),
        );
        self.images.clear();
        self.images.extend(
            self.drained
                .iter()
                .filter(usable)
                .filter_map(PoseEstimate::image_target_robot),
        );
        strategy.step(controller, &self.tips, &self.images);
    }

    /// Publishes the drive events the controller has news of, and tells them.
    fn send_drive_events(
        &mut self,
        controller: &mut Controller,
        drive_events: &mut impl Sink<DriveEvent>,
        notice: &mut impl FnMut(Notice),
    ) -> Result<(), LinkError> {
        for news in controller.take_drive_news() {
            let e = news.to_wire(self.drive_events_sent);
            drive_events.send(e)?;
            self.drive_events_sent += 1;
            notice(Notice::Drives(e));
        }
        Ok(())
    }

    /// Takes every navigation command: targets into the controller, and a
    /// stop's, an emergency's or drives-on's one hold sent at once.
    fn take_navigation(
        &mut self,
        navigation: &mut impl Source<NavigationCommand>,
        (controller, mut needle): (&mut Controller, Option<&mut NeedleStrategy>),
        to_spec: &impl Fn(&NavigationCommand) -> TargetSpec,
        setpoints: &mut impl Sink<JointSetpoint>,
    ) -> Result<(), LinkError> {
        while let Some(c) = navigation.try_receive()? {
            if let Some(last) = self.navigation_log.last_mut() {
                last.setpoints_after = self.stats.published - last.published_before;
            }
            let kind = c.kind();
            // The navigation stops the robot or takes it over: the needle
            // strategy gives no motion after it (an insert gives it anew).
            if let (Some(strategy), Some(k)) = (needle.as_deref_mut(), kind) {
                if k != NavigationKind::Enable {
                    strategy.abort(&format!("ended by the navigation's {}", k.name()));
                }
            }
            let hold = self.navigate(
                kind,
                &c,
                (controller, needle.as_deref_mut()),
                to_spec,
                monotonic_ns(),
            );
            if let Some(h) = hold {
                let commanded = monotonic_ns();
                let encoders_ns = controller.encoders_ns().unwrap_or(0);
                setpoints.send(h.to_wire(self.stats.published, None, encoders_ns, commanded))?;
                controller.sent(self.stats.published, h.status);
                self.stats.published += 1;
            }
            if self.navigation_log.len() < NAVIGATION_KEPT {
                self.navigation_log.push(NavigationRecord {
                    kind: kind.map_or("unknown", NavigationKind::name).to_string(),
                    target_id: c.target_id,
                    published_before: self.stats.published - u64::from(hold.is_some()),
                    setpoints_after: 0,
                });
            }
        }
        Ok(())
    }

    /// One navigation command of `kind` to the controller, counted; the
    /// hold it makes, if any.
    fn navigate(
        &mut self,
        kind: Option<NavigationKind>,
        c: &NavigationCommand,
        (controller, needle): (&mut Controller, Option<&mut NeedleStrategy>),
        to_spec: &impl Fn(&NavigationCommand) -> TargetSpec,
        now_ns: u64,
    ) -> Option<Command> {
        use NavigationKind::{Insert, Move, Queue, Withdraw};
        match kind {
            None => {
                self.navigation_counts.reject("unknown_kind");
                None
            }
            Some(Move | Queue | Insert | Withdraw) if controller.drives_off() => {
                self.navigation_counts.reject("drives_off");
                None
            }
            Some(Move | Queue | Insert | Withdraw) if controller.fault().is_some() => {
                self.navigation_counts.reject("drive_fault");
                None
            }
            Some(Withdraw) => {
                controller.label_target(c.target_id, &c.label());
                controller.insert_only(c.target_id);
                controller.replace_targets(to_spec(c));
                self.navigation_counts.processed += 1;
                None
            }
            Some(Insert) => {
                controller.label_target(c.target_id, &c.label());
                match needle {
                    Some(strategy) => strategy.take(controller, to_spec(c)),
                    None => controller.replace_targets(to_spec(c)),
                }
                self.navigation_counts.processed += 1;
                None
            }
            Some(k @ (NavigationKind::Move | NavigationKind::Queue)) => {
                controller.label_target(c.target_id, &c.label());
                if k == NavigationKind::Move {
                    controller.replace_targets(to_spec(c));
                } else {
                    controller.add_target(to_spec(c));
                }
                self.navigation_counts.processed += 1;
                None
            }
            Some(k @ (NavigationKind::Stop | NavigationKind::Emergency)) => {
                self.navigation_counts.processed += 1;
                controller.stop(k == NavigationKind::Emergency, now_ns)
            }
            Some(NavigationKind::Enable) => {
                self.navigation_counts.processed += 1;
                controller.start_up(c.seq, now_ns)
            }
        }
    }

    /// Takes every joint state into the encoder history; whether any was
    /// taken. A new publisher restarts the encoders.
    fn take_joint_states(
        &mut self,
        joint_states: &mut impl Source<JointState>,
        controller: &mut Controller,
        notice: &mut impl FnMut(Notice),
    ) -> Result<bool, LinkError> {
        let mut took_encoders = false;
        while let Some(Taken {
            sample: state,
            restarted: new_publisher,
            ..
        }) = self
            .encoder_input
            .next(joint_states, &mut self.encoder_counts)?
        {
            if new_publisher && controller.encoders_restarted() {
                self.encoder_restarts += 1;
                notice(Notice::EncodersRestarted);
            }
            let full = self.encoder_seqs.len() == PUBLISHERS_KEPT;
            match self.encoder_seqs.last_mut() {
                Some(range) if !new_publisher || full => range.1 = state.seq,
                _ => self.encoder_seqs.push((state.seq, state.seq)),
            }
            match controller.on_joint_state_wire(&state, monotonic_ns()) {
                Ok(()) => {
                    self.encoder_counts.processed += 1;
                    took_encoders = true;
                }
                Err(refused) => self.encoder_counts.reject(refused.name()),
            }
        }
        Ok(took_encoders)
    }

    /// Takes every pose of this wake-up into `drained`.
    fn drain_poses(
        &mut self,
        poses: &mut impl Source<PoseEstimate>,
        notice: &mut impl FnMut(Notice),
    ) -> Result<(), LinkError> {
        if self.pose_input.drain(poses, &mut self.drained)? {
            notice(Notice::NewPublisher);
            self.source_restarts += 1;
        }
        Ok(())
    }

    /// Hands the freshest drained pose to the controller (what it
    /// overtook is counted superseded); the pose if it was used.
    fn use_freshest_pose(
        &mut self,
        controller: &mut Controller,
        wake: &mut impl Waker,
        now: u64,
    ) -> Option<PoseEstimate> {
        let latest = self.pose_input.freshest(&self.drained, &mut self.counts)?;
        self.cpu_start.get_or_insert_with(thread_cpu_ns);
        wake.observed(0, latest.registered_ns);
        match latest.status() {
            Some(PoseStatus::Ok) => match controller.on_pose(&TrackedPose::from_wire(&latest), now)
            {
                Ok(()) => {
                    self.counts.processed += 1;
                    Some(latest)
                }
                Err(refused) => {
                    self.counts.reject(refused.name());
                    None
                }
            },
            status => {
                self.counts
                    .reject(status.map_or("unknown_status", PoseStatus::name));
                if let Some(status) = status {
                    controller.on_refused(status, now);
                }
                None
            }
        }
    }

    /// Steps the controller and sends its setpoint, if any, timing the
    /// hops it ends; a hold is told.
    fn step_and_send(
        &mut self,
        controller: &mut Controller,
        setpoints: &mut impl Sink<JointSetpoint>,
        used: Option<&PoseEstimate>,
        took_encoders: bool,
        now: u64,
        notice: &mut impl FnMut(Notice),
    ) -> Result<(), LinkError> {
        let Some(c) = controller.step(now) else {
            return Ok(());
        };
        let commanded = monotonic_ns();
        let encoders_ns = controller.encoders_ns().unwrap_or(0);
        let sp = c.to_wire(self.stats.published, used, encoders_ns, commanded);
        if let Some(p) = used {
            self.pose_to_setpoint
                .record_between(p.registered_ns, commanded);
            self.control_path.record_between(p.acquired_ns, commanded);
        }
        if took_encoders {
            self.encoder_path.record_between(encoders_ns, commanded);
        }
        setpoints.send(sp)?;
        controller.sent(self.stats.published, c.status);
        self.stats.published += 1;
        // A fault's brake, or the START_UP that clears it: the drives
        // switched on where the motors are, and its self-test.
        let held = matches!(
            c.status,
            SetpointStatus::Faulted | SetpointStatus::DrivesOn | SetpointStatus::SelfTest
        );
        if controller.fault().is_some() && !held {
            self.moved_while_faulted += 1;
        }
        if c.status == SetpointStatus::Holding {
            if let Some(reason) = controller.holding() {
                notice(Notice::Holding {
                    command: c,
                    reason,
                    stale_after_ms: controller.stale_after_ns() as f64 / 1e6,
                });
            }
        }
        Ok(())
    }

    /// Tells when a hold has ended, with how long it held.
    fn tell_when_back(&mut self, controller: &Controller, notice: &mut impl FnMut(Notice)) {
        let now_holding = controller.holding().is_some();
        if self.holding && !now_holding {
            if let Some(held_ms) = controller.hold_spells().last().and_then(|s| s.held_ms) {
                notice(Notice::Back { held_ms });
            }
        }
        self.holding = now_holding;
    }

    /// The last navigation command's setpoints are those sent until the end.
    fn close_navigation_log(&mut self) {
        if let Some(last) = self.navigation_log.last_mut() {
            last.setpoints_after = self.stats.published - last.published_before;
        }
    }

    /// The process's stats at the end, and its figures.
    fn into_stats(
        self,
        controller: &Controller,
        wake: &impl Waker,
    ) -> (ProcessStats, ControllerFigures) {
        let mut stats = self.stats;
        stats.consumed = Some(self.counts);
        stats.set_hop(hop::POSE_TO_SETPOINT, &self.pose_to_setpoint);
        stats.set_hop(hop::ACQUIRED_TO_SETPOINT, &self.control_path);
        stats.set_hop(hop::ENCODERS_TO_SETPOINT, &self.encoder_path);
        let figures = ControllerFigures {
            targets: controller.results().to_vec(),
            joint_states: self.encoder_counts,
            joint_states_seqs: self
                .encoder_seqs
                .iter()
                .map(|&(first, last)| SeqRange { first, last })
                .collect(),
            holds: controller.holds(),
            holds_short_taken: controller.holds_short(),
            hold_spells: controller.hold_spells().to_vec(),
            holding_at_exit: controller.holding(),
            stale_after_ms: controller.stale_after_ns() as f64 / 1e6,
            tracking_period_ms: controller.tracking_period_ns().map(|p| p as f64 / 1e6),
            source_restarts: self.source_restarts,
            encoder_restarts: self.encoder_restarts,
            navigation: self.navigation_counts,
            navigation_log: self.navigation_log,
            drives_off_at_exit: controller.drives_off(),
            faults: controller
                .faults_seen()
                .iter()
                .map(|d| FaultRecord {
                    kind: d.fault.name().to_string(),
                    joint: d
                        .joint
                        .map(|j| shared_types::wire::JOINT_NAMES[j].to_string()),
                    detected_ns: d.at_ns,
                    text: d.text(),
                })
                .collect(),
            fault_at_exit: controller.fault().map(|d| d.text()),
            setpoints_while_faulted_not_held: self.moved_while_faulted,
            cpu_ns: self.cpu_start.map_or(0, |s| thread_cpu_ns() - s),
            wait: wake.stats(),
            needle: None,
            run: None,
        };
        (stats, figures)
    }
}

/// Navigation commands kept in the report; later ones are only counted.
const NAVIGATION_KEPT: usize = 256;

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
