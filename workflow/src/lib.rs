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

pub mod phase;

use igtl::{Content, status_code};
use nalgebra::{Isometry3, Matrix4, Point3};
use robot_model::{Joints, NavigationConfig, Robot, needle_frame};

pub use phase::{Denied, Dialect, Phase, transition};

/// The longest device name the protocol carries (bytes).
const MAX_DEVICE_NAME: usize = igtl::MAX_DEVICE_NAME;

/// Lines of the session log kept for the report; later ones are counted.
const LOG_KEPT: usize = 512;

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
    /// These targets, in order, after each other (a POINT list).
    Queue(Vec<RobotTarget>),
    /// Hold at once where the robot is; drop the targets in hand.
    Stop,
    /// Hold at once and switch the drives off: no setpoint until [`Action::Enable`].
    Emergency,
    /// Drives on again (a START_UP after EMERGENCY).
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
            Self::Insert | Self::AlignAndInsert => true,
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
        }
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
            Some(q) => Reply {
                device: "CURRENT_POSITION".into(),
                content: transform_content(
                    &(self.nav_from_robot() * needle_frame(&q, self.robot.exit_angle())),
                ),
            },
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

    fn on_phase_command(&mut self, id: &str, text: &str, out: &mut Output) {
        out.replies.push(string(&device("ACK_", id), text));
        let allowed = Phase::from_name(text)
            .ok_or_else(|| format!("{text:?} is not a phase of the workflow"))
            .and_then(|to| {
                transition(self.phase, to, self.stopped_in)
                    .map(|()| to)
                    .map_err(|d| d.to_string())
            });
        let to = match allowed {
            Ok(to) => to,
            Err(why) => {
                self.report.denied += 1;
                self.report.note(format!("CMD_{id} {text}: {why}"));
                out.replies.push(status(
                    "CURRENT_STATUS",
                    status_code::OK,
                    0,
                    self.phase.name(),
                    String::new(),
                ));
                out.replies.push(status(
                    text,
                    status_code::ACCESS_DENIED,
                    0,
                    "ACCESS_DENIED",
                    why,
                ));
                return;
            }
        };
        let from = self.phase;
        // Leaving a phase ends the motion in hand; the new phase may start another.
        let (moving, last_position) = self.end_motion();
        self.phase = to;
        self.report.phases.push(to);
        out.replies.push(status(
            "CURRENT_STATUS",
            status_code::OK,
            0,
            to.name(),
            String::new(),
        ));
        let mut note = format!("CMD_{id} {from} → {to}");
        match to {
            Phase::Undefined => {}
            Phase::StartUp => {
                if self.drives_off {
                    self.drives_off = false;
                    out.actions.push(Action::Enable);
                    note.push_str(": drives on");
                }
                self.target = None;
                self.aligned = false;
                self.reached = false;
                out.replies.push(self.ok(to));
            }
            Phase::Planning | Phase::Calibration => {
                if self.dialect == Dialect::Brp2021 {
                    out.replies.push(self.ok(to));
                }
            }
            Phase::Targeting => match self.targeting_ready() {
                Err((code, why)) => {
                    note.push_str(&format!(": not ready, {why}"));
                    out.replies
                        .push(status(to.name(), code, 0, error_name(code), why));
                }
                Ok(()) => {
                    out.replies.push(self.ok(to));
                    if self.dialect == Dialect::Brp2021 && self.target.is_some() && !self.aligned {
                        self.start_motion(MotionKind::Align, out);
                        note.push_str(": aligning to the accepted target");
                    }
                }
            },
            Phase::MoveToTarget => match self.move_ready(from) {
                Err(why) => {
                    note.push_str(&format!(": not ready, {why}"));
                    out.replies.push(status(
                        to.name(),
                        status_code::DEVICE_NOT_READY,
                        0,
                        "NOT_READY",
                        why,
                    ));
                }
                Ok(()) => {
                    let kind = match self.dialect {
                        Dialect::Brp2021 => MotionKind::Insert,
                        Dialect::Brp2013 => MotionKind::AlignAndInsert,
                    };
                    self.reached = false;
                    self.start_motion(kind, out);
                    note.push_str(": moving");
                    if self.dialect == Dialect::Brp2021 {
                        out.replies.push(self.ok(to));
                    }
                }
            },
            Phase::Manual => {
                // The operator may move the robot: what was aligned is not known to be.
                self.aligned = false;
                self.reached = false;
                out.replies.push(self.ok(to));
            }
            Phase::Stop => {
                if from != Phase::Stop {
                    self.stopped_in = from;
                }
                out.actions.push(Action::Stop);
                note.push_str(if moving {
                    ": held mid-motion"
                } else {
                    ": holding"
                });
                out.replies.push(self.ok(to));
            }
            Phase::Emergency => {
                self.drives_off = true;
                self.aligned = false;
                self.reached = false;
                out.actions.push(Action::Emergency);
                note.push_str(": drives off");
                out.replies.push(self.ok(to));
            }
        }
        self.report.note(note);
        if last_position {
            out.replies.push(self.current_position());
        }
    }

    fn ok(&self, phase: Phase) -> Reply {
        status(phase.name(), status_code::OK, 0, "", String::new())
    }

    /// TARGETING can act once a calibration is accepted.
    fn targeting_ready(&self) -> Result<(), (u16, String)> {
        if self.image_from_robot.is_some() {
            return Ok(());
        }
        let code = match self.dialect {
            Dialect::Brp2021 => status_code::ACCESS_DENIED,
            Dialect::Brp2013 => status_code::DEVICE_NOT_READY,
        };
        Err((
            code,
            "no calibration has been accepted (CLB_ in CALIBRATION)".into(),
        ))
    }

    /// MOVE_TO_TARGET can act with an accepted target, (2021) once aligned,
    /// and never straight from MANUAL.
    fn move_ready(&self, from: Phase) -> Result<(), String> {
        if from == Phase::Manual {
            return Err("from MANUAL the robot is not known to be aligned: TARGETING first".into());
        }
        if self.target.is_none() {
            return Err("no target has been accepted (TGT_ in TARGETING)".into());
        }
        if self.dialect == Dialect::Brp2021 && !self.aligned {
            return Err(
                "the robot is not aligned to the target yet (IS_IN_TARGETING_POS 0)".into(),
            );
        }
        Ok(())
    }

    /// Starts `kind` toward the accepted target, or first a retract where
    /// the needle is if `kind` would move it sideways while it is in.
    fn start_motion(&mut self, kind: MotionKind, out: &mut Output) {
        let sideways = match kind {
            MotionKind::Align => Some(Sideways::Align),
            MotionKind::AlignAndInsert => Some(Sideways::AlignAndInsert),
            MotionKind::Retract(_) | MotionKind::Insert => None,
        };
        match (sideways, &self.target, self.tracked) {
            (Some(then), Some(target), Some(now))
                if self.needle_in_and_moving_sideways(&now, &target.joints) =>
            {
                self.start_motion_as_is(MotionKind::Retract(then), out)
            }
            _ => self.start_motion_as_is(kind, out),
        }
    }

    /// Whether the needle is in (at `now`) and the motion to `to` would
    /// move it sideways.
    fn needle_in_and_moving_sideways(&self, now: &Joints, to: &Joints) -> bool {
        let least = self.robot.workspace().insertion_mm.lo();
        let rule = &self.retract;
        now.insertion_mm > least + rule.retract_past_mm
            && ((to.translation_mm - now.translation_mm).abs() > rule.sideways_mm
                || (to.rotation_rad - now.rotation_rad).abs().to_degrees() > rule.sideways_deg)
    }

    fn start_motion_as_is(&mut self, kind: MotionKind, out: &mut Output) {
        let Some(target) = &self.target else {
            return;
        };
        let least_insertion = self.robot.workspace().insertion_mm.lo();
        let robot_mm = match kind {
            MotionKind::Retract(_) => {
                // Where the needle is: a retract is started only with a tracked needle.
                let now = self.tracked.unwrap_or(target.joints);
                self.robot.tip(&Joints {
                    insertion_mm: least_insertion,
                    ..now
                })
            }
            MotionKind::Align => {
                let q = Joints {
                    insertion_mm: least_insertion,
                    ..target.joints
                };
                self.robot.tip(&q)
            }
            MotionKind::Insert | MotionKind::AlignAndInsert => target.robot_mm,
        };
        // The controller's report names each motion by its target and kind.
        let label = match kind {
            MotionKind::Retract(_) => format!("{} retract", target.label),
            MotionKind::Align => format!("{} align", target.label),
            MotionKind::Insert => format!("{} insert", target.label),
            MotionKind::AlignAndInsert => target.label.clone(),
        };
        let id = self.fresh_id();
        self.motion = Some(Motion {
            id,
            kind,
            // The first position goes out with the first tick.
            last_position_ns: None,
        });
        out.actions.push(Action::Move(RobotTarget {
            id,
            label,
            robot_mm,
        }));
    }

    /// Ends the motion in hand, if any (the robot is told by the action that
    /// follows: a new motion, or a hold). Returns whether one was in hand,
    /// and whether it was toward the target, which sends its last position
    /// once the replies to what ended it are out.
    fn end_motion(&mut self) -> (bool, bool) {
        let Some(m) = self.motion.take() else {
            return (false, false);
        };
        self.report.motions_not_converged += 1;
        self.report.note(format!(
            "motion {} ({:?}) ended before converging",
            m.id, m.kind
        ));
        (true, m.kind.streams_position())
    }

    fn on_calibration(&mut self, id: &str, matrix: &[[f32; 4]; 3], out: &mut Output) {
        out.replies.push(Reply {
            device: device("ACK_", id),
            content: Content::Transform { matrix: *matrix },
        });
        if self.phase != Phase::Calibration {
            let why = format!(
                "a calibration is taken in CALIBRATION; the robot is in {}",
                self.phase
            );
            self.report.note(format!("CLB_{id}: {why}"));
            out.replies.push(status(
                "CALIBRATION",
                status_code::ACCESS_DENIED,
                0,
                "ACCESS_DENIED",
                why,
            ));
            return;
        }
        match rigid(matrix) {
            Err(why) => {
                let why = format!("CLB_{id} is not a rigid transform, not used: {why}");
                self.report.note(why.clone());
                out.replies.push(status(
                    "CALIBRATION",
                    status_code::CONFIG_ERROR,
                    0,
                    "CONFIG_ERROR",
                    why,
                ));
            }
            Ok(image_from_zframe) => {
                let image_from_robot = image_from_zframe * self.frames.robot_from_zframe.inverse();
                let (mm, deg) =
                    discrepancy(&(image_from_robot * self.frames.scanner_from_robot.inverse()));
                self.image_from_robot = Some(image_from_robot);
                // A target given in the frame before is not one in this.
                self.target = None;
                self.aligned = false;
                self.reached = false;
                let text = format!(
                    "Z-frame registration accepted; it differs from the tracked calibration by {mm:.3} mm and {deg:.3}° (image and scanner taken as one frame)"
                );
                self.report.note(format!("CLB_{id}: {text}"));
                out.replies
                    .push(status("CALIBRATION", status_code::OK, 0, "", text));
            }
        }
    }

    fn on_target(&mut self, id: &str, matrix: &[[f32; 4]; 3], out: &mut Output) {
        out.replies.push(Reply {
            device: device("ACK_", id),
            content: Content::Transform { matrix: *matrix },
        });
        let refuse = |this: &mut Self, out: &mut Output, code: u16, subcode: i64, why: String| {
            this.report.targets_refused += 1;
            this.report.note(format!("TGT_{id} refused: {why}"));
            out.replies
                .push(status("TARGET", code, subcode, error_name(code), why));
        };
        if !matches!(self.phase, Phase::Targeting | Phase::MoveToTarget) {
            let why = format!(
                "targets are taken in TARGETING or MOVE_TO_TARGET; the robot is in {}",
                self.phase
            );
            return refuse(self, out, status_code::ACCESS_DENIED, 0, why);
        }
        let Some(image_from_robot) = self.image_from_robot else {
            let why = "no calibration has been accepted (CLB_ in CALIBRATION)".to_string();
            return refuse(self, out, status_code::DEVICE_NOT_READY, 0, why);
        };
        let p = [matrix[0][3], matrix[1][3], matrix[2][3]].map(f64::from);
        if p.iter().any(|v| !v.is_finite()) {
            let why = "the target's position is not finite".to_string();
            return refuse(self, out, status_code::CONFIG_ERROR, 0, why);
        }
        // A new target ends the motion in hand, whatever becomes of it.
        let (moving, last_position) = self.end_motion();
        if moving {
            out.actions.push(Action::Stop);
        }
        self.target = None;
        self.aligned = false;
        self.reached = false;
        let robot_mm = image_from_robot.inverse() * Point3::from(p);
        match self.robot.reach(&robot_mm) {
            Err(refusal) => {
                let why = format!("out of reach: {refusal}");
                refuse(
                    self,
                    out,
                    status_code::CONFIG_ERROR,
                    SUBCODE_OUT_OF_REACH,
                    why,
                )
            }
            Ok(joints) => {
                self.report.targets_accepted += 1;
                self.report.note(format!(
                    "TGT_{id} accepted: robot frame ({:.2}, {:.2}, {:.2}) mm; translation {:.2} mm, rotation {:.2}°, insertion {:.2} mm",
                    robot_mm.x,
                    robot_mm.y,
                    robot_mm.z,
                    joints.translation_mm,
                    joints.rotation_rad.to_degrees(),
                    joints.insertion_mm
                ));
                out.replies
                    .push(status("TARGET", status_code::OK, 0, "", String::new()));
                let pose = image_from_robot * needle_frame(&joints, self.robot.exit_angle());
                out.replies.push(Reply {
                    device: "TARGET".into(),
                    content: transform_content(&pose),
                });
                self.target = Some(Accepted {
                    label: id.to_string(),
                    robot_mm,
                    joints,
                });
                if self.phase == Phase::Targeting && self.dialect == Dialect::Brp2021 {
                    // The needle stays out until MOVE_TO_TARGET.
                    self.start_motion(MotionKind::Align, out);
                }
            }
        }
        if last_position {
            out.replies.push(self.current_position());
        }
    }

    fn on_point_list(&mut self, name: &str, points: &[igtl::PointElement], out: &mut Output) {
        let reply_device = device("ACK_", name);
        if self.phase != Phase::Undefined {
            let why = format!(
                "a point list is a target queue only outside a BRP session; the robot is in {}",
                self.phase
            );
            self.report.note(format!("POINT {name}: {why}"));
            out.replies.push(status(
                &reply_device,
                status_code::ACCESS_DENIED,
                0,
                "ACCESS_DENIED",
                why,
            ));
            return;
        }
        if let Some((i, p)) = points
            .iter()
            .enumerate()
            .find(|(_, p)| p.position.iter().any(|v| !v.is_finite()))
        {
            let why = format!("point {i} ({:?}) has a position that is not finite", p.name);
            self.report.note(format!("POINT {name}: {why}"));
            out.replies.push(status(
                &reply_device,
                status_code::CONFIG_ERROR,
                0,
                "CONFIG_ERROR",
                why,
            ));
            return;
        }
        let robot_from_nav = self.nav_from_robot().inverse();
        let targets: Vec<RobotTarget> = points
            .iter()
            .enumerate()
            .map(|(i, p)| RobotTarget {
                id: self.fresh_id(),
                label: if p.name.is_empty() {
                    format!("{name}-{i}")
                } else {
                    p.name.clone()
                },
                robot_mm: robot_from_nav * Point3::from(p.position.map(f64::from)),
            })
            .collect();
        let text = format!("{} targets queued", targets.len());
        self.report.note(format!("POINT {name}: {text}"));
        out.replies
            .push(status(&reply_device, status_code::OK, 0, "", text));
        out.actions.push(Action::Queue(targets));
    }

    /// The controller says how target `id` ended: the replies, and after a
    /// retract that converged, the motion it made way for.
    pub fn on_motion_ended(&mut self, id: u32, converged: bool) -> Output {
        let mut out = Output::default();
        let Some(m) = self.motion.filter(|m| m.id == id) else {
            return out;
        };
        self.motion = None;
        if converged {
            self.report.motions_converged += 1;
        } else {
            self.report.motions_not_converged += 1;
        }
        self.report.note(format!(
            "motion {id} ({:?}) {}",
            m.kind,
            if converged {
                "converged"
            } else {
                "did not converge"
            }
        ));
        match m.kind {
            MotionKind::Retract(then) => {
                if converged {
                    self.start_motion_as_is(then.kind(), &mut out);
                } else {
                    let phase = match then {
                        Sideways::Align => "TARGETING",
                        Sideways::AlignAndInsert => "MOVE_TO_TARGET",
                    };
                    out.replies.push(status(
                        phase,
                        status_code::TIME_OUT,
                        0,
                        "TIME_OUT",
                        "the needle did not retract before the alignment".into(),
                    ));
                }
            }
            MotionKind::Align => {
                self.aligned = converged;
                if !converged {
                    out.replies.push(status(
                        "TARGETING",
                        status_code::TIME_OUT,
                        0,
                        "TIME_OUT",
                        "the alignment did not converge".into(),
                    ));
                }
            }
            MotionKind::Insert | MotionKind::AlignAndInsert => {
                self.reached = converged;
                if m.kind == MotionKind::AlignAndInsert {
                    self.aligned = converged;
                }
                if !converged {
                    out.replies.push(status(
                        "MOVE_TO_TARGET",
                        status_code::TIME_OUT,
                        0,
                        "TIME_OUT",
                        "the needle did not converge on the target".into(),
                    ));
                } else if self.dialect == Dialect::Brp2013 {
                    out.replies.push(self.ok(Phase::MoveToTarget));
                }
                out.replies.push(self.current_position());
            }
        }
        out
    }

    /// Time passed: while the needle moves toward the target, its position
    /// every period.
    pub fn on_tick(&mut self, now_ns: u64) -> Vec<Reply> {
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
            Content::String { .. } if !name.starts_with("CMD_") => {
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
        _ => "",
    }
}

#[cfg(test)]
mod tests;
