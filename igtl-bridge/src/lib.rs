//! What the loop shows a viewer over OpenIGTLink, decided without I/O.
//!
//! [`Bridge`] takes the poses, setpoints and target events the loop publishes,
//! with the time, and says which messages to send:
//!
//! - `MarkerToScanner`: `scanner_from_marker` of each usable pose;
//! - `RobotToScanner`: the calibrated robot base, `scanner_from_robot`
//!   (static: on connect and once a second);
//! - `NeedleToScanner`: the needle the controller predicts from tracking,
//!   `scanner_from_robot · needle_frame(predicted joints)`: origin at the tip,
//!   ẑ along the needle;
//! - `TargetToScanner`: the target in hand (a translation);
//! - STATUS (device `NeedleBridge`): tracking stale or back, a drive fault
//!   (`HardwareFault`, 18) or the drives' answer to a START_UP, a target refused,
//!   converged or given up.
//!
//! A process crate: it stands on the ground floor and on `workflow`, the
//! phase machine it serves; on no other process crate.
//!
//! Transforms are rate-limited per stream (a viewer draws at 60 Hz; the loop
//! runs at 500 Hz): the freshest pose waits for its slot, so the last state
//! is always shown, and every pose is counted as sent, superseded or
//! rejected. Every transform carries, as version-2 metadata, the
//! `TransformStatus` PLUS writes and the loop's own `SourceSeq` (the marker
//! sample it came from), so a viewer or a test can match it to the loop; a
//! client sent header version 1 gets them without ([`in_version`]).

use igtl::{Content, Message, Timestamp, status_code};
use nalgebra::Isometry3;
use robot_model::{ExitAngle, Joints, needle_frame};
use shared_types::stats::SampleCounts;
use shared_types::wire::{
    DriveEvent, DriveState, JointSetpoint, PoseEstimate, PoseStatus, TargetEvent, TargetOutcome,
};
use transport::sequenced::SequencedInput;

/// Device names on the wire (PLUS / 3D Slicer convention: `<From>To<To>`).
pub mod args;

pub mod device {
    /// The marker frame in scanner coordinates.
    pub const MARKER: &str = "MarkerToScanner";
    /// The robot base in scanner coordinates.
    pub const ROBOT: &str = "RobotToScanner";
    /// The predicted needle (tip origin, needle along z).
    pub const NEEDLE: &str = "NeedleToScanner";
    /// The target in hand.
    pub const TARGET: &str = "TargetToScanner";
    /// STATUS messages.
    pub const STATUS: &str = "NeedleBridge";
}

/// Metadata key of the marker sample a transform came from.
pub const SOURCE_SEQ_KEY: &str = "SourceSeq";

/// How the bridge paces and labels what it sends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BridgeConfig {
    /// Least time between two transforms of one stream (ns); 0 sends every sample.
    pub min_interval_ns: u64,
    /// No usable pose for this long is stale tracking (ns).
    pub stale_after_ns: u64,
    /// How often the static transforms are repeated (ns).
    pub static_every_ns: u64,
    /// CLOCK_REALTIME − CLOCK_MONOTONIC (ns): viewers expect wall-clock stamps.
    pub wall_minus_monotonic_ns: i64,
}

impl BridgeConfig {
    /// `rate_hz` transforms per stream per second at most; `None` for every sample.
    pub fn with_rate(rate_hz: Option<f64>) -> Self {
        Self {
            min_interval_ns: rate_hz.map_or(0, |r| (1e9 / r).round() as u64),
            stale_after_ns: 200_000_000,
            static_every_ns: 1_000_000_000,
            wall_minus_monotonic_ns: 0,
        }
    }
}

/// How the samples handed to [`Bridge::on_poses`] and
/// [`Bridge::on_setpoints`] came.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// They woke the bridge: the freshest is sent at once if its slot is open.
    Fresh,
    /// They piled up while the bridge slept between slots: the freshest
    /// waits for a newer one (or the linger), so what is sent is new.
    Backlog,
}

/// A message to send, with the loop stamp it measures latency from.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// The message.
    pub message: Message,
    /// What it was made from.
    pub origin: Origin,
}

/// Which loop sample a message shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// A pose, published by registration at `registered_ns`.
    Pose {
        /// When the pose was published (ns).
        registered_ns: u64,
    },
    /// A setpoint, published by the controller at `commanded_ns`.
    Setpoint {
        /// When the setpoint was published (ns).
        commanded_ns: u64,
    },
    /// Static transforms and STATUS.
    State,
}

