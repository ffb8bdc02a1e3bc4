//! The drives' side: joint readings, setpoints, and the drives' state and
//! faults as the navigation hears of them.

use super::*;

/// What the robot's drives read: fast and precise, but biased against the
/// true joints by the transmission (scale, offset, backlash, the lag
/// between motor and joint). With the drives' transmissions calibrated,
/// `joints` are the joints the drive host made of the encoders by their
/// scale and offset ([`JointState::TRANSMITTED`]), and `actuator_joints`
/// the encoders themselves; without, both are the encoders.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("needle_bridge::JointState.v5")]
pub struct JointState {
    /// Sequence number at the source.
    pub seq: u64,
    /// When the encoders were read (ns, `CLOCK_MONOTONIC`).
    pub acquired_ns: u64,
    /// The reading's time at its source (ns): `acquired_ns` live, the file's
    /// `t_ns` in a replay.
    pub source_t_ns: u64,
    /// Translation (mm), rotation (rad), insertion (mm), where `known_mask`
    /// has the bit: in joint space where [`JointState::TRANSMITTED`] says.
    pub joints: [f64; 3],
    /// The drives' own encoder readings, before any transmission (mm, rad,
    /// mm): what a recording keeps, and what a calibration fits.
    #[serde(default)]
    pub actuator_joints: [f64; 3],
    /// Bit 0 translation, bit 1 rotation, bit 2 insertion read.
    pub known_mask: u32,
    /// What the drives report of themselves, beside the readings: bit `j`
    /// (0–2) drive `j` not ready, bit `3 + j` its limit switch tripped,
    /// bit `6 + j` its reading a repeat of the sensor's last sample (the
    /// sensor has not updated, as a fieldbus drive marks stale process
    /// data), bit 9 ([`JointState::DRIVEN`]) the drives take this run's
    /// setpoints, bit 10 ([`JointState::RESTARTED`]) their driver restarted
    /// and they take none until a START_UP, bit 11
    /// ([`JointState::HELD_SHORT`]) the drive host holds them short of the
    /// controller's hold (at `held_joints`, since setpoint `held_seq`), bit
    /// 12 ([`JointState::TRANSMITTED`]) `joints` are after the drives'
    /// calibrated transmissions. Zero for a recording: it follows no
    /// setpoint.
    pub drive_flags: u32,
    /// With [`JointState::HELD_SHORT`]: the setpoint whose hold the drive
    /// host moved back to the last command the drives took, because it
    /// came with motion they never took (a late setpoint thread).
    #[serde(default)]
    pub held_seq: u64,
    /// With [`JointState::HELD_SHORT`]: where the drives are held
    /// (mm, rad, mm), the controller's command from then on.
    #[serde(default)]
    pub held_joints: [f64; 3],
    /// The fault the drive host judged the drives to have and latched
    /// (until a START_UP switches them on again): when it found it (ns),
    /// 0 for none.
    #[serde(default)]
    pub fault_at_ns: u64,
    /// What it saw, in the joint's units and ms (see [`FaultMark`]).
    #[serde(default)]
    pub fault_seen: [f64; 2],
    /// Its [`DriveFault`] code.
    #[serde(default)]
    pub fault: u32,
    /// Its joint (0–2), or [`NO_JOINT`] for the drives as a whole.
    #[serde(default)]
    pub fault_joint: u32,
}

/// A fault the drive host latched, as a reading carries it to the
/// controller: fixed-size, the text made again where it is told.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultMark {
    /// What.
    pub fault: DriveFault,
    /// Which joint, if one.
    pub joint: Option<usize>,
    /// When the host found it (ns).
    pub at_ns: u64,
    /// What it saw: for a stall, the distance from the command and for
    /// how long (ms); a jump, the step and the gap to the command; a
    /// freeze or a loss, for how long (ms).
    pub seen: [f64; 2],
}

impl JointState {
    /// Every joint read.
    pub const ALL_KNOWN: u32 = 0b111;

    /// A reading of all three joints.
    pub fn new(seq: u64, acquired_ns: u64, joints: [f64; 3]) -> Self {
        Self {
            seq,
            acquired_ns,
            source_t_ns: acquired_ns,
            joints,
            actuator_joints: joints,
            known_mask: Self::ALL_KNOWN,
            drive_flags: 0,
            held_seq: 0,
            held_joints: [0.0; 3],
            fault_at_ns: 0,
            fault_seen: [0.0; 2],
            fault: 0,
            fault_joint: NO_JOINT,
        }
    }

