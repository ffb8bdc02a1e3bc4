//! The controller's servo and target sequence (design §5).
//!
//! Pure: every call gets the time (`now_ns`) from the caller. The process
//! feeds it joint states ([`Controller::on_joint_state`]) and poses
//! ([`Controller::on_pose`]) as they come, and asks it once per wake-up for
//! the setpoint to send ([`Controller::step`]). Three laws:
//!
//! - **Fused** (the default): an inner loop on the encoders, stepped at every
//!   wake-up and limited in speed (mm/s, °/s), drives the motors toward
//!   `q* − bias`; each pose corrects the bias, matched against the encoders
//!   *of its acquisition time* (see [`crate::fused`]). A target converges
//!   when the joints the encoders and the bias predict put the tip within
//!   tolerance for the dwell, and a pose acquired after the last leg ended
//!   has confirmed it. With the drives' calibrated transmissions
//!   ([`Options::transmissions`]) the first leg aims at the bias they
//!   predict at the target, and stops nearer.
//! - **Encoders only** (`--open-loop`): the same inner loop with no bias: what
//!   the robot does without tracking, so a report shows what tracking buys.
//! - **Tracking** (`--servo tracking`, and the fused servo's fallback for a
//!   target when no encoder has ever reported): the per-pose servo of before
//!   ([`crate::tracking`]).
//!
//! Tracking is stale once no usable pose has arrived for its own learned
//! period plus a margin ([`Staleness`]); the encoders once none has for
//! `encoder_stale_ms`. Either holds the robot where it is: one `holding`
//! setpoint, no new motion, until the stream is back. A target gives up
//! after `target_timeout_s`. No command leaves the workspace except on the
//! way into it from where the robot started, and never by a jump.

use std::collections::VecDeque;

use nalgebra::Point3;
use robot_model::{
    BiasChange, Joints, MAX_ENCODER_RATE_HZ, MotorPlace, Refusal, Robot, ServoConfig, Transmission,
};
use shared_types::staleness::Staleness;
use shared_types::stats::RefusalWatch;
use shared_types::wire::{
    JointSetpoint, PoseEstimate, PoseStatus, SetpointStatus, TargetEvent, TargetOutcome,
};

use crate::encoders::{EncoderHistory, EncoderReading, ReadingRefused, Unmatched};
use crate::fused::{
    BiasFilter, JointBias, Leg, Maturity, least_stand_off, new_place_travel, slew, stand_off,
    still_tolerance,
};
use crate::tracking::{Measured, TrackingLaw};

/// A target, in both frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetSpec {
    /// The target's id.
    pub id: u32,
    /// The target in robot coordinates (mm).
    pub robot_mm: Point3<f64>,
    /// The target in scanner coordinates (mm).
    pub scanner_mm: Point3<f64>,
}

/// How the controller closes the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ServoMode {
    /// Encoders inside, tracking outside (tracking alone for a target when no
    /// encoder has reported).
    Fused,
    /// Tracking alone, per pose: the servo before encoders, for comparison.
    Tracking,
    /// Encoders alone, no tracking correction (open loop).
    EncodersOnly,
}

impl ServoMode {
    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            ServoMode::Fused => "fused",
            ServoMode::Tracking => "tracking",
            ServoMode::EncodersOnly => "encoders-only",
        }
    }
}

/// The law one target runs under.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    /// Encoders corrected by tracking.
    Fused,
    /// Tracking alone.
    Tracking,
    /// Encoders alone.
    Encoders,
}

/// How a controller is set up beyond its configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// The servo.
    pub mode: ServoMode,
    /// How much earlier than its stamp a pose was acquired (ns): 0 for a
    /// tracker that stamps acquisition; its measured delay (temporal
    /// calibration) for one that stamps arrival.
    pub tracking_delay_ns: u64,
    /// Each drive's calibrated transmission, by joint (temporal
    /// calibration), where known: it predicts the bias at a target before
    /// a pose has measured it there, so the first approach stops closer.
    pub transmissions: [Option<Transmission>; 3],
}

impl Default for Options {
    fn default() -> Self {
        Self {
            mode: ServoMode::Fused,
            tracking_delay_ns: 0,
            transmissions: [None; 3],
        }
    }
}

/// What a usable pose says of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedPose {
    /// The pose's stamp (its marker sample's `acquired_ns`).
    pub stamp_ns: u64,
    /// The joints it measured.
    pub measured: Measured,
}

impl TrackedPose {
    /// What a pose estimate on the wire says (its status aside).
    pub fn from_wire(p: &shared_types::wire::PoseEstimate) -> Self {
        Self {
            stamp_ns: p.acquired_ns,
            measured: Measured {
                translation_mm: p.measured_translation_mm,
                rotation_rad: p.measured_rotation_rad,
                insertion_mm: (p.has_insertion != 0).then_some(p.measured_insertion_mm),
            },
        }
    }
}

/// Why a usable pose was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PoseRefused {
    /// Acquired before the oldest encoder reading held: it cannot be matched.
    #[error("older than the encoder history it must be matched against")]
    TooOld,
    /// Stamped later than the clock when it arrived.
    #[error("stamped after it arrived: the tracker's clock runs ahead")]
    StampAhead,
}

impl PoseRefused {
    /// The name in counts and reports.
    pub fn name(self) -> &'static str {
        match self {
            PoseRefused::TooOld => "too_old",
            PoseRefused::StampAhead => "stamp_ahead",
        }
    }
}

/// A setpoint to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The joints commanded (for the fused and encoder laws, the motors').
    pub joints: Joints,
    /// Why.
    pub status: SetpointStatus,
    /// The target it serves.
    pub target: TargetSpec,
    /// Distance from the predicted tip to the target (mm).
    pub predicted_tip_error_mm: f64,
    /// The joints that tip is predicted from (the controller's belief).
    pub predicted: Joints,
}

