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
//! `encoder_stale_ms`. Either holds the robot: `holding` setpoints brake it
//! to rest ([`drives`]), no new motion, until the stream is back. A drive
//! fault ([`crate::faults`]) holds it the same way and is latched until a
//! START_UP the drives answer. A target gives up after `target_timeout_s`.
//! No command leaves the workspace except on the way into it from where the
//! robot started, and never by a jump.

use nalgebra::Point3;
use robot_model::{FaultsConfig, Joints, MAX_ENCODER_RATE_HZ, Robot, ServoConfig, Transmission};
use shared_types::staleness::Staleness;
use shared_types::stats::RefusalWatch;
use shared_types::wire::{JointSetpoint, PoseEstimate, SetpointStatus};

use crate::encoders::EncoderHistory;
use crate::fused::{Leg, slew};
use crate::tracking::{Measured, TrackingLaw};
use drive_host::faults::{Detected, FaultBounds, FaultMonitor};

mod approach;
mod biases;
mod drives;
mod holds;
mod inputs;
mod navigation;
mod self_test;
mod targets;

use approach::Approach;
use biases::Biases;
use drives::Brake;
pub use drives::DriveNews;
use holds::Holds;
pub use shared_types::figures::{HoldReason, HoldSpell, Law, TargetResult};
use targets::Targets;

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

/// Whether the robot's drives report readings, as the one who starts the
/// controller knows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Encoders {
    /// Told by the stream: a joint-state stream with no publisher before
    /// any reading is a robot without encoders (a replay by hand).
    #[default]
    Auto,
    /// The robot has drives that read (the launcher's, for the simulated
    /// plant with encoders and for a ros2_control robot): their readings
    /// are waited for (START_UP's self-test, the fused law) even before
    /// their publisher appears. A robot starting up must not be taken for
    /// one without encoders, and its START_UP answered untested, because
    /// its driver was slower to start than the navigation.
    Expected,
}

/// How the controller closes the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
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
    /// Readings the drive host put through them
    /// ([`JointState::TRANSMITTED`](shared_types::wire::JointState)) leave
    /// only their errors to predict ([`Transmission::residual`]).
    pub transmissions: [Option<Transmission>; 3],
    /// The drive-fault bounds.
    pub faults: FaultsConfig,
    /// Whether the drives report readings.
    pub encoders: Encoders,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            mode: ServoMode::Fused,
            tracking_delay_ns: 0,
            transmissions: [None; 3],
            faults: FaultsConfig::default(),
            encoders: Encoders::Auto,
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
            joints: self.joints.to_array(),
            target_scanner_mm: self.target.scanner_mm.coords.into(),
            predicted_joints: self.predicted.to_array(),
            predicted_tip_error_mm: self.predicted_tip_error_mm,
            target_id: self.target.id,
            status: self.status as u32,
        }
    }
}

/// With no encoder reading at all for this long after the first pose, a
/// fused target runs on tracking alone.
const NO_ENCODERS_AFTER_NS: u64 = 1_000_000_000;

/// The controller's state, by job: the targets ([`targets`]), the one in
/// hand and its approach ([`approach`]), the joint biases ([`biases`]), the
/// holds ([`holds`]), and what the inputs last said ([`inputs`]); the
/// navigation's commands act on them ([`navigation`]).
pub struct Controller {
    robot: Robot,
    config: ServoConfig,
    options: Options,
    targets: Targets,
    active: Option<Approach>,
    /// The command in force (for the motor laws, the motors').
    command: Option<Joints>,
    history: EncoderHistory,
    tracking: TrackingLaw,
    biases: Biases,
    staleness: Staleness,
    /// The usable pose taken since the last step, if any.
    pending: Option<TrackedPose>,
    last_acquired_ns: Option<u64>,
    last_step_ns: Option<u64>,
    last_sent: Option<(Joints, SetpointStatus)>,
    first_pose_ns: Option<u64>,
    holds: Holds,
    refusals: RefusalWatch,
    poses_seen: u64,
    /// The drives are off (emergency): no setpoint until they are on again.
    drives_off: bool,
    /// What the readings say of the drives (read, flagged, repeating), for
    /// START_UP's answer and its self-test; the fault rules judge them at
    /// the drive host, whose marks `on_joint_state_wire` latches.
    monitor: FaultMonitor,
    /// When the drive host found the last fault its readings' marks named
    /// (ns): a mark seen before, still on readings in flight after the
    /// START_UP that cleared it, is old news.
    mark_taken_ns: Option<u64>,
    /// The last reading was in joint space, through the drive host's
    /// transmissions: the bias left is their errors alone.
    readings_transmitted: bool,
    /// The fault latched until a START_UP the drives answer.
    fault: Option<Detected>,
    faults_seen: Vec<Detected>,
    drive_news: Vec<drives::DriveNews>,
    /// The ramp to rest under way, if any.
    brake: Option<Brake>,
    /// The motor command's speed over the last step (mm/s, rad/s, mm/s).
    command_speed: [f64; 3],
    /// No joint-state publisher exists (the shell says so, where its
    /// transport can tell): there are no encoders to wait for.
    no_encoder_publisher: bool,
    /// A START_UP (its seq, when it came) waiting for the drives' first
    /// reading.
    start_up_pending: Option<(u64, u64)>,
    /// Targets that move the insertion only ([`Controller::insert_only`]).
    insert_only: std::collections::BTreeSet<u32>,
    /// START_UP's self-test under way, if any.
    self_test: Option<self_test::SelfTest>,
    /// The seq of the last setpoint sent that was no brake: a hold short
    /// the readings tell of a brake before it is over.
    last_unbraked_seq: Option<u64>,
    /// Times the drive host held the drives short of a hold, taken for
    /// the command.
    held_short: u64,
}

