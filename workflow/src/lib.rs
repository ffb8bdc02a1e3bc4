//! The ProstateBRP navigation workflow, robot side, without I/O.
//!
//! The navigation software (3D Slicer's ProstateBRP module, a client) sends
//! phase commands (STRING `CMD_<id>`), the Z-frame registration (TRANSFORM
//! `CLB_<id>`), targets (TRANSFORM `TGT_<id>`) and polls; [`Workflow`] says
//! what to reply, in order, and what the robot must do ([`Action`]), and is
//! told how each motion ended. The shell (the OpenIGTLink bridge) only
//! decodes, encodes and forwards.
//!
//! A process-floor library (design §6, "Layout"): it stands on `igtl` and
//! `robot-model` only, and `igtl-bridge` serves it.
//!
//! Frames. The navigation frame N is the image's (RAS). The Z-frame
//! registration gives `image_from_zframe`; the robot configuration gives the
//! mechanical `robot_from_zframe`; together `image_from_robot =
//! image_from_zframe · robot_from_zframe⁻¹`. The tracked calibration gives
//! `scanner_from_robot`; in MRI image and scanner are one frame, so
//! `image_from_robot · scanner_from_robot⁻¹` should be the identity, and its
//! distance from it is reported. Before a Z-frame registration (and outside a
//! BRP session) the navigation frame is taken to be the scanner's.
//!
//! Motions. A biopsy robot makes two: it *aligns* (translation and rotation
//! to the target's, needle retracted to its least insertion, so the needle
//! stays outside), then *inserts* to the target's depth. The 2013 dialect
//! does both in one motion at MOVE_TO_TARGET. Each is one target for the
//! controller: the align target is the tip at the aligned joints. A motion
//! that would move the needle sideways while it is in (the loop last saw it
//! past its least insertion) is preceded by a *retract* where it is: the
//! controller moves its joints in step, so an alignment straight from an
//! inserted needle would sweep it through the tissue.

mod commands;
mod motion;
pub mod phase;
mod targets;

use igtl::{Content, status_code};
use nalgebra::{Isometry3, Matrix4, Point3};
use robot_model::{Joints, NavigationConfig, Robot, needle_frame};

pub use phase::{Denied, Dialect, Phase, transition};

/// The longest device name the protocol carries (bytes).
const MAX_DEVICE_NAME: usize = igtl::MAX_DEVICE_NAME;

/// Lines of the session log kept for the report; later ones are counted.
const LOG_KEPT: usize = 512;

/// BRPRobot2021's request to draw the needle back (a STRING of that device
/// name, sent by the navigation's Retract Needle button once the robot is
/// at the target).
pub const RETRACT_NEEDLE: &str = "RETRACT_NEEDLE";

/// STATUS subcode of a target out of reach (with the joint and amount in
/// its text).
pub const SUBCODE_OUT_OF_REACH: i64 = 3;

/// The frames the workflow is tied to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frames {
    /// The tracked calibration: the robot base in scanner coordinates.
    pub scanner_from_robot: Isometry3<f64>,
    /// The Z-frame's mechanical place on the robot (robot configuration).
    pub robot_from_zframe: Isometry3<f64>,
}

/// One message to send the client that asked (or controls the session).
#[derive(Debug, Clone, PartialEq)]
pub struct Reply {
    /// The device name (at most 20 bytes).
    pub device: String,
    /// What it carries.
    pub content: Content,
}

/// A target the controller is to take, in the robot frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotTarget {
    /// The id the controller reports it by.
    pub id: u32,
    /// The navigation's label (a query id, a markup's name).
    pub label: String,
    /// The tip's goal (robot frame, mm).
    pub robot_mm: Point3<f64>,
}