impl Command {
    /// The setpoint on the wire: numbered `seq` on the setpoint stream,
    /// carrying the stamps of the pose that caused it (zero when none did)
    /// and of the newest encoder reading (`encoders_ns`, zero without).
    pub fn to_wire(
        &self,
        seq: u64,
        pose: Option<&PoseEstimate>,
        encoders_ns: u64,
        commanded_ns: u64,
    ) -> JointSetpoint {
        JointSetpoint {
            seq,
            source_seq: pose.map_or(0, |p| p.source_seq),
            acquired_ns: pose.map_or(0, |p| p.acquired_ns),
            registered_ns: pose.map_or(0, |p| p.registered_ns),
            encoders_ns,
            commanded_ns,
            joints: joint_array(&self.joints),
            target_scanner_mm: self.target.scanner_mm.coords.into(),
            predicted_joints: joint_array(&self.predicted),
            predicted_tip_error_mm: self.predicted_tip_error_mm,
            target_id: self.target.id,
            status: self.status as u32,
        }
    }
}

fn joint_array(q: &Joints) -> [f64; 3] {
    [q.translation_mm, q.rotation_rad, q.insertion_mm]
}

fn joints_of(v: [f64; 3]) -> Joints {
    Joints {
        translation_mm: v[0],
        rotation_rad: v[1],
        insertion_mm: v[2],
    }
}

/// How a target ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TargetResult {
    /// The target's id.
    pub id: u32,
    /// Whether the inverse kinematics found joints inside the workspace.
    pub reachable: bool,
    /// Why not, for a refused target.
    pub refused_reason: Option<String>,
    /// The joint to blame, for a refused target.
    pub refused_joint: Option<String>,
    /// The law it ran under (none for a target never started).
    pub law: Option<Law>,
    /// Whether the predicted tip error stayed below tolerance for the dwell
    /// (for the encoder law: by the encoders alone).
    pub converged: bool,
    /// From the target's start until it first came within tolerance, as the
    /// controller saw it, for a converged target (s).
    pub time_to_converge_s: Option<f64>,
    /// The predicted tip error when the target ended (mm).
    pub tracked_error_mm: Option<f64>,
    /// Setpoints sent for this target.
    pub setpoints_sent: u64,
    /// Usable poses taken while it ran.
    pub poses_used: u64,
    /// Times the fused law found a joint beyond its goal and approached
    /// again from its side.
    pub reapproaches: u32,
    /// The target in scanner coordinates (mm).
    pub target_scanner_mm: [f64; 3],
    /// Why a reachable target did not converge, where the controller can
    /// say why (every pose refused and for what; no encoders).
    pub note: Option<String>,
    /// The target's label (as the targets file or the navigation gave it).
    pub label: Option<String>,
}

impl TargetResult {
    /// The result as a target event on the wire, numbered `seq`.
    pub fn to_event(&self, seq: u64, decided_ns: u64) -> TargetEvent {
        let outcome = match (self.reachable, self.converged) {
            (false, _) => TargetOutcome::Refused,
            (true, true) => TargetOutcome::Converged,
            (true, false) => TargetOutcome::NotConverged,
        };
        TargetEvent::new(
            seq,
            decided_ns,
            self.id,
            self.target_scanner_mm,
            outcome,
            self.refused_reason.as_deref().unwrap_or(""),
        )
    }
}

/// Why the controller held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HoldReason {
    /// No usable pose for the tracking's stale time.
    TrackingStale,
    /// No joint state for the encoders' stale time.
    EncodersStale,
}

/// One spell of holding.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct HoldSpell {
    /// Why.
    pub reason: HoldReason,
    /// When it began (ns).
    pub began_ns: u64,
    /// From the last usable pose's acquisition to the hold (ms).
    pub since_last_acquired_ms: Option<f64>,
    /// From the last usable pose's arrival to the hold (ms).
    pub since_last_pose_ms: Option<f64>,
    /// The stale time in force (ms).
    pub stale_after_ms: f64,
    /// How long it held (ms), once it ended.
    pub held_ms: Option<f64>,
}

/// Hold spells kept for the report; later ones are only counted.
const HOLD_SPELLS_KEPT: usize = 64;

/// With no encoder reading at all for this long after the first pose, a
/// fused target runs on tracking alone.
const NO_ENCODERS_AFTER_NS: u64 = 1_000_000_000;

struct Active {
    spec: TargetSpec,
    /// The inverse kinematics: the joints that put the tip on the target.
    goal: Joints,
    law: Law,
    started_ns: u64,
    within_since_ns: Option<u64>,
    first_within_ns: Option<u64>,
    last_error_mm: Option<f64>,
    last_seen: Option<Joints>,
    sent: u64,
    poses_used: u64,
    /// Fused and encoder laws: the approach.
    leg: Leg,
    /// The first leg's goal: short of the goal by the stand-off, with the
    /// bias known when the target started.
    first_goal: [f64; 3],
    /// The last leg's goal: moved only forward (along `direction`), and
    /// only by corrections above `min_correction_*`.
    last_goal: [f64; 3],
    /// A retreat's goal, and which joints retreat.
    retreat_goal: [f64; 3],
    retreating: [bool; 3],
    /// Times the target was approached again.
    retreats: u32,
    /// The side each joint approaches its goal from: +1, −1, or 0 for a
    /// joint that does not move.
    direction: [f64; 3],
    start_motor: [f64; 3],
    /// When the command reached the current leg's goal (ns).
    arrived_ns: Option<u64>,
    /// A pose acquired after the last leg arrived put the tip within tolerance.
    confirmed: bool,
}