/// One rate-limited stream: the freshest sample waiting for its slot.
#[derive(Debug)]
struct Slot<T> {
    pending: Option<T>,
    /// When `pending` arrived (ns).
    pending_since_ns: u64,
    last_sent_ns: Option<u64>,
}

/// How long a sample that found its slot closed waits for a newer one
/// before it is sent anyway (ns): while samples flow, each slot goes to the
/// first sample after it opens, as fresh as can be; when they stop, the last
/// one still reaches the viewer.
const LINGER_NS: u64 = 20_000_000;

impl<T> Slot<T> {
    fn new() -> Self {
        Self {
            pending: None,
            pending_since_ns: 0,
            last_sent_ns: None,
        }
    }

    /// Queues `sample`; true if it replaced one still waiting.
    fn offer(&mut self, sample: T, now_ns: u64) -> bool {
        self.pending_since_ns = now_ns;
        self.pending.replace(sample).is_some()
    }

    /// The pending sample if its slot is open and it has waited `min_wait_ns`.
    fn take_if_due(&mut self, now_ns: u64, interval_ns: u64, min_wait_ns: u64) -> Option<T> {
        let due = self
            .last_sent_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= interval_ns)
            && now_ns.saturating_sub(self.pending_since_ns) >= min_wait_ns;
        if !due {
            return None;
        }
        let sample = self.pending.take()?;
        self.last_sent_ns = Some(now_ns);
        Some(sample)
    }
}

/// The bridge's state.
#[derive(Debug)]
pub struct Bridge {
    config: BridgeConfig,
    scanner_from_robot: Isometry3<f64>,
    exit_angle: ExitAngle,
    poses: Slot<PoseEstimate>,
    setpoints: Slot<JointSetpoint>,
    pose_input: SequencedInput,
    setpoint_input: SequencedInput,
    /// What became of the poses.
    pub pose_counts: SampleCounts,
    /// What became of the setpoints.
    pub setpoint_counts: SampleCounts,
    last_usable_ns: Option<u64>,
    stale: bool,
    last_static_ns: Option<u64>,
    target: Option<(u32, [f64; 3])>,
    status: Option<Message>,
}

impl Bridge {
    /// A bridge for the calibrated robot.
    pub fn new(
        config: BridgeConfig,
        scanner_from_robot: Isometry3<f64>,
        exit_angle: ExitAngle,
    ) -> Self {
        Self {
            config,
            scanner_from_robot,
            exit_angle,
            poses: Slot::new(),
            setpoints: Slot::new(),
            pose_input: SequencedInput::default(),
            setpoint_input: SequencedInput::default(),
            pose_counts: SampleCounts::default(),
            setpoint_counts: SampleCounts::default(),
            last_usable_ns: None,
            stale: false,
            last_static_ns: None,
            target: None,
            status: None,
        }
    }

    fn stamp(&self, monotonic_ns: u64) -> Timestamp {
        Timestamp::from_ns(monotonic_ns.saturating_add_signed(self.config.wall_minus_monotonic_ns))
    }

    fn message(
        &self,
        device: &str,
        at_ns: u64,
        content: Content,
        source_seq: Option<u64>,
    ) -> Message {
        let mut m = Message::new(device, self.stamp(at_ns), content);
        if let Content::Transform { .. } = m.content {
            m.metadata.push(("TransformStatus".into(), "OK".into()));
        }
        if let Some(seq) = source_seq {
            m.metadata.push((SOURCE_SEQ_KEY.into(), seq.to_string()));
        }
        m
    }

    fn status_message(&mut self, at_ns: u64, code: u16, name: &str, text: String) -> Outgoing {
        let m = self.message(
            device::STATUS,
            at_ns,
            Content::Status {
                code,
                subcode: 0,
                error_name: name.to_string(),
                message: text,
            },
            None,
        );
        self.status = Some(m.clone());
        Outgoing {
            message: m,
            origin: Origin::State,
        }
    }

    /// Poses drained from the service since the last call (oldest first).
    pub fn on_poses(
        &mut self,
        drained: &[PoseEstimate],
        arrival: Arrival,
        now_ns: u64,
        out: &mut Vec<Outgoing>,
    ) {
        let Some(latest) = self.pose_input.freshest(drained, &mut self.pose_counts) else {
            return;
        };
        if latest.status() != Some(PoseStatus::Ok) {
            self.pose_counts.count_pose(latest.status());
            return;
        }
        self.last_usable_ns = Some(now_ns);
        if self.stale {
            self.stale = false;
            out.push(self.status_message(
                now_ns,
                status_code::OK,
                "TrackingOK",
                "tracking is back".into(),
            ));
        }
        if self.poses.offer(latest, now_ns) {
            self.pose_counts.superseded += 1;
        }
        if arrival == Arrival::Fresh {
            self.flush_pose(now_ns, 0, out);
        }
    }