    /// The fault the drive host latched, if it has one (an unknown code is
    /// read as none: a host newer than this build).
    pub fn fault_mark(&self) -> Option<FaultMark> {
        let fault = DriveFault::from_code(self.fault).filter(|f| *f != DriveFault::None)?;
        Some(FaultMark {
            fault,
            joint: (self.fault_joint < 3).then_some(self.fault_joint as usize),
            at_ns: self.fault_at_ns,
            seen: self.fault_seen,
        })
    }

    /// Marks the reading with the host's latched fault.
    pub fn set_fault_mark(&mut self, mark: &FaultMark) {
        self.fault = mark.fault as u32;
        self.fault_joint = mark.joint.map_or(NO_JOINT, |j| j as u32);
        self.fault_at_ns = mark.at_ns;
        self.fault_seen = mark.seen;
    }

    /// The drive host holds the drives short of the controller's hold: a
    /// hold came with motion the drives never took, so they are held at
    /// the last command they took (`held_joints`, since setpoint
    /// `held_seq`) and the controller takes that for its command.
    pub const HELD_SHORT: u32 = 1 << 11;

    /// Where the drive host holds the drives short of the controller's
    /// hold, and since which setpoint, if it does.
    pub fn held_short(&self) -> Option<(u64, [f64; 3])> {
        (self.drive_flags & Self::HELD_SHORT != 0).then_some((self.held_seq, self.held_joints))
    }

    /// The drives take this run's setpoints (a live or simulated robot, not
    /// a recording): whether they follow them can be judged.
    pub const DRIVEN: u32 = 1 << 9;

    /// The drives' driver restarted (a new process, not a pause): the drive
    /// host takes no setpoint until a START_UP switches them on again.
    pub const RESTARTED: u32 = 1 << 10;

    /// `joints` are the drive host's joints after the drives' calibrated
    /// transmissions (scale and offset); `actuator_joints` the encoders.
    pub const TRANSMITTED: u32 = 1 << 12;

    /// Whether `joints` are after the drives' calibrated transmissions.
    pub fn transmitted(&self) -> bool {
        self.drive_flags & Self::TRANSMITTED != 0
    }

    /// Whether the drives' driver restarted and awaits a START_UP.
    pub fn restarted(&self) -> bool {
        self.drive_flags & Self::RESTARTED != 0
    }

    /// The flag of joint `j`'s reading repeating its sensor's last sample.
    pub const fn repeated_flag(j: usize) -> u32 {
        1 << (6 + j)
    }

    /// Whether joint `j`'s reading repeats its sensor's last sample.
    pub fn repeated(&self, j: usize) -> bool {
        j < 3 && self.drive_flags & Self::repeated_flag(j) != 0
    }

    /// Whether the drives take this run's setpoints.
    pub fn driven(&self) -> bool {
        self.drive_flags & Self::DRIVEN != 0
    }

    /// The flag of drive `j` reporting itself not ready.
    pub const fn not_ready_flag(j: usize) -> u32 {
        1 << j
    }

    /// The flag of drive `j`'s limit switch.
    pub const fn limit_flag(j: usize) -> u32 {
        1 << (3 + j)
    }

    /// Whether drive `j` reports itself not ready.
    pub fn not_ready(&self, j: usize) -> bool {
        j < 3 && self.drive_flags & Self::not_ready_flag(j) != 0
    }

    /// Whether drive `j`'s limit switch has tripped.
    pub fn limit_tripped(&self, j: usize) -> bool {
        j < 3 && self.drive_flags & Self::limit_flag(j) != 0
    }

    /// Joint `i`'s reading, if it was read.
    pub fn joint(&self, i: usize) -> Option<f64> {
        (i < 3 && self.known_mask & (1 << i) != 0).then(|| self.joints[i])
    }

    /// Joint `i`'s encoder, before any transmission, if it was read.
    pub fn actuator_joint(&self, i: usize) -> Option<f64> {
        (i < 3 && self.known_mask & (1 << i) != 0).then(|| self.actuator_joints[i])
    }
}