/// The controller's state: targets still to do, the one in hand, the command.
pub struct Controller {
    robot: Robot,
    config: ServoConfig,
    options: Options,
    queue: VecDeque<TargetSpec>,
    active: Option<Active>,
    command: Option<Joints>,
    history: EncoderHistory,
    tracking: TrackingLaw,
    bias: [JointBias; 3],
    /// The direction each motor was last commanded to move (+1, −1; 0
    /// before it has moved): the side of its backlash it stands on.
    motor_side: [f64; 3],
    tips_seen: bool,
    staleness: Staleness,
    /// The usable pose taken since the last step, if any.
    pending: Option<TrackedPose>,
    last_acquired_ns: Option<u64>,
    last_step_ns: Option<u64>,
    last_sent: Option<(Joints, SetpointStatus)>,
    first_pose_ns: Option<u64>,
    hold: Option<HoldReason>,
    holds: u64,
    hold_spells: Vec<HoldSpell>,
    results: Vec<TargetResult>,
    refusals: RefusalWatch,
    poses_seen: u64,
    /// Labels of targets, by id.
    labels: std::collections::BTreeMap<u32, String>,
    /// The drives are off (emergency): no setpoint until they are on again.
    drives_off: bool,
}

const NS_PER_S: f64 = 1e9;

impl Controller {
    /// A controller for `robot` that will visit `targets` in order.
    pub fn new(
        robot: Robot,
        config: ServoConfig,
        options: Options,
        targets: impl IntoIterator<Item = TargetSpec>,
    ) -> Self {
        let encoder_reach_ns = (config.encoder_stale_ms * 1e6) as u64;
        Self {
            robot,
            config,
            options,
            queue: targets.into_iter().collect(),
            active: None,
            command: None,
            history: EncoderHistory::new(
                config.encoder_history_s,
                MAX_ENCODER_RATE_HZ,
                encoder_reach_ns,
            ),
            tracking: TrackingLaw::new(config.tracking),
            bias: [JointBias::default(); 3],
            motor_side: [0.0; 3],
            tips_seen: false,
            staleness: Staleness::new(
                (config.stale_timeout_ms * 1e6) as u64,
                (config.stale_margin_ms * 1e6) as u64,
            ),
            pending: None,
            last_acquired_ns: None,
            last_step_ns: None,
            last_sent: None,
            first_pose_ns: None,
            hold: None,
            holds: 0,
            hold_spells: Vec::new(),
            results: Vec::new(),
            refusals: RefusalWatch::default(),
            poses_seen: 0,
            labels: std::collections::BTreeMap::new(),
            drives_off: false,
        }
    }

    /// A joint state arrived at `now_ns`: into the encoder history.
    pub fn on_joint_state(
        &mut self,
        reading: &EncoderReading,
        now_ns: u64,
    ) -> Result<(), ReadingRefused> {
        self.history.push(*reading, now_ns)
    }

    /// The same, for a reading on the wire (every joint must have been read).
    pub fn on_joint_state_wire(
        &mut self,
        state: &shared_types::wire::JointState,
        now_ns: u64,
    ) -> Result<(), ReadingRefused> {
        let (Some(t), Some(r), Some(l)) = (state.joint(0), state.joint(1), state.joint(2)) else {
            return Err(ReadingRefused::Incomplete);
        };
        self.on_joint_state(
            &EncoderReading {
                acquired_ns: state.acquired_ns,
                joints: [t, r, l],
            },
            now_ns,
        )
    }

    /// The joint states now come from a new publisher, having come from
    /// another: a restarted feed or robot driver, whose motors may be
    /// anywhere and whose transmissions have their own slack. What the old
    /// encoders read, the biases measured against them and the approach
    /// planned with them no longer hold. So the history and the biases are
    /// dropped (the tracker's learned noise stays), and the target in hand
    /// goes back to the head of the queue: it starts again from where the
    /// new encoders put the motors, once a still pose has measured the bias
    /// there, as the first target of a run does. Nothing is sent until then.
    /// Returns whether there was anything to drop (not for the first
    /// publisher).
    pub fn encoders_restarted(&mut self) -> bool {
        if self.history.is_empty() {
            return false;
        }
        self.history.clear();
        for b in &mut self.bias {
            b.forget();
        }
        self.motor_side = [0.0; 3];
        if let Some(a) = self.active.take() {
            self.queue.push_front(a.spec);
        }
        self.command = None;
        self.pending = None;
        true
    }

    /// A pose registration refused (as `status`) arrived: no motion comes of
    /// it, but a target that does not converge says why.
    pub fn on_refused(&mut self, status: PoseStatus, now_ns: u64) {
        self.poses_seen += 1;
        self.refusals.refused(status, now_ns);
    }

    /// A usable pose arrived at `now_ns`. With encoders, it corrects the
    /// bias (if the drives were still when it was acquired) and confirms the
    /// target; without, it is the tracking servo's next input.
    pub fn on_pose(&mut self, pose: &TrackedPose, now_ns: u64) -> Result<(), PoseRefused> {
        self.poses_seen += 1;
        if pose.stamp_ns > now_ns {
            return Err(PoseRefused::StampAhead);
        }
        let acquired = pose.stamp_ns.saturating_sub(self.options.tracking_delay_ns);
        let encoders = if self.history.is_empty() {
            None
        } else {
            match self.history.at(acquired) {
                Ok(e) => Some(e),
                Err(Unmatched::TooOld) => return Err(PoseRefused::TooOld),
                // The encoders have stopped: the hold says so; the pose still
                // counts as tracking.
                Err(Unmatched::NoReading) => None,
            }
        };
        self.refusals.usable();
        self.staleness.arrived(now_ns);
        self.first_pose_ns.get_or_insert(now_ns);
        self.last_acquired_ns = Some(acquired);
        self.tips_seen |= pose.measured.insertion_mm.is_some();
        if let Some(a) = &mut self.active {
            a.poses_used += 1;
        }
        if let Some(e) = encoders {
            self.correct(&pose.measured, e, acquired);
        }
        self.pending = Some(TrackedPose {
            stamp_ns: acquired,
            measured: pose.measured,
        });
        Ok(())
    }