/// What the robot must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// End whatever target is in hand and go to this one instead.
    Move(RobotTarget),
    /// End whatever target is in hand and put the needle into this one, the
    /// robot aligned for it: as [`Action::Move`], or by the controller's
    /// needle strategy where it runs one (a needle that bends in tissue).
    Insert(RobotTarget),
    /// End whatever target is in hand and draw the needle back to this
    /// point, the insertion alone (translation and rotation held: the
    /// needle is in).
    Withdraw(RobotTarget),
    /// These targets, in order, after each other (a POINT list).
    Queue(Vec<RobotTarget>),
    /// Hold at once where the robot is; drop the targets in hand.
    Stop,
    /// Hold at once and switch the drives off: no setpoint until [`Action::Enable`].
    Emergency,
    /// START_UP: drives on, a latched drive fault cleared if the drives
    /// answer. The controller's answer comes back through
    /// [`Workflow::on_drives_answer`].
    Enable,
}

/// What one input asks of the shell.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Output {
    /// Messages to send, in order.
    pub replies: Vec<Reply>,
    /// What the robot must do, in order.
    pub actions: Vec<Action>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum MotionKind {
    /// The needle back to its least insertion where it is, before the
    /// sideways motion that follows.
    Retract(Sideways),
    /// Translation and rotation to the target's, needle retracted.
    Align,
    /// Insertion to the target's depth.
    Insert,
    /// Both at once (2013).
    AlignAndInsert,
    /// The needle back to its least insertion where it is, nothing after:
    /// BRPRobot2021's RETRACT_NEEDLE.
    Withdraw,
}

/// A motion that moves the needle sideways, and so waits for a retract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sideways {
    Align,
    AlignAndInsert,
}

impl Sideways {
    fn kind(self) -> MotionKind {
        match self {
            Self::Align => MotionKind::Align,
            Self::AlignAndInsert => MotionKind::AlignAndInsert,
        }
    }
}

impl MotionKind {
    /// Whether the needle's position streams while this motion runs: toward
    /// the target, not while it is only aligned.
    fn streams_position(self) -> bool {
        match self {
            Self::Retract(then) => then.kind().streams_position(),
            Self::Align => false,
            Self::Insert | Self::AlignAndInsert | Self::Withdraw => true,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Motion {
    id: u32,
    kind: MotionKind,
    last_position_ns: Option<u64>,
}

/// The target the navigation last gave and the robot accepted.
#[derive(Debug, Clone, PartialEq)]
struct Accepted {
    label: String,
    robot_mm: Point3<f64>,
    joints: Joints,
}

/// What a session did, for the report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct SessionReport {
    /// The dialect spoken.
    pub dialect: Option<Dialect>,
    /// Messages taken, by kind (`CMD`, `CLB`, `TGT`, `poll`, `POINT`, …).
    pub received: std::collections::BTreeMap<String, u64>,
    /// Phases entered, in order.
    pub phases: Vec<Phase>,
    /// Transitions refused.
    pub denied: u64,
    /// Targets accepted (reachable, calibrated, in the right phase).
    pub targets_accepted: u64,
    /// Targets refused (out of reach, not ready, not finite).
    pub targets_refused: u64,
    /// Motions that ended on target.
    pub motions_converged: u64,
    /// Motions that ended without converging (timed out, stopped, replaced).
    pub motions_not_converged: u64,
    /// What happened, one line each (the first [`LOG_KEPT`]).
    pub log: Vec<String>,
    /// Lines not kept.
    pub log_dropped: u64,
}

impl SessionReport {
    fn note(&mut self, line: String) {
        if self.log.len() < LOG_KEPT {
            self.log.push(line);
        } else {
            self.log_dropped += 1;
        }
    }

    fn count(&mut self, kind: &str) {
        *self.received.entry(kind.to_string()).or_default() += 1;
    }
}

/// The robot side of the workflow: one session at a time, and what outlives
/// sessions (the drives, the tracked needle).
#[derive(Debug, Clone)]
pub struct Workflow {
    dialect: Dialect,
    robot: Robot,
    frames: Frames,
    position_period_ns: u64,
    /// When a sideways motion retracts the needle first.
    retract: NavigationConfig,
    phase: Phase,
    stopped_in: Phase,
    image_from_robot: Option<Isometry3<f64>>,
    target: Option<Accepted>,
    aligned: bool,
    reached: bool,
    motion: Option<Motion>,
    next_id: u32,
    drives_off: bool,
    tracked: Option<Joints>,
    report: SessionReport,
    /// A drive fault the controller reported, until a START_UP the drives
    /// answer: its text.
    drive_fault: Option<String>,
    /// A START_UP waiting for the drives' answer: since when (set at the
    /// first tick after it).
    start_up_pending: Option<Option<u64>>,
    /// How long a START_UP waits for the drives' answer (ns).
    start_up_answer_ns: u64,
    /// A needle that bends in tissue (`[needle]`), the standoff it aligns
    /// and retracts to (mm of insertion, out of tissue): CURRENT_POSITION
    /// is the observed tip rather than the tracked joints' straight tip, and
    /// a retract moves the insertion alone.
    needle_standoff_mm: Option<f64>,
    /// The last tip reading, robot frame (mm).
    tip: Option<Point3<f64>>,
}

/// The rigid transform of a TRANSFORM's matrix, or why it is not one.
pub fn rigid(matrix: &[[f32; 4]; 3]) -> Result<Isometry3<f64>, String> {
    robot_model::rigid_from_rows(&matrix.map(|row| row.map(f64::from)))
}

/// An isometry as TRANSFORM content.
pub fn transform_content(t: &Isometry3<f64>) -> Content {
    let h: Matrix4<f64> = t.to_homogeneous();
    let mut matrix = [[0f32; 4]; 3];
    for (r, row) in matrix.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = h[(r, c)] as f32;
        }
    }
    Content::Transform { matrix }
}