/// What a setpoint is for. In reports by its [`SetpointStatus::name`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SetpointStatus {
    /// Servoing toward the target on tracking.
    Servo = 0,
    /// Open loop: the inverse kinematics alone, no tracking correction.
    OpenLoop = 1,
    /// Tracking is stale or refused: holding the last safe setpoint.
    Holding = 2,
    /// On target (within tolerance) and holding there.
    OnTarget = 3,
    /// Emergency: the drives are switched off where they are, and take no
    /// setpoint until one with [`SetpointStatus::DrivesOn`].
    DrivesOff = 4,
    /// The drives are switched on again, holding at these joints.
    DrivesOn = 5,
    /// A drive fault: every joint held here, and no setpoint after it until
    /// a START_UP the drives answer.
    Faulted = 6,
    /// START_UP's self-test: one joint stepped a little from where the
    /// motors were, or back there. Neither a motion toward a target nor a
    /// hold.
    SelfTest = 7,
}

impl SetpointStatus {
    /// The name used in reports.
    pub fn name(self) -> &'static str {
        match self {
            SetpointStatus::Servo => "servo",
            SetpointStatus::OpenLoop => "open_loop",
            SetpointStatus::Holding => "holding",
            SetpointStatus::OnTarget => "on_target",
            SetpointStatus::DrivesOff => "drives_off",
            SetpointStatus::DrivesOn => "drives_on",
            SetpointStatus::Faulted => "faulted",
            SetpointStatus::SelfTest => "self_test",
        }
    }

    /// The status of a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        [
            Self::Servo,
            Self::OpenLoop,
            Self::Holding,
            Self::OnTarget,
            Self::DrivesOff,
            Self::DrivesOn,
            Self::Faulted,
            Self::SelfTest,
        ]
        .into_iter()
        .find(|s| *s as u32 == code)
    }
}

/// Joint setpoints for the robot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("needle_bridge::JointSetpoint.v5")]
pub struct JointSetpoint {
    /// This stream's own sequence number (the controller's publish count).
    pub seq: u64,
    /// `seq` of the marker sample behind the pose this was computed from
    /// (0 when no pose caused it: a hold, or a step of the encoder loop).
    pub source_seq: u64,
    /// That sample's acquisition time (ns; 0 when no pose caused it).
    pub acquired_ns: u64,
    /// When registration published the pose (ns; 0 when no pose caused it).
    pub registered_ns: u64,
    /// Acquisition time of the newest joint state (encoders) the command
    /// was computed with (ns; 0 without encoders).
    pub encoders_ns: u64,
    /// When the controller published this setpoint (ns).
    pub commanded_ns: u64,
    /// Translation (mm), rotation (rad), insertion (mm).
    pub joints: [f64; 3],
    /// The joints as the controller believes them to be (the encoders
    /// corrected by tracking; or smoothed tracking alone, without encoders):
    /// where the predicted tip, and so `predicted_tip_error_mm`, comes from.
    /// Translation (mm), rotation (rad), insertion (mm).
    pub predicted_joints: [f64; 3],
    /// The target, in scanner coordinates (mm), so the plant can score itself.
    pub target_scanner_mm: [f64; 3],
    /// Distance of the tip predicted from tracking to the target (mm).
    pub predicted_tip_error_mm: f64,
    /// The target's id.
    pub target_id: u32,
    /// A [`SetpointStatus`] code.
    pub status: u32,
}

impl JointSetpoint {
    /// A setpoint of `status` to `joints` (mm, rad, mm), commanded at
    /// `commanded_ns`, that no pose or reading caused and no target is
    /// named by: a plan's (a calibration's motions), or a test's.
    pub fn to_joints(
        seq: u64,
        status: SetpointStatus,
        joints: [f64; 3],
        commanded_ns: u64,
    ) -> Self {
        Self {
            seq,
            source_seq: 0,
            acquired_ns: 0,
            registered_ns: 0,
            encoders_ns: 0,
            commanded_ns,
            joints,
            predicted_joints: joints,
            target_scanner_mm: [0.0; 3],
            predicted_tip_error_mm: 0.0,
            target_id: 0,
            status: status as u32,
        }
    }

    /// The status, or `None` for an unknown code.
    pub fn status(&self) -> Option<SetpointStatus> {
        SetpointStatus::from_code(self.status)
    }
}

/// What the drives are, as the controller judges them.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveState {
    /// Every drive answers and none is faulted.
    Ready = 1,
    /// A drive does not answer, or reports itself not ready (START_UP's
    /// answer).
    NotReady = 2,
    /// A drive fault was detected: every joint is held until a START_UP the
    /// drives answer.
    Fault = 3,
    /// No reading from any drive for a while (the driver or the feed
    /// silent): the motion in hand holds until they read again, which an
    /// unasked `Ready` tells.
    Stale = 4,
}