    /// Folds a pose into the biases of the joints that were still when it
    /// was acquired, and into the active target's confirmation.
    fn correct(&mut self, m: &Measured, e: [f64; 3], acquired: u64) {
        let cfg = self.config;
        let still = self.history.still(
            acquired,
            (cfg.settle_s * NS_PER_S) as u64,
            still_tolerance(&cfg),
        );
        let measured = [Some(m.translation_mm), Some(m.rotation_rad), m.insertion_mm];
        for j in 0..3 {
            if let (Some(q), true) = (measured[j], still[j]) {
                self.bias[j].update(q, e[j], acquired, &BiasFilter::of(&cfg));
            }
        }
        let robot = self.robot;
        let insertion = m
            .insertion_mm
            .unwrap_or_else(|| e[2] + self.bias[2].value().unwrap_or(0.0));
        if let Some(a) = &mut self.active {
            let confirming = a.law == Law::Fused
                && a.leg == Leg::Last
                && a.arrived_ns.is_some_and(|t| acquired >= t);
            if confirming {
                let seen = Joints {
                    translation_mm: m.translation_mm,
                    rotation_rad: m.rotation_rad,
                    insertion_mm: insertion,
                };
                a.confirmed |= (robot.tip(&seen) - a.spec.robot_mm).norm() <= cfg.on_target_mm;
            }
        }
    }

    /// Appends a target (from the navigation).
    pub fn add_target(&mut self, target: TargetSpec) {
        self.queue.push_back(target);
    }

    /// Names target `id` in the results.
    pub fn label_target(&mut self, id: u32, label: &str) {
        self.labels.insert(id, label.to_string());
    }

    /// Ends the target in hand and drops the queue, each with `note`.
    fn drop_targets(&mut self, note: &str) {
        let first = self.results.len();
        self.finish_active();
        let dropped: Vec<TargetSpec> = self.queue.drain(..).collect();
        for spec in dropped {
            self.results.push(TargetResult {
                label: self.labels.get(&spec.id).cloned(),
                ..refused_or_not_started(&self.robot, &spec, None)
            });
        }
        for r in &mut self.results[first..] {
            if !r.converged && r.reachable {
                r.note = Some(note.to_string());
            }
        }
    }

    /// The navigation replaces whatever was to be done with `target`.
    pub fn replace_targets(&mut self, target: TargetSpec) {
        self.drop_targets("replaced by the navigation");
        self.queue.push_back(target);
    }

    /// Stops at once (STOP, or with `drives_off` EMERGENCY): the target in
    /// hand and the queue are dropped, and the one setpoint returned holds
    /// the motors at their own encoder reading (or the last command). With
    /// the drives off, no setpoint follows until [`Controller::drives_on`].
    pub fn stop(&mut self, drives_off: bool) -> Option<Command> {
        let spec = self.active.as_ref().map(|a| a.spec);
        self.drop_targets(if drives_off {
            "stopped by an emergency"
        } else {
            "stopped by the navigation"
        });
        self.drives_off |= drives_off;
        let status = if drives_off {
            SetpointStatus::DrivesOff
        } else {
            SetpointStatus::Holding
        };
        self.hold_where_the_motors_are(status, spec)
    }

    /// The drives are switched on again: the one setpoint returned holds
    /// where the motors are.
    pub fn drives_on(&mut self) -> Option<Command> {
        if !std::mem::take(&mut self.drives_off) {
            return None;
        }
        self.hold_where_the_motors_are(SetpointStatus::DrivesOn, None)
    }

    /// One setpoint of `status` holding the motors at their encoders'
    /// newest reading (or the last command, without encoders), for `spec`
    /// or, with no target in hand, for the tip where it is.
    fn hold_where_the_motors_are(
        &mut self,
        status: SetpointStatus,
        spec: Option<TargetSpec>,
    ) -> Option<Command> {
        let joints = self
            .history
            .newest()
            .map(|r| joints_of(r.joints))
            .or(self.command)?;
        self.command = Some(joints);
        self.last_sent = Some((joints, status));
        Some(Command {
            joints,
            status,
            target: spec.unwrap_or(TargetSpec {
                id: 0,
                robot_mm: self.robot.tip(&joints),
                scanner_mm: Point3::origin(),
            }),
            predicted_tip_error_mm: f64::NAN,
            predicted: joints,
        })
    }

    /// Whether the drives are off.
    pub fn drives_off(&self) -> bool {
        self.drives_off
    }

    /// Whether every target has been dealt with.
    pub fn done(&self) -> bool {
        self.active.is_none() && self.queue.is_empty()
    }

    /// How each finished target ended, in order.
    pub fn results(&self) -> &[TargetResult] {
        &self.results
    }

    /// Times the controller held.
    pub fn holds(&self) -> u64 {
        self.holds
    }

    /// The first spells of holding, in order.
    pub fn hold_spells(&self) -> &[HoldSpell] {
        &self.hold_spells
    }

    /// Why the controller is holding, if it is.
    pub fn holding(&self) -> Option<HoldReason> {
        self.hold
    }

    /// The tracking's stale time in force (ns): its learned period plus a
    /// margin, never below the configured floor.
    pub fn stale_after_ns(&self) -> u64 {
        self.staleness.stale_after_ns()
    }

    /// The tracking's learned period (ns), once two poses have arrived.
    pub fn tracking_period_ns(&self) -> Option<u64> {
        self.staleness.period_ns()
    }

    /// The encoder-to-joint bias of each joint (mm, rad, mm), where a still
    /// pose has measured it.
    pub fn bias(&self) -> [Option<f64>; 3] {
        std::array::from_fn(|j| self.bias[j].value())
    }

    /// The newest encoder reading's stamp (ns).
    pub fn encoders_ns(&self) -> Option<u64> {
        self.history.newest().map(|r| r.acquired_ns)
    }