/// `prefix` + `id`, cut to the protocol's 20 bytes at a character boundary.
fn device(prefix: &str, id: &str) -> String {
    let mut name = format!("{prefix}{id}");
    let mut end = name.len().min(MAX_DEVICE_NAME);
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    name.truncate(end);
    name
}

fn status(device_name: &str, code: u16, subcode: i64, error_name: &str, text: String) -> Reply {
    Reply {
        device: device(device_name, ""),
        content: Content::Status {
            code,
            subcode,
            error_name: device(error_name, ""),
            message: text,
        },
    }
}

fn string(device_name: &str, text: &str) -> Reply {
    Reply {
        device: device(device_name, ""),
        content: Content::String {
            encoding: 3,
            text: text.to_string(),
        },
    }
}

fn flag(v: bool) -> &'static str {
    if v { "1" } else { "0" }
}

/// The distance of `t` from the identity: translation (mm) and rotation (°).
pub fn discrepancy(t: &Isometry3<f64>) -> (f64, f64) {
    (t.translation.vector.norm(), t.rotation.angle().to_degrees())
}

impl Workflow {
    /// A workflow in `dialect` for `robot`, tied to the scanner by `frames`;
    /// while the needle moves it sends its position every
    /// `position_period_ns`; it retracts the needle before a sideways
    /// motion as `retract` says.
    pub fn new(
        dialect: Dialect,
        robot: Robot,
        frames: Frames,
        position_period_ns: u64,
        retract: NavigationConfig,
    ) -> Self {
        Self {
            dialect,
            robot,
            frames,
            position_period_ns,
            retract,
            phase: Phase::Undefined,
            stopped_in: Phase::Undefined,
            image_from_robot: None,
            target: None,
            aligned: false,
            reached: false,
            motion: None,
            next_id: 1,
            drives_off: false,
            tracked: None,
            report: SessionReport::default(),
            drive_fault: None,
            start_up_pending: None,
            start_up_answer_ns: 1_000_000_000,
            needle_standoff_mm: None,
            tip: None,
        }
    }

    /// The same, for a needle that bends in tissue (`[needle]`) where
    /// `standoff_mm` is given: aligns and retracts take the insertion to
    /// the standoff (out of tissue) rather than to the workspace's least,
    /// which still bounds the targets; CURRENT_POSITION is placed at the
    /// observed tip (the last tip reading) once there is one, oriented
    /// along the tracked needle, for the joints' straight kinematics miss a
    /// bent tip; and a retract is a [`Action::Withdraw`], the insertion
    /// alone, so that the servo does not move the needle sideways in tissue
    /// as it draws it back.
    pub fn with_needle_in_tissue(mut self, standoff_mm: Option<f64>) -> Self {
        self.needle_standoff_mm = standoff_mm;
        self
    }