/// What is wrong with a drive (design §9, "Drive faults").
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DriveFault {
    /// Nothing.
    None = 0,
    /// The drive reports itself not ready.
    NotReady = 1,
    /// The reading stays further from the setpoint than the drive's lag
    /// allows, for longer than a bound: the motor does not follow.
    Stall = 2,
    /// The reading does not change while a motion is commanded.
    EncoderFreeze = 3,
    /// The readings stopped coming.
    EncoderLoss = 4,
    /// The reading moved further between two readings than the drive can.
    EncoderJump = 5,
    /// The limit switch tripped.
    Limit = 6,
    /// The drives' driver restarted: whatever it did before is unknown,
    /// and it moves nothing until a START_UP.
    Restarted = 7,
}

impl DriveFault {
    /// Every fault, in code order.
    pub const ALL: [DriveFault; 8] = [
        Self::None,
        Self::NotReady,
        Self::Stall,
        Self::EncoderFreeze,
        Self::EncoderLoss,
        Self::EncoderJump,
        Self::Limit,
        Self::Restarted,
    ];

    /// The name on the command line, in reports and in STATUS texts.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::NotReady => "not-ready",
            Self::Stall => "stall",
            Self::EncoderFreeze => "encoder-freeze",
            Self::EncoderLoss => "encoder-loss",
            Self::EncoderJump => "encoder-jump",
            Self::Limit => "limit",
            Self::Restarted => "restarted",
        }
    }

    /// The fault of a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|f| *f as u32 == code)
    }
}

/// The joint names, by index, as STATUS texts and reports name them.
pub const JOINT_NAMES: [&str; 3] = ["translation", "rotation", "insertion"];

/// `joint` of a [`DriveEvent`] when no one joint is to blame.
pub const NO_JOINT: u32 = u32::MAX;

/// The drives' state, controller → the navigation's bridge and the launcher:
/// sent when it changes, and in answer to each START_UP (`Enable`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("needle_bridge::DriveEvent.v1")]
pub struct DriveEvent {
    /// This stream's own sequence number.
    pub seq: u64,
    /// When the controller decided (ns).
    pub decided_ns: u64,
    /// The `seq` of the navigation command this answers, where `answering`
    /// is 1.
    pub answers_seq: u64,
    /// A [`DriveState`] code.
    pub state: u32,
    /// A [`DriveFault`] code.
    pub fault: u32,
    /// The joint to blame (0 translation, 1 rotation, 2 insertion), or [`NO_JOINT`].
    pub joint: u32,
    /// 1 when this answers the navigation command `answers_seq` (a
    /// START_UP), 0 when unasked.
    pub answering: u32,
    /// What was seen (UTF-8, null-padded): `<joint>: <kind>: …`.
    pub text: [u8; TARGET_REASON_BYTES],
}

impl DriveEvent {
    /// An event with `text` cut to fit, answering the navigation command
    /// `answers` if given.
    pub fn new(
        seq: u64,
        decided_ns: u64,
        answers: Option<u64>,
        state: DriveState,
        fault: DriveFault,
        joint: Option<usize>,
        text: &str,
    ) -> Self {
        Self {
            seq,
            decided_ns,
            answers_seq: answers.unwrap_or(0),
            state: state as u32,
            fault: fault as u32,
            joint: joint.map_or(NO_JOINT, |j| j as u32),
            answering: u32::from(answers.is_some()),
            text: text_field(text),
        }
    }

    /// The navigation command this answers, if it answers one.
    pub fn answers(&self) -> Option<u64> {
        (self.answering != 0).then_some(self.answers_seq)
    }

    /// The state, or `None` for an unknown code.
    pub fn state(&self) -> Option<DriveState> {
        [
            DriveState::Ready,
            DriveState::NotReady,
            DriveState::Fault,
            DriveState::Stale,
        ]
        .into_iter()
        .find(|s| *s as u32 == self.state)
    }

    /// The fault, or `None` for an unknown code.
    pub fn fault(&self) -> Option<DriveFault> {
        DriveFault::from_code(self.fault)
    }

    /// The joint to blame, if one is.
    pub fn joint(&self) -> Option<usize> {
        (self.joint < 3).then_some(self.joint as usize)
    }

    /// The text (lossy if a peer wrote bad bytes).
    pub fn text(&self) -> String {
        field_text(&self.text)
    }
}