    /// One wake-up at `now_ns`: the setpoint to send, if any. The fused and
    /// encoder laws send one when the command or its status changes, or a
    /// pose was taken; the tracking law one per pose; a hold, one as it
    /// begins.
    pub fn step(&mut self, now_ns: u64) -> Option<Command> {
        let pose = self.pending.take();
        if self.drives_off {
            // Nothing moves with the drives off, whatever is queued.
            self.last_step_ns = Some(now_ns);
            return None;
        }
        let dt_ns = self
            .last_step_ns
            .map_or(0, |t| now_ns.saturating_sub(t))
            .min(MAX_STEP_NS);
        self.last_step_ns = Some(now_ns);
        if let Some(a) = &self.active {
            let elapsed_s = now_ns.saturating_sub(a.started_ns) as f64 / NS_PER_S;
            if elapsed_s >= self.config.target_timeout_s {
                self.finish_active();
            }
        }
        if self.active.is_none() {
            self.start_next(now_ns, pose.as_ref());
        }
        let law = self.active.as_ref()?.law;
        let stale = self.stale_reason(law, now_ns);
        if let Some(reason) = stale {
            return self.begin_hold(reason, now_ns);
        }
        self.end_hold(now_ns);
        match law {
            Law::Tracking => self.step_tracking(pose.as_ref(), now_ns),
            Law::Fused | Law::Encoders => self.step_motors(pose.is_some(), dt_ns, now_ns),
        }
    }

    /// Why the law cannot run now, if it cannot.
    fn stale_reason(&self, law: Law, now_ns: u64) -> Option<HoldReason> {
        let encoders_stale = || {
            self.history.newest().is_none_or(|r| {
                now_ns.saturating_sub(r.acquired_ns) as f64 / 1e6 > self.config.encoder_stale_ms
            })
        };
        match law {
            Law::Encoders if encoders_stale() => Some(HoldReason::EncodersStale),
            Law::Fused if encoders_stale() => Some(HoldReason::EncodersStale),
            Law::Fused | Law::Tracking if self.staleness.is_stale(now_ns) => {
                Some(HoldReason::TrackingStale)
            }
            _ => None,
        }
    }

    fn begin_hold(&mut self, reason: HoldReason, now_ns: u64) -> Option<Command> {
        if self.hold.is_some() {
            return None;
        }
        self.hold = Some(reason);
        self.holds += 1;
        if self.hold_spells.len() < HOLD_SPELLS_KEPT {
            let ms = |t: u64| now_ns.saturating_sub(t) as f64 / 1e6;
            self.hold_spells.push(HoldSpell {
                reason,
                began_ns: now_ns,
                since_last_acquired_ms: self.last_acquired_ns.map(ms),
                since_last_pose_ms: self.staleness.last_arrival_ns().map(ms),
                stale_after_ms: self.staleness.stale_after_ns() as f64 / 1e6,
                held_ms: None,
            });
        }
        let active = self.active.as_ref()?;
        // With the encoders still reading, the motors stop where they are
        // (commanded to their own reading); otherwise at the last command.
        let joints = match (active.law, reason, self.history.newest()) {
            (Law::Fused | Law::Encoders, HoldReason::TrackingStale, Some(r)) => joints_of(r.joints),
            _ => self.command?,
        };
        self.command = Some(joints);
        let command = Command {
            joints,
            status: SetpointStatus::Holding,
            target: active.spec,
            predicted_tip_error_mm: active.last_error_mm.unwrap_or(f64::NAN),
            predicted: active.last_seen.unwrap_or(joints),
        };
        self.last_sent = Some((joints, SetpointStatus::Holding));
        Some(command)
    }

    fn end_hold(&mut self, now_ns: u64) {
        if self.hold.take().is_some() {
            if let Some(spell) = self.hold_spells.last_mut().filter(|s| s.held_ms.is_none()) {
                spell.held_ms = Some(now_ns.saturating_sub(spell.began_ns) as f64 / 1e6);
            }
        }
    }

    /// The tracking law: one setpoint per pose.
    fn step_tracking(&mut self, pose: Option<&TrackedPose>, now_ns: u64) -> Option<Command> {
        let pose = pose?;
        let robot = self.robot;
        let active = self.active.as_mut()?;
        let goal = active.goal;
        let previous = self.command.unwrap_or(goal);
        let next =
            robot
                .workspace()
                .clamp(&self.tracking.step(&goal, &previous, &pose.measured, now_ns));
        self.tracking.sent(&goal, &next, now_ns);
        self.command = Some(next);
        let seen = self.tracking.seen(&next);
        let error_mm = (robot.tip(&seen) - active.spec.robot_mm).norm();
        let within = error_mm <= self.config.on_target_mm;
        let command = self.book(next, seen, error_mm, within, now_ns);
        self.close_step(true);
        Some(command)
    }

    /// The fused and encoder laws: the inner loop on the encoders.
    fn step_motors(&mut self, pose_taken: bool, dt_ns: u64, now_ns: u64) -> Option<Command> {
        let cfg = self.config;
        let robot = self.robot;
        let encoders = self.history.newest()?.joints;
        let bias = self.bias_now();
        let goal = self.leg_goal(&bias)?;
        let active = self.active.as_mut()?;
        let previous = self.command.map_or(encoders, |c| joint_array(&c));
        let dt_s = dt_ns as f64 / NS_PER_S;
        let per_joint = |mm: f64, deg: f64| [mm, deg.to_radians(), mm];
        let max_speed = per_joint(cfg.max_speed_mm_s, cfg.max_speed_deg_s);
        let max_decel = per_joint(cfg.max_decel_mm_s2, cfg.max_decel_deg_s2);
        // The motors may be commanded only where the joints they move end up
        // inside the workspace, or on the way in from where they started.
        // A goal beyond that (a target on the workspace's edge, its motor
        // position moving with each bias update) is reached at the edge:
        // chased past it, the leg would never arrive.
        let w = robot.workspace();
        let ranges = [w.translation_mm, w.rotation_rad, w.insertion_mm];
        let allowed: [f64; 3] = std::array::from_fn(|j| {
            let lo = (ranges[j].lo() - bias[j]).min(active.start_motor[j]);
            let hi = (ranges[j].hi() - bias[j]).max(active.start_motor[j]);
            goal[j].clamp(lo, hi)
        });
        let next = slew(previous, allowed, max_speed, max_decel, dt_s);
        for j in 0..3 {
            let moved = next[j] - previous[j];
            if moved.abs() > 1e-12 {
                self.motor_side[j] = moved.signum();
            }
        }
        let reached = (0..3).all(|j| (next[j] - allowed[j]).abs() <= 1e-9);
        match (reached, active.arrived_ns) {
            (true, None) => active.arrived_ns = Some(now_ns),
            (false, Some(_)) if active.leg != Leg::Last => active.arrived_ns = None,
            _ => {}
        }
        let seen = joints_of(std::array::from_fn(|j| encoders[j] + bias[j]));
        let error_mm = (robot.tip(&seen) - active.spec.robot_mm).norm();
        let settled = active.leg == Leg::Last && active.arrived_ns.is_some();
        let confirmed = active.law == Law::Encoders || active.confirmed;
        let within = error_mm <= cfg.on_target_mm && settled && confirmed;
        let next = joints_of(next);
        self.command = Some(next);
        let command = self.book(next, seen, error_mm, within, now_ns);
        let send = pose_taken || self.last_sent != Some((command.joints, command.status));
        if send {
            self.last_sent = Some((command.joints, command.status));
        }
        self.close_step(send);
        send.then_some(command)
    }