const NS_PER_S: f64 = 1e9;

impl Controller {
    /// The robot: its kinematics and workspace.
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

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
            targets: Targets::new(targets),
            active: None,
            command: None,
            history: EncoderHistory::new(
                config.encoder_history_s,
                MAX_ENCODER_RATE_HZ,
                encoder_reach_ns,
            ),
            tracking: TrackingLaw::new(config.tracking),
            biases: Biases::default(),
            staleness: Staleness::new(
                (config.stale_timeout_ms * 1e6) as u64,
                (config.stale_margin_ms * 1e6) as u64,
            ),
            pending: None,
            last_acquired_ns: None,
            last_step_ns: None,
            last_sent: None,
            first_pose_ns: None,
            holds: Holds::default(),
            refusals: RefusalWatch::default(),
            poses_seen: 0,
            drives_off: false,
            monitor: FaultMonitor::new(FaultBounds::new(&options.faults, &config)),
            mark_taken_ns: None,
            readings_transmitted: false,
            fault: None,
            faults_seen: Vec::new(),
            drive_news: Vec::new(),
            brake: None,
            command_speed: [0.0; 3],
            no_encoder_publisher: false,
            start_up_pending: None,
            insert_only: std::collections::BTreeSet::new(),
            self_test: None,
            last_unbraked_seq: None,
            held_short: 0,
        }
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
        self.biases.values()
    }

    /// Whether a joint-state publisher exists, as the shell sees it: with
    /// none (and no reading ever), a fused target runs on tracking at once
    /// instead of waiting a second for encoders, and a START_UP is answered
    /// without a reading to wait for; unless the drives are
    /// [`Encoders::Expected`], when no publisher only means not yet.
    pub fn encoder_publisher_exists(&mut self, exists: bool) {
        self.no_encoder_publisher = !exists && self.options.encoders == Encoders::Auto;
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
        let dt_ns = self.step_time(now_ns);
        if let Some(hold) = self.answer_start_up_when_read(now_ns) {
            return Some(hold);
        }
        if let Some(test) = self.self_test_step(now_ns) {
            return test;
        }
        if self.drives_off {
            // Nothing moves with the drives off, whatever is queued.
            return None;
        }
        if self.fault.is_some() {
            // Latched: the ramp to rest, then nothing until START_UP.
            return self.brake_step(dt_ns);
        }
        self.give_up_past_the_timeout(now_ns);
        if self.active.is_none() {
            self.start_next(now_ns, pose.as_ref());
        }
        let Some(law) = self.active.as_ref().map(|a| a.law) else {
            return self.brake_step(dt_ns);
        };
        if let Some(reason) = self.stale_reason(law, now_ns) {
            let hold = self
                .begin_hold(reason, now_ns)
                .or_else(|| self.brake_step(dt_ns));
            self.tell_stale_drives(now_ns);
            return hold;
        }
        self.end_hold(now_ns);
        self.brake = None;
        match law {
            Law::Tracking => self.step_tracking(pose.as_ref(), now_ns),
            Law::Fused | Law::Encoders => self.step_motors(pose.is_some(), dt_ns, now_ns),
        }
    }

    /// Marks a step at `now_ns`; the time since the last one (ns), at most
    /// [`MAX_STEP_NS`].
    fn step_time(&mut self, now_ns: u64) -> u64 {
        let dt_ns = self
            .last_step_ns
            .map_or(0, |t| now_ns.saturating_sub(t))
            .min(MAX_STEP_NS);
        self.last_step_ns = Some(now_ns);
        dt_ns
    }

    /// Ends the target in hand once it has run for `target_timeout_s`.
    fn give_up_past_the_timeout(&mut self, now_ns: u64) {
        if let Some(a) = &self.active {
            let elapsed_s = now_ns.saturating_sub(a.started_ns) as f64 / NS_PER_S;
            if elapsed_s >= self.config.target_timeout_s {
                self.finish_active();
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
        let mut next =
            robot
                .workspace()
                .clamp(&self.tracking.step(&goal, &previous, &pose.measured, now_ns));
        if self.insert_only.contains(&active.spec.id) {
            next.translation_mm = previous.translation_mm;
            next.rotation_rad = previous.rotation_rad;
        }
        self.tracking.sent(&goal, &next, now_ns);
        self.command = Some(next);
        let seen = self.tracking.seen(&next);
        let error_mm = (robot.tip(&seen) - active.spec.robot_mm).norm();
        let within = error_mm <= self.config.on_target_mm;
        let command = active.book(next, seen, error_mm, within, now_ns);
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
        let previous = self.command.map_or(encoders, |c| c.to_array());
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
        let held = self.insert_only.contains(&active.spec.id);
        let allowed: [f64; 3] = std::array::from_fn(|j| {
            if held && j < 2 {
                return active.start_motor[j];
            }
            let lo = (ranges[j].lo() - bias[j]).min(active.start_motor[j]);
            let hi = (ranges[j].hi() - bias[j]).max(active.start_motor[j]);
            goal[j].clamp(lo, hi)
        });
        let next = slew(previous, allowed, max_speed, max_decel, dt_s);
        if dt_s > 0.0 {
            self.command_speed = std::array::from_fn(|j| (next[j] - previous[j]) / dt_s);
        }
        self.biases.record_moves(previous, next);
        let reached = (0..3).all(|j| (next[j] - allowed[j]).abs() <= 1e-9);
        match (reached, active.arrived_ns) {
            (true, None) => active.arrived_ns = Some(now_ns),
            (false, Some(_)) if active.leg != Leg::Last => active.arrived_ns = None,
            _ => {}
        }
        let seen = Joints::from(std::array::from_fn(|j| encoders[j] + bias[j]));
        let error_mm = (robot.tip(&seen) - active.spec.robot_mm).norm();
        let settled = active.leg == Leg::Last && active.arrived_ns.is_some();
        let confirmed = active.law == Law::Encoders || active.confirmed;
        let within = error_mm <= cfg.on_target_mm && settled && confirmed;
        let next = Joints::from(next);
        self.command = Some(next);
        let command = active.book(next, seen, error_mm, within, now_ns);
        let send = pose_taken || self.last_sent != Some((command.joints, command.status));
        if send {
            self.last_sent = Some((command.joints, command.status));
        }
        self.close_step(send);
        send.then_some(command)
    }

    /// The biases in force (0 for a joint not yet measured, and for every
    /// joint under the encoder law).
    fn bias_now(&self) -> [f64; 3] {
        self.biases
            .in_force(self.active.as_ref().map_or(Law::Fused, |a| a.law))
    }

    /// Counts the step's setpoint if it was `sent`, and ends the target once
    /// it has dwelt within tolerance.
    fn close_step(&mut self, sent: bool) {
        let Some(active) = self.active.as_mut() else {
            return;
        };
        active.sent += u64::from(sent);
        if active.dwelt(self.last_step_ns.unwrap_or(0), self.config.dwell_s) {
            self.finish_active();
        }
    }

    /// Whether `a` stayed within tolerance for the dwell up to the last step.
    fn dwelt(&self, a: &Approach) -> bool {
        a.dwelt(self.last_step_ns.unwrap_or(0), self.config.dwell_s)
    }

    /// The law the next target runs under, or `None` to wait: the fused law
    /// waits for the encoders and a first bias (where the robot is, before
    /// it moves); with no encoder a second after the first pose, or no
    /// joint-state publisher at all (a replay without encoders), tracking.
    fn next_law(&self, now_ns: u64) -> Option<Law> {
        let encoders = self.history.newest().is_some();
        let [translation, rotation, _] = self.biases.values();
        let measured = translation.is_some() && rotation.is_some();
        // The history, once it has a reading, always keeps one.
        let no_encoders = !encoders
            && self.first_pose_ns.is_some_and(|t| {
                self.no_encoder_publisher || now_ns.saturating_sub(t) >= NO_ENCODERS_AFTER_NS
            });
        match self.options.mode {
            ServoMode::Tracking => self.first_pose_ns.map(|_| Law::Tracking),
            ServoMode::EncodersOnly => encoders.then_some(Law::Encoders),
            ServoMode::Fused if encoders && measured => Some(Law::Fused),
            ServoMode::Fused if no_encoders => Some(Law::Tracking),
            ServoMode::Fused => None,
        }
    }
}

/// The longest time one step of the inner loop moves for (ns): after a gap
/// in the wake-ups (the first step of a motion, after the robot stood) the
/// command does not leap. At 200 mm/s a 20 ms gap let it leap 4 mm ahead of
/// its motor, which then trailed by 4 mm for the whole motion: a stall to
/// the fault checks, and an encoder jump of 5 mm hidden in the gap.
const MAX_STEP_NS: u64 = 5_000_000;

#[cfg(test)]
mod stop_tests;

#[cfg(test)]
mod approach_tests;