    /// Setpoints drained from the service since the last call (oldest first).
    pub fn on_setpoints(
        &mut self,
        drained: &[JointSetpoint],
        arrival: Arrival,
        now_ns: u64,
        out: &mut Vec<Outgoing>,
    ) {
        let Some(latest) = self
            .setpoint_input
            .freshest(drained, &mut self.setpoint_counts)
        else {
            return;
        };
        let target = (latest.target_id, latest.target_scanner_mm);
        if self.target != Some(target) {
            self.target = Some(target);
            out.push(self.target_message(now_ns));
        }
        if self.setpoints.offer(latest, now_ns) {
            self.setpoint_counts.superseded += 1;
        }
        if arrival == Arrival::Fresh {
            self.flush_setpoint(now_ns, 0, out);
        }
    }

    /// The poses come from a new publisher (registration restarted): their
    /// sequence starts again.
    pub fn new_pose_stream(&mut self) {
        self.pose_input.restart();
    }

    /// The setpoints come from a new publisher (the controller restarted).
    pub fn new_setpoint_stream(&mut self) {
        self.setpoint_input.restart();
    }

    /// Until when no transform could be sent (both slots closed), so the
    /// shell may sleep instead of waking on every sample; `None` when a slot
    /// is open or there is no rate limit. A slot never used is not waited for.
    pub fn quiet_until_ns(&self) -> Option<u64> {
        let interval = self.config.min_interval_ns;
        if interval == 0 {
            return None;
        }
        [self.poses.last_sent_ns, self.setpoints.last_sent_ns]
            .into_iter()
            .flatten()
            .map(|t| t + interval)
            .min()
    }

    /// A target ended.
    pub fn on_target_event(&mut self, event: &TargetEvent, now_ns: u64, out: &mut Vec<Outgoing>) {
        let id = event.target_id;
        let o = match event.outcome() {
            Some(TargetOutcome::Refused) => self.status_message(
                now_ns,
                status_code::ILLEGAL_INSTRUCTION,
                "TargetRefused",
                format!("target {id} refused: {}", event.reason()),
            ),
            Some(TargetOutcome::Converged) => self.status_message(
                now_ns,
                status_code::OK,
                "OnTarget",
                format!("target {id} converged{}", noted(event)),
            ),
            Some(TargetOutcome::NotConverged) => self.status_message(
                now_ns,
                status_code::TIME_OUT,
                "NotConverged",
                format!("target {id} ended without converging{}", noted(event)),
            ),
            None => self.status_message(
                now_ns,
                status_code::UNKNOWN_ERROR,
                "UnknownOutcome",
                format!("target {id}: outcome code {}", event.outcome),
            ),
        };
        out.push(o);
    }

    /// The drives' state changed (or a START_UP was answered): the viewers'
    /// STATUS says so, `HardwareFault` (18) naming the joint and kind,
    /// `DrivesNotReady` (13) or `DrivesReady` (1).
    pub fn on_drive_event(&mut self, event: &DriveEvent, now_ns: u64, out: &mut Vec<Outgoing>) {
        let (code, name) = match event.state() {
            Some(DriveState::Fault) => (status_code::HARDWARE_FAULT, "HardwareFault"),
            Some(DriveState::NotReady) => (status_code::DEVICE_NOT_READY, "DrivesNotReady"),
            Some(DriveState::Ready) => (status_code::OK, "DrivesReady"),
            Some(DriveState::Stale) => (status_code::TIME_OUT, "StaleDrives"),
            None => (status_code::UNKNOWN_ERROR, "UnknownDriveState"),
        };
        out.push(self.status_message(now_ns, code, name, event.text()));
    }