    /// The goal of the active target's leg (motor positions), moving it on
    /// to the next leg where this one is done: from the first leg to the
    /// last once the bias has been measured at its end; from the last back
    /// to a retreat if a joint turns out beyond its goal; from a retreat to
    /// the first leg again.
    fn leg_goal(&mut self, bias: &[f64; 3]) -> Option<[f64; 3]> {
        let cfg = self.config;
        let period = self.staleness.period_ns();
        let observed = if self.tips_seen { 3 } else { 2 };
        let fresh = |since: u64| {
            let needs = Maturity::of(&cfg, period);
            (0..observed).all(|j| self.bias[j].fresh_since(since, &needs))
        };
        let margin: [f64; 3] = std::array::from_fn(|j| {
            cfg.approach_margin_sigmas * self.bias[j].standard_error().unwrap_or(0.0)
        });
        let least = least_stand_off(&cfg);
        let min_correction = [
            cfg.min_correction_mm,
            cfg.min_correction_deg.to_radians(),
            cfg.min_correction_mm,
        ];
        let command = self.command.map(|c| joint_array(&c));
        let robot = self.robot;
        let active = self.active.as_mut()?;
        let q_star = joint_array(&active.goal);
        if active.law == Law::Encoders {
            return Some(q_star);
        }
        // Where the motors put the joints on the target, by the bias now.
        let on_target: [f64; 3] = std::array::from_fn(|j| q_star[j] - bias[j]);
        let dir = active.direction;
        match active.leg {
            Leg::Retreat if active.arrived_ns.is_some() => {
                active.first_goal = std::array::from_fn(|j| {
                    if active.retreating[j] {
                        on_target[j] - dir[j] * least[j]
                    } else {
                        active.last_goal[j]
                    }
                });
                active.leg = Leg::First;
                active.arrived_ns = None;
            }
            Leg::First if active.arrived_ns.is_some_and(fresh) => {
                // Never back from where the first leg stopped: a drive
                // turned back goes through its backlash, and the bias just
                // measured with it. A first leg that stopped within the
                // margin (a near approach, predicted) waits there instead.
                let stopped = command.unwrap_or(active.first_goal);
                active.last_goal = std::array::from_fn(|j| {
                    let desired = on_target[j] - dir[j] * margin[j];
                    if dir[j] * (desired - stopped[j]) < 0.0 {
                        stopped[j]
                    } else {
                        desired
                    }
                });
                active.leg = Leg::Last;
                active.arrived_ns = None;
                active.confirmed = false;
            }
            Leg::Last => {
                let motor = command.unwrap_or(active.last_goal);
                let beyond: [bool; 3] =
                    std::array::from_fn(|j| dir[j] * (motor[j] - on_target[j]) > min_correction[j]);
                // Only a joint beyond its goal that keeps the tip off the
                // target is turned back: a drive turned back goes through its
                // backlash, and the bias with it.
                let seen = joints_of(std::array::from_fn(|j| motor[j] + bias[j]));
                let off_target =
                    (robot.tip(&seen) - active.spec.robot_mm).norm() > cfg.on_target_mm;
                let measured_since_landing = active.arrived_ns.is_some_and(fresh);
                if off_target && measured_since_landing && beyond.iter().any(|b| *b) {
                    active.retreating = beyond;
                    active.retreat_goal = std::array::from_fn(|j| {
                        if beyond[j] {
                            on_target[j] - dir[j] * 2.0 * least[j]
                        } else {
                            active.last_goal[j]
                        }
                    });
                    active.leg = Leg::Retreat;
                    active.arrived_ns = None;
                    active.confirmed = false;
                    active.retreats += 1;
                } else {
                    for j in 0..3 {
                        let desired = on_target[j] - dir[j] * margin[j];
                        let delta = desired - active.last_goal[j];
                        let forward = dir[j] == 0.0 || delta * dir[j] > 0.0;
                        if forward && delta.abs() > min_correction[j] {
                            active.last_goal[j] = desired;
                        }
                    }
                }
            }
            Leg::Retreat | Leg::First => {}
        }
        Some(match active.leg {
            Leg::Retreat => active.retreat_goal,
            Leg::First => active.first_goal,
            Leg::Last => active.last_goal,
        })
    }

    /// The biases in force (0 for a joint not yet measured, and for every
    /// joint under the encoder law).
    fn bias_now(&self) -> [f64; 3] {
        self.bias_now_of(self.active.as_ref().map_or(Law::Fused, |a| a.law))
    }

    fn bias_now_of(&self, law: Law) -> [f64; 3] {
        std::array::from_fn(|j| {
            if law == Law::Encoders {
                0.0
            } else {
                self.bias[j].value().unwrap_or(0.0)
            }
        })
    }