    /// The insertion aligns and retracts go to (mm): the needle's standoff
    /// with `[needle]`, else the workspace's least.
    pub(crate) fn least_insertion_mm(&self) -> f64 {
        self.needle_standoff_mm
            .unwrap_or_else(|| self.robot.workspace().insertion_mm.lo())
    }

    /// The same, a START_UP waiting `ns` for the drives' answer before it
    /// is NOT_READY (`[faults] start_up_answer_ms`; 3 s by default, the
    /// drives' self-test included).
    pub fn with_start_up_answer_ns(mut self, ns: u64) -> Self {
        self.start_up_answer_ns = ns;
        self
    }

    /// The drive fault latched, if any: its text.
    pub fn drive_fault(&self) -> Option<&str> {
        self.drive_fault.as_deref()
    }

    /// The phase the robot is in.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Whether the drives are off (after EMERGENCY, until START_UP).
    pub fn drives_off(&self) -> bool {
        self.drives_off
    }

    /// Whether the robot is aligned to the accepted target.
    pub fn aligned(&self) -> bool {
        self.aligned
    }

    /// Whether the needle has reached the accepted target.
    pub fn reached(&self) -> bool {
        self.reached
    }

    /// What the session so far did.
    pub fn report(&self) -> &SessionReport {
        &self.report
    }

    /// The joints the loop last believed the robot to be at.
    pub fn on_tracked(&mut self, joints: Joints) {
        self.tracked = Some(joints);
    }

    /// A tip reading (robot frame, mm): the needle's tip as the scanner
    /// saw it.
    pub fn on_tip(&mut self, tip: Point3<f64>) {
        self.tip = Some(tip);
    }

    /// A new session: it starts in UNDEFINED, with no calibration and no
    /// target. Returns the report of the one before.
    pub fn begin_session(&mut self) -> SessionReport {
        self.phase = Phase::Undefined;
        self.stopped_in = Phase::Undefined;
        self.image_from_robot = None;
        self.target = None;
        self.aligned = false;
        self.reached = false;
        self.motion = None;
        std::mem::replace(
            &mut self.report,
            SessionReport {
                dialect: Some(self.dialect),
                ..SessionReport::default()
            },
        )
    }

    /// The controlling client went away: a motion in hand stops.
    pub fn end_session(&mut self) -> Output {
        let mut out = Output::default();
        if self.motion.take().is_some() {
            self.report
                .note("the controlling client went away mid-motion: STOP".into());
            out.actions.push(Action::Stop);
        }
        out
    }

    /// The navigation frame's `nav_from_robot`: the Z-frame registration's,
    /// or the scanner's before one.
    fn nav_from_robot(&self) -> Isometry3<f64> {
        self.image_from_robot
            .unwrap_or(self.frames.scanner_from_robot)
    }

    fn fresh_id(&mut self) -> u32 {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        id
    }

    /// The tracked needle in the navigation frame, if the loop has said
    /// where it is.
    fn current_position(&self) -> Reply {
        match self.tracked {
            Some(q) => {
                let mut needle = needle_frame(&q, self.robot.exit_angle());
                if let Some(tip) = self.tip.filter(|_| self.needle_standoff_mm.is_some()) {
                    needle.translation.vector = tip.coords;
                }
                Reply {
                    device: "CURRENT_POSITION".into(),
                    content: transform_content(&(self.nav_from_robot() * needle)),
                }
            }
            None => status(
                "CURRENT_POSITION",
                status_code::DEVICE_NOT_READY,
                0,
                "CURRENT_POSITION",
                "the loop has not reported the needle yet".into(),
            ),
        }
    }