    /// Time passed: pending transforms whose slot has come, stale tracking,
    /// the static transforms.
    pub fn on_tick(&mut self, now_ns: u64, out: &mut Vec<Outgoing>) {
        self.flush_pose(now_ns, LINGER_NS, out);
        self.flush_setpoint(now_ns, LINGER_NS, out);
        let stale = self
            .last_usable_ns
            .is_some_and(|t| now_ns.saturating_sub(t) > self.config.stale_after_ns);
        if stale && !self.stale {
            self.stale = true;
            let ms = self.config.stale_after_ns as f64 / 1e6;
            out.push(self.status_message(
                now_ns,
                status_code::TIME_OUT,
                "StaleTracking",
                format!("no usable pose for {ms:.0} ms; the controller holds"),
            ));
        }
        if self
            .last_static_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= self.config.static_every_ns)
        {
            self.last_static_ns = Some(now_ns);
            out.push(self.robot_message(now_ns));
            if self.target.is_some() {
                out.push(self.target_message(now_ns));
            }
        }
    }

    /// What a client that has just connected needs: the static transforms,
    /// the target and the last status.
    pub fn greeting(&self, now_ns: u64) -> Vec<Outgoing> {
        let mut out = vec![self.robot_message(now_ns)];
        if self.target.is_some() {
            out.push(self.target_message(now_ns));
        }
        if let Some(s) = &self.status {
            out.push(Outgoing {
                message: s.clone(),
                origin: Origin::State,
            });
        }
        out
    }

    /// Ends the run: counts what still waited for its slot as superseded.
    pub fn finish(&mut self) {
        if self.poses.pending.take().is_some() {
            self.pose_counts.superseded += 1;
        }
        if self.setpoints.pending.take().is_some() {
            self.setpoint_counts.superseded += 1;
        }
    }

    fn flush_pose(&mut self, now_ns: u64, min_wait_ns: u64, out: &mut Vec<Outgoing>) {
        let interval = self.config.min_interval_ns;
        if let Some(p) = self.poses.take_if_due(now_ns, interval, min_wait_ns) {
            self.pose_counts.processed += 1;
            let content = transform(&p.scanner_from_marker());
            out.push(Outgoing {
                message: self.message(device::MARKER, p.acquired_ns, content, Some(p.source_seq)),
                origin: Origin::Pose {
                    registered_ns: p.registered_ns,
                },
            });
        }
    }

    fn flush_setpoint(&mut self, now_ns: u64, min_wait_ns: u64, out: &mut Vec<Outgoing>) {
        let interval = self.config.min_interval_ns;
        if let Some(sp) = self.setpoints.take_if_due(now_ns, interval, min_wait_ns) {
            self.setpoint_counts.processed += 1;
            let q = Joints::from(sp.predicted_joints);
            let scanner_from_needle = self.scanner_from_robot * needle_frame(&q, self.exit_angle);
            let content = transform(&scanner_from_needle);
            let at = if sp.acquired_ns != 0 {
                sp.acquired_ns
            } else {
                sp.commanded_ns
            };
            let seq = (sp.source_seq != 0).then_some(sp.source_seq);
            out.push(Outgoing {
                message: self.message(device::NEEDLE, at, content, seq),
                origin: Origin::Setpoint {
                    commanded_ns: sp.commanded_ns,
                },
            });
        }
    }

    fn robot_message(&self, now_ns: u64) -> Outgoing {
        Outgoing {
            message: self.message(
                device::ROBOT,
                now_ns,
                transform(&self.scanner_from_robot),
                None,
            ),
            origin: Origin::State,
        }
    }

    fn target_message(&self, now_ns: u64) -> Outgoing {
        let (_, p) = self.target.unwrap_or_default();
        let content = Content::Transform {
            matrix: [
                [1.0, 0.0, 0.0, p[0] as f32],
                [0.0, 1.0, 0.0, p[1] as f32],
                [0.0, 0.0, 1.0, p[2] as f32],
            ],
        };
        Outgoing {
            message: self.message(device::TARGET, now_ns, content, None),
            origin: Origin::State,
        }
    }
}

/// `m` as sent in header `version`: version 1 has no metadata (and no
/// message id), so a client of a version-1 library reads everything.
pub fn in_version(m: &Message, version: u16) -> std::borrow::Cow<'_, Message> {
    if m.version == version {
        return std::borrow::Cow::Borrowed(m);
    }
    let mut m = m.clone();
    m.version = version;
    if version < 2 {
        m.metadata.clear();
        m.message_id = 0;
    }
    std::borrow::Cow::Owned(m)
}

/// An isometry as TRANSFORM content (float32, as the protocol has it).
pub use workflow::transform_content as transform;

/// What the controller noted of how a target ended (a needle strategy's
/// judging of an insertion), as the tail of a STATUS text.
fn noted(event: &TargetEvent) -> String {
    match event.reason() {
        r if r.is_empty() => String::new(),
        r => format!(": {r}"),
    }
}

#[cfg(test)]
mod tests;