    /// Books a step of the active target: its error and the dwell; returns
    /// the command. [`Controller::close_step`] then counts it and ends the
    /// target once it has dwelt within tolerance.
    fn book(
        &mut self,
        joints: Joints,
        seen: Joints,
        error_mm: f64,
        within: bool,
        now_ns: u64,
    ) -> Command {
        let active = self.active.as_mut().expect("a step has an active target");
        active.last_error_mm = Some(error_mm);
        active.last_seen = Some(seen);
        if within {
            active.within_since_ns.get_or_insert(now_ns);
            active.first_within_ns.get_or_insert(now_ns);
        } else {
            active.within_since_ns = None;
        }
        let status = match active.law {
            Law::Encoders => SetpointStatus::OpenLoop,
            _ if within => SetpointStatus::OnTarget,
            _ => SetpointStatus::Servo,
        };
        Command {
            joints,
            status,
            target: active.spec,
            predicted_tip_error_mm: error_mm,
            predicted: seen,
        }
    }

    /// Counts the step's setpoint if it was `sent`, and ends the target once
    /// it has dwelt within tolerance.
    fn close_step(&mut self, sent: bool) {
        let Some(active) = self.active.as_mut() else {
            return;
        };
        active.sent += u64::from(sent);
        let dwelt = self.dwelt(self.active.as_ref().expect("checked"));
        if dwelt {
            self.finish_active();
        }
    }

    /// The law the next target runs under, or `None` to wait: the fused law
    /// waits for the encoders and a first bias (where the robot is, before
    /// it moves); with no encoder a second after the first pose, tracking.
    fn next_law(&self, now_ns: u64) -> Option<Law> {
        let encoders = self.history.newest().is_some();
        let measured = self.bias[0].value().is_some() && self.bias[1].value().is_some();
        // The history, once it has a reading, always keeps one.
        let no_encoders = !encoders
            && self
                .first_pose_ns
                .is_some_and(|t| now_ns.saturating_sub(t) >= NO_ENCODERS_AFTER_NS);
        match self.options.mode {
            ServoMode::Tracking => self.first_pose_ns.map(|_| Law::Tracking),
            ServoMode::EncodersOnly => encoders.then_some(Law::Encoders),
            ServoMode::Fused if encoders && measured => Some(Law::Fused),
            ServoMode::Fused if no_encoders => Some(Law::Tracking),
            ServoMode::Fused => None,
        }
    }

    fn start_next(&mut self, now_ns: u64, pose: Option<&TrackedPose>) {
        let Some(law) = self.next_law(now_ns) else {
            return;
        };
        // The tracking law steps on poses, and starts from one.
        if law == Law::Tracking && pose.is_none() {
            return;
        }
        while let Some(spec) = self.queue.pop_front() {
            match self.robot.reach(&spec.robot_mm) {
                Ok(goal) => {
                    let start_motor = match law {
                        Law::Tracking => {
                            if self.command.is_none() {
                                // First target: start from where tracking sees the
                                // robot (insertion from a tip reading if this
                                // sample has one).
                                let m = pose.expect("checked above").measured;
                                self.command = Some(self.robot.workspace().clamp(&Joints {
                                    translation_mm: m.translation_mm,
                                    rotation_rad: m.rotation_rad,
                                    insertion_mm: m.insertion_mm.unwrap_or(goal.insertion_mm),
                                }));
                            }
                            [0.0; 3]
                        }
                        Law::Fused | Law::Encoders => {
                            // From where the motors are.
                            let e = self.history.newest().expect("checked by next_law").joints;
                            self.command = Some(joints_of(e));
                            e
                        }
                    };
                    let bias = if law == Law::Fused {
                        std::array::from_fn(|j| self.bias[j].value().unwrap_or(0.0))
                    } else {
                        [0.0; 3]
                    };
                    let mut last_goal: [f64; 3] =
                        std::array::from_fn(|j| joint_array(&goal)[j] - bias[j]);
                    let mut stand_off = if law == Law::Fused {
                        stand_off(
                            start_motor,
                            last_goal,
                            self.config.approach_fraction,
                            least_stand_off(&self.config),
                        )
                    } else {
                        [0.0; 3]
                    };
                    // A joint that moves far is measured afresh where it
                    // goes; with its transmission known, approached nearer.
                    let travel = new_place_travel(&self.config);
                    for j in 0..3 {
                        if (last_goal[j] - start_motor[j]).abs() <= travel[j] {
                            continue;
                        }
                        let predicted = (law == Law::Fused)
                            .then(|| self.predicted_goal(j, start_motor[j], joint_array(&goal)[j]))
                            .flatten();
                        match predicted {
                            Some(p) => {
                                last_goal[j] = p.motor;
                                stand_off[j] = (p.motor - start_motor[j]).signum()
                                    * self.config.predicted_stand_off_sigmas
                                    * p.bias_sigma;
                                // Only a prediction from a measured place is
                                // worth weighing with the samples: the
                                // transmission's offset alone holds only
                                // for the registration it was measured with.
                                if p.from_measured {
                                    self.bias[j].begin_predicted_place(
                                        now_ns,
                                        p.bias,
                                        p.bias_sigma.powi(2),
                                    );
                                } else {
                                    self.bias[j].begin_place(now_ns);
                                }
                            }
                            None => self.bias[j].begin_place(now_ns),
                        }
                    }
                    let first_goal = std::array::from_fn(|j| last_goal[j] - stand_off[j]);
                    let direction = std::array::from_fn(|j| {
                        let d = last_goal[j] - start_motor[j];
                        if d.abs() > 1e-9 { d.signum() } else { 0.0 }
                    });
                    self.active = Some(Active {
                        spec,
                        goal,
                        law,
                        started_ns: now_ns,
                        within_since_ns: None,
                        first_within_ns: None,
                        last_error_mm: None,
                        last_seen: None,
                        sent: 0,
                        poses_used: 0,
                        leg: if law == Law::Fused {
                            Leg::First
                        } else {
                            Leg::Last
                        },
                        first_goal,
                        last_goal,
                        retreat_goal: last_goal,
                        retreating: [false; 3],
                        retreats: 0,
                        direction,
                        start_motor,
                        arrived_ns: None,
                        confirmed: false,
                    });
                    return;
                }
                Err(refusal) => {
                    let result = TargetResult {
                        label: self.labels.get(&spec.id).cloned(),
                        ..refused(&spec, &refusal)
                    };
                    self.results.push(result);
                }
            }
        }
    }