    /// A message from the controlling client.
    pub fn on_message(&mut self, m: &igtl::Message) -> Output {
        let mut out = Output::default();
        let name = m.device_name.as_str();
        match &m.content {
            Content::String { text, .. } => {
                if let Some(id) = name.strip_prefix("CMD_") {
                    self.report.count("CMD");
                    self.on_phase_command(id, text, &mut out);
                } else if name == RETRACT_NEEDLE {
                    self.report.count(RETRACT_NEEDLE);
                    self.on_retract_needle(&mut out);
                } else {
                    self.report.count("poll");
                    self.on_poll(name, &mut out);
                }
            }
            Content::Transform { matrix } => {
                if let Some(id) = name.strip_prefix("CLB_") {
                    self.report.count("CLB");
                    self.on_calibration(id, matrix, &mut out);
                } else if let Some(id) = name.strip_prefix("TGT_") {
                    self.report.count("TGT");
                    self.on_target(id, matrix, &mut out);
                } else {
                    self.report.count("TRANSFORM_ignored");
                }
            }
            Content::Point { points } => {
                self.report.count("POINT");
                self.on_point_list(name, points, &mut out);
            }
            // Slicer announces header version 2 with an empty-named STATUS;
            // the shell has read the version, and statuses ask nothing.
            Content::Status { .. } => self.report.count("STATUS_ignored"),
            other => self.report.count(&format!("{}_ignored", other.type_name())),
        }
        out
    }

    /// A poll: answered in any phase, to any client (it changes nothing).
    fn on_poll(&mut self, name: &str, out: &mut Output) {
        match name {
            "CURRENT_POSITION" => {
                out.replies.push(self.current_position());
                out.replies
                    .push(string("IS_IN_TARGETING_POS", flag(self.aligned)));
                out.replies
                    .push(string("HAS_REACHED_TARGET", flag(self.reached)));
            }
            "CURRENT_STATUS" => out.replies.push(status(
                "CURRENT_STATUS",
                status_code::OK,
                0,
                self.phase.name(),
                String::new(),
            )),
            other => out.replies.push(status(
                &device("ACK_", other),
                status_code::INVALID,
                0,
                "",
                format!("unknown request {other:?}"),
            )),
        }
    }

    /// Time passed: a START_UP's answer that did not come, and while the
    /// needle moves toward the target, its position every period.
    pub fn on_tick(&mut self, now_ns: u64) -> Vec<Reply> {
        if let Some(since) = self.start_up_pending.as_mut() {
            let asked = *since.get_or_insert(now_ns);
            if now_ns.saturating_sub(asked) >= self.start_up_answer_ns {
                let why = format!(
                    "the drives did not answer within {} ms",
                    self.start_up_answer_ns / 1_000_000
                );
                return self.on_drives_answer(false, &why).replies;
            }
        }
        let period = self.position_period_ns;
        let Some(m) = self.motion.as_mut() else {
            return Vec::new();
        };
        if !m.kind.streams_position() {
            return Vec::new();
        }
        let due = m
            .last_position_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= period);
        if !due {
            return Vec::new();
        }
        m.last_position_ns = Some(now_ns);
        vec![self.current_position()]
    }

    /// A message from a client that does not control the robot (or when
    /// control is off): polls are answered, anything else is refused.
    pub fn refuse(&mut self, m: &igtl::Message, why: &str) -> Vec<Reply> {
        let name = m.device_name.as_str();
        match &m.content {
            Content::String { .. } if !name.starts_with("CMD_") && name != RETRACT_NEEDLE => {
                let mut out = Output::default();
                self.on_poll(name, &mut out);
                out.replies
            }
            Content::Status { .. } => Vec::new(),
            _ => vec![status(
                name,
                status_code::ACCESS_DENIED,
                0,
                "ACCESS_DENIED",
                why.to_string(),
            )],
        }
    }
}

fn error_name(code: u16) -> &'static str {
    match code {
        status_code::ACCESS_DENIED => "ACCESS_DENIED",
        status_code::DEVICE_NOT_READY => "NOT_READY",
        status_code::CONFIG_ERROR => "CONFIG_ERROR",
        status_code::TIME_OUT => "TIME_OUT",
        status_code::HARDWARE_FAULT => "HARDWARE_FAULT",
        _ => "",
    }
}

#[cfg(test)]
mod tests;