    /// Where joint `j`'s motor puts the joint on `joint_goal`, by the bias
    /// its transmission predicts there: from the bias measured where the
    /// motor stands (`from_motor`), or, where none is known with its spread
    /// (the robot's first place), from the transmission alone. `None`
    /// without a transmission (or one that has not seen the backlash this
    /// move needs).
    fn predicted_goal(&self, j: usize, from_motor: f64, joint_goal: f64) -> Option<PredictedPlace> {
        let transmission = self.options.transmissions[j]?;
        let from = MotorPlace {
            encoder: from_motor,
            side: self.motor_side[j],
        };
        let here = self.bias[j].value().zip(self.bias[j].standard_error());
        let predict = |motor: f64| {
            let to = MotorPlace {
                encoder: motor,
                side: (motor - from_motor).signum(),
            };
            match here {
                Some((bias, sigma)) => transmission.bias_change(from, to).map(|c| BiasChange {
                    mean: bias + c.mean,
                    variance: sigma.powi(2) + c.variance,
                }),
                None => transmission.bias_at(to),
            }
        };
        // The bias there depends on where "there" is: a few rounds settle
        // it (the scale error is a few per cent).
        let mut motor = joint_goal - here.map_or(0.0, |(b, _)| b);
        let mut bias = predict(motor)?;
        for _ in 0..2 {
            motor = joint_goal - bias.mean;
            bias = predict(motor)?;
        }
        Some(PredictedPlace {
            motor: joint_goal - bias.mean,
            bias: bias.mean,
            bias_sigma: bias.variance.sqrt(),
            from_measured: here.is_some(),
        })
    }

    /// What the controller can say of a target that did not converge.
    fn not_converged_note(&self, law: Option<Law>) -> Option<String> {
        if let Some(spell) = self.refusals.spell() {
            return Some(format!("tracking: {spell}"));
        }
        if self.poses_seen == 0 && law != Some(Law::Encoders) {
            return Some("tracking: no pose arrived".into());
        }
        match (self.options.mode, law) {
            (ServoMode::Fused | ServoMode::EncodersOnly, None) if self.history.is_empty() => {
                Some("encoders: no joint state arrived".into())
            }
            (ServoMode::Fused, Some(Law::Tracking)) => {
                Some("no encoders: ran on tracking alone".into())
            }
            _ => None,
        }
    }

    fn finish_active(&mut self) {
        if let Some(a) = self.active.take() {
            let converged = self.dwelt(&a);
            let note = if converged {
                (a.law == Law::Tracking && self.options.mode == ServoMode::Fused)
                    .then(|| "no encoders: ran on tracking alone".to_string())
            } else {
                self.not_converged_note(Some(a.law))
            };
            self.results.push(TargetResult {
                id: a.spec.id,
                reachable: true,
                refused_reason: None,
                refused_joint: None,
                law: Some(a.law),
                converged,
                time_to_converge_s: a
                    .first_within_ns
                    .filter(|_| converged)
                    .map(|t| (t - a.started_ns) as f64 / NS_PER_S),
                tracked_error_mm: a.last_error_mm,
                setpoints_sent: a.sent,
                poses_used: a.poses_used,
                reapproaches: a.retreats,
                target_scanner_mm: a.spec.scanner_mm.coords.into(),
                note,
                label: self.labels.get(&a.spec.id).cloned(),
            });
        }
    }

    /// Whether `a` stayed within tolerance for the dwell up to its last step.
    fn dwelt(&self, a: &Active) -> bool {
        let last = self.last_step_ns.unwrap_or(0);
        a.within_since_ns
            .is_some_and(|since| (last - since) as f64 / NS_PER_S >= self.config.dwell_s)
    }

    /// Ends the target in hand as not converged (the run is stopping) and
    /// refuses or lists the rest as not started.
    pub fn finish(&mut self) {
        self.finish_active();
        while let Some(spec) = self.queue.pop_front() {
            let note = self.not_converged_note(None);
            self.results.push(TargetResult {
                label: self.labels.get(&spec.id).cloned(),
                ..refused_or_not_started(&self.robot, &spec, note)
            });
        }
    }
}

/// Where a drive's transmission puts a joint's motor for its goal.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PredictedPlace {
    /// The motor position (mm, rad).
    motor: f64,
    /// The bias predicted there.
    bias: f64,
    /// Its standard error.
    bias_sigma: f64,
    /// Predicted from a bias measured where the motor stood (not from the
    /// transmission alone).
    from_measured: bool,
}

/// The longest time one step of the inner loop moves for (ns): after a gap
/// in the wake-ups the command does not leap.
const MAX_STEP_NS: u64 = 20_000_000;

/// A target never started: refused if out of reach, else not converged with `note`.
fn refused_or_not_started(robot: &Robot, spec: &TargetSpec, note: Option<String>) -> TargetResult {
    match robot.reach(&spec.robot_mm) {
        Err(refusal) => refused(spec, &refusal),
        Ok(_) => not_started(spec, note),
    }
}

/// A reachable target that never ran.
fn not_started(spec: &TargetSpec, note: Option<String>) -> TargetResult {
    TargetResult {
        id: spec.id,
        reachable: true,
        refused_reason: None,
        refused_joint: None,
        law: None,
        converged: false,
        time_to_converge_s: None,
        tracked_error_mm: None,
        setpoints_sent: 0,
        poses_used: 0,
        reapproaches: 0,
        target_scanner_mm: spec.scanner_mm.coords.into(),
        note,
        label: None,
    }
}

fn refused(spec: &TargetSpec, refusal: &Refusal) -> TargetResult {
    TargetResult {
        reachable: false,
        refused_reason: Some(refusal.to_string()),
        refused_joint: Some(refusal.joint_name().to_string()),
        ..not_started(spec, None)
    }
}

#[cfg(test)]
#[path = "servo_stop_tests.rs"]
mod stop_tests;

#[cfg(test)]
#[path = "servo_approach_tests.rs"]
mod approach_tests;
