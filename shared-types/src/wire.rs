//! The payloads the processes exchange over shared memory (design §6).
//!
//! Every payload is `#[repr(C)]`, fixed-size and pointer-free, so iceoryx2 can
//! hand it across processes without copying or serialising. Each carries the
//! source sample's `seq` and every hop's `CLOCK_MONOTONIC` time so far, so the
//! process at the end of a hop measures it with a subtraction. Statuses travel
//! as `u32` codes; the enums here name them. The conversions to and from
//! nalgebra live here too, so that each is written once, at this edge; the
//! feed file's rows map to these payloads in `formats` (`FeedSample::to_wire`).

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};

use crate::MAX_MARKERS;

/// A sample that does not fit the wire format.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("sample {seq} has {markers} markers; the wire format carries at most {MAX_MARKERS}")]
pub struct TooManyMarkers {
    /// The sample's sequence number.
    pub seq: u64,
    /// Its marker count.
    pub markers: usize,
}

/// Marker positions of one tracker sample, in scanner coordinates.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("needle_bridge::MarkerSample.v4")]
pub struct MarkerSample {
    /// Sequence number at the source; consecutive at a live source.
    pub seq: u64,
    /// When the sample was acquired (ns, `CLOCK_MONOTONIC`): when the
    /// scanner saw the markers, which for MR tracking is 50–500 ms before
    /// it is published. A tracker whose stamps cannot be trusted stamps
    /// its arrival instead, and the controller is told the delay.
    pub acquired_ns: u64,
    /// When the feed published it (ns): `acquired_ns` plus the tracker's
    /// latency. The pipeline's own hops are measured from here.
    pub published_ns: u64,
    /// The sample's time at its source (ns): `acquired_ns` for a live source,
    /// the file's `t_ns` for a replay, so that recording a replay gives the
    /// file back.
    pub source_t_ns: u64,
    /// Marker positions (mm); only the first `marker_count`, and only where
    /// `seen_mask` has the bit, are meaningful.
    pub markers_mm: [[f64; 3]; MAX_MARKERS],
    /// The needle tip seen on an image (mm), where `has_tip` is 1.
    pub tip_mm: [f64; 3],
    /// Joint values where known: translation (mm), rotation (rad), insertion (mm).
    pub joints: [f64; 3],
    /// The target seen on a confirmation image during an insertion (mm),
    /// where the tissue has pushed it, where `has_image_target` is 1.
    pub image_target_mm: [f64; 3],
    /// Markers in this sample (3…16).
    pub marker_count: u8,
    /// 1 when `tip_mm` holds a tip reading.
    pub has_tip: u8,
    /// Bit 0 translation, bit 1 rotation, bit 2 insertion known.
    pub joints_known_mask: u8,
    /// 1 when `image_target_mm` holds the target seen on an image.
    pub has_image_target: u8,
    /// Bit `i` set: marker `i` was seen.
    pub seen_mask: u16,
    /// Padding; zero.
    pub reserved: [u8; 2],
}

impl MarkerSample {
    /// The markers, `None` where not seen.
    pub fn markers(&self) -> impl Iterator<Item = Option<Point3<f64>>> + '_ {
        (0..usize::from(self.marker_count).min(MAX_MARKERS))
            .map(|i| (self.seen_mask & (1 << i) != 0).then(|| Point3::from(self.markers_mm[i])))
    }

    /// The tip reading, if any.
    pub fn tip(&self) -> Option<Point3<f64>> {
        (self.has_tip != 0).then(|| Point3::from(self.tip_mm))
    }

    /// The target seen on a confirmation image, if this sample has one.
    pub fn image_target(&self) -> Option<Point3<f64>> {
        (self.has_image_target != 0).then(|| Point3::from(self.image_target_mm))
    }

    /// Gives this sample the target seen on a confirmation image.
    pub fn set_image_target(&mut self, target: Option<Point3<f64>>) {
        self.image_target_mm = target.map_or([0.0; 3], |p| p.coords.into());
        self.has_image_target = u8::from(target.is_some());
    }

    /// A wire sample, acquired at `acquired_ns`, of the markers (`None`
    /// where not seen), the tip reading and the recorded joints (translation
    /// mm, rotation rad, insertion mm; `None` where not recorded).
    pub fn new(
        seq: u64,
        source_t_ns: u64,
        acquired_ns: u64,
        markers: &[Option<Point3<f64>>],
        tip: Option<Point3<f64>>,
        joints: [Option<f64>; 3],
    ) -> Result<Self, TooManyMarkers> {
        if markers.len() > MAX_MARKERS {
            return Err(TooManyMarkers {
                seq,
                markers: markers.len(),
            });
        }
        let mut markers_mm = [[0.0; 3]; MAX_MARKERS];
        let mut seen_mask = 0u16;
        for (i, m) in markers.iter().enumerate() {
            if let Some(p) = m {
                markers_mm[i] = [p.x, p.y, p.z];
                seen_mask |= 1 << i;
            }
        }
        let mut joint_values = [0.0; 3];
        let mut joints_known_mask = 0u8;
        for (i, v) in joints.into_iter().enumerate() {
            if let Some(v) = v {
                joint_values[i] = v;
                joints_known_mask |= 1 << i;
            }
        }
        Ok(Self {
            seq,
            acquired_ns,
            published_ns: acquired_ns,
            source_t_ns,
            markers_mm,
            tip_mm: tip.map_or([0.0; 3], |p| [p.x, p.y, p.z]),
            joints: joint_values,
            image_target_mm: [0.0; 3],
            marker_count: markers.len() as u8,
            seen_mask,
            has_tip: u8::from(tip.is_some()),
            joints_known_mask,
            has_image_target: 0,
            reserved: [0; 2],
        })
    }

    /// The recorded joints (translation mm, rotation rad, insertion mm),
    /// `None` where the source recorded none.
    pub fn recorded_joints(&self) -> [Option<f64>; 3] {
        std::array::from_fn(|i| (self.joints_known_mask & (1 << i) != 0).then_some(self.joints[i]))
    }
}

/// What the robot's drives' encoders read: the motor side of each joint,
/// fast and precise, but biased against the true joints by the
/// transmission (scale, offset, backlash, the lag between motor and joint).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("needle_bridge::JointState.v3")]
pub struct JointState {
    /// Sequence number at the source.
    pub seq: u64,
    /// When the encoders were read (ns, `CLOCK_MONOTONIC`).
    pub acquired_ns: u64,
    /// The reading's time at its source (ns): `acquired_ns` live, the file's
    /// `t_ns` in a replay.
    pub source_t_ns: u64,
    /// Translation (mm), rotation (rad), insertion (mm), where `known_mask`
    /// has the bit.
    pub joints: [f64; 3],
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
    /// controller's hold (at `held_joints`, since setpoint `held_seq`).
    /// Zero for a recording: it follows no setpoint.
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
            known_mask: Self::ALL_KNOWN,
            drive_flags: 0,
            held_seq: 0,
            held_joints: [0.0; 3],
        }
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
}

/// Why a pose estimate is not usable (`PoseStatus::Ok` when it is).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PoseStatus {
    /// Usable.
    Ok = 0,
    /// Fewer than three markers seen.
    TooFewMarkers = 1,
    /// Coincident or collinear markers.
    Degenerate = 2,
    /// A NaN or infinite coordinate.
    NonFinite = 3,
    /// The fit's FRE exceeds its bound.
    FreTooHigh = 4,
    /// The end-effector is off the calibrated axis: the base moved.
    BaseMoved = 5,
    /// The sample's marker count does not match the calibrated model.
    ModelMismatch = 6,
    /// The sample's timestamp is earlier than the one before it.
    TimeBackwards = 7,
    /// A marker moved further from the last usable sample than the jump gate allows.
    MarkerJump = 8,
    /// The sample's acquisition stamp is later than the clock when it
    /// arrived: the tracker's clock runs ahead of this host's.
    StampAhead = 9,
}

impl PoseStatus {
    /// Every status, in code order.
    pub const ALL: [PoseStatus; 10] = [
        PoseStatus::Ok,
        PoseStatus::TooFewMarkers,
        PoseStatus::Degenerate,
        PoseStatus::NonFinite,
        PoseStatus::FreTooHigh,
        PoseStatus::BaseMoved,
        PoseStatus::ModelMismatch,
        PoseStatus::TimeBackwards,
        PoseStatus::MarkerJump,
        PoseStatus::StampAhead,
    ];

    /// The name used in reports and CSV files.
    pub fn name(self) -> &'static str {
        match self {
            PoseStatus::Ok => "ok",
            PoseStatus::TooFewMarkers => "too_few_markers",
            PoseStatus::Degenerate => "degenerate_markers",
            PoseStatus::NonFinite => "non_finite",
            PoseStatus::FreTooHigh => "fre_too_high",
            PoseStatus::BaseMoved => "base_moved",
            PoseStatus::ModelMismatch => "model_mismatch",
            PoseStatus::TimeBackwards => "time_backwards",
            PoseStatus::MarkerJump => "marker_jump",
            PoseStatus::StampAhead => "stamp_ahead",
        }
    }

    /// The status of a wire code; unknown codes are `None`.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| *s as u32 == code)
    }

    /// What it most likely means when every pose is refused for this
    /// reason: what a user should look at.
    pub fn likely_cause(self) -> &'static str {
        match self {
            PoseStatus::Ok => "nothing is wrong",
            PoseStatus::FreTooHigh | PoseStatus::BaseMoved => {
                "the calibration's marker model or base does not match this robot, or the base moved"
            }
            PoseStatus::TooFewMarkers => {
                "the tracker does not see the markers (out of view, or the wrong tools named)"
            }
            PoseStatus::Degenerate => {
                "the markers coincide or lie on a line: a tracker fault, or the wrong markers named"
            }
            PoseStatus::NonFinite => "the tracker reports NaN or infinite coordinates",
            PoseStatus::ModelMismatch => {
                "the feed has another marker count than the calibration's marker model"
            }
            PoseStatus::TimeBackwards => "the tracker's timestamps run backwards",
            PoseStatus::MarkerJump => {
                "markers jump between samples: tracker spikes, or markers swapped"
            }
            PoseStatus::StampAhead => {
                "the tracker stamps its samples in the future: its clock is not this host's \
                 CLOCK_MONOTONIC (stamp them on arrival and give the controller the measured delay)"
            }
        }
    }
}

/// The marker frame, robot pose and measured joints of one marker sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("needle_bridge::PoseEstimate.v5")]
pub struct PoseEstimate {
    /// This stream's own sequence number (registration's publish count), so a
    /// consumer counts the poses it missed, not the samples registration skipped.
    pub seq: u64,
    /// `seq` of the marker sample this came from.
    pub source_seq: u64,
    /// Its acquisition time (ns).
    pub acquired_ns: u64,
    /// When registration published this estimate (ns).
    pub registered_ns: u64,
    /// Translation of `scanner_from_marker` (mm).
    pub scanner_from_marker_translation_mm: [f64; 3],
    /// Rotation of `scanner_from_marker` as a unit quaternion (x, y, z, w).
    pub scanner_from_marker_rotation_xyzw: [f64; 4],
    /// Measured translation t̂ (mm).
    pub measured_translation_mm: f64,
    /// Measured rotation θ̂ (rad).
    pub measured_rotation_rad: f64,
    /// Measured insertion from a tip reading (mm), where `has_insertion` is 1.
    pub measured_insertion_mm: f64,
    /// That tip reading in the robot's frame as the calibration has it
    /// (mm), where `has_insertion` is 1: what a strategy for a needle that
    /// bends learns the bend from.
    pub tip_robot_mm: [f64; 3],
    /// The target seen on the sample's confirmation image, robot frame as
    /// the calibration has it (mm), where `has_image_target` is 1: where the
    /// tissue has pushed it.
    pub image_target_robot_mm: [f64; 3],
    /// Off-axis translation of the end-effector (mm): base motion.
    pub base_offset_mm: f64,
    /// Tilt of the end-effector off the axis (rad): base motion.
    pub base_tilt_rad: f64,
    /// Fiducial registration error of the fit (mm).
    pub fre_mm: f64,
    /// A [`PoseStatus`] code.
    pub status: u32,
    /// Markers used in the fit.
    pub markers_used: u32,
    /// 1 when `measured_insertion_mm` holds a value.
    pub has_insertion: u32,
    /// 1 when `image_target_robot_mm` holds a value.
    pub has_image_target: u32,
}

impl PoseEstimate {
    /// The status, or `None` for an unknown code.
    pub fn status(&self) -> Option<PoseStatus> {
        PoseStatus::from_code(self.status)
    }

    /// The target seen on the sample's confirmation image, robot frame.
    pub fn image_target_robot(&self) -> Option<nalgebra::Point3<f64>> {
        (self.has_image_target != 0).then(|| nalgebra::Point3::from(self.image_target_robot_mm))
    }

    /// The tip reading in the robot frame, where the sample had one.
    pub fn tip_robot(&self) -> Option<nalgebra::Point3<f64>> {
        (self.has_insertion != 0).then(|| nalgebra::Point3::from(self.tip_robot_mm))
    }

    /// `scanner_from_marker` as an isometry.
    pub fn scanner_from_marker(&self) -> Isometry3<f64> {
        let [x, y, z, w] = self.scanner_from_marker_rotation_xyzw;
        Isometry3::from_parts(
            Translation3::from(self.scanner_from_marker_translation_mm),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        )
    }

    /// Stores `scanner_from_marker`.
    pub fn set_scanner_from_marker(&mut self, t: &Isometry3<f64>) {
        let v = t.translation.vector;
        let q = t.rotation.quaternion();
        self.scanner_from_marker_translation_mm = [v.x, v.y, v.z];
        self.scanner_from_marker_rotation_xyzw = [q.i, q.j, q.k, q.w];
    }

    /// An estimate with every value zero and the given status.
    pub fn empty(source: &MarkerSample, status: PoseStatus) -> Self {
        Self {
            seq: 0,
            source_seq: source.seq,
            acquired_ns: source.acquired_ns,
            registered_ns: 0,
            scanner_from_marker_translation_mm: [0.0; 3],
            scanner_from_marker_rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
            measured_translation_mm: 0.0,
            measured_rotation_rad: 0.0,
            measured_insertion_mm: 0.0,
            tip_robot_mm: [0.0; 3],
            image_target_robot_mm: [0.0; 3],
            base_offset_mm: 0.0,
            base_tilt_rad: 0.0,
            fre_mm: 0.0,
            status: status as u32,
            markers_used: 0,
            has_insertion: 0,
            has_image_target: 0,
        }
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

/// Which frame a target point is in, on the wire.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetFrameCode {
    /// Scanner coordinates.
    Scanner = 0,
    /// Robot coordinates.
    Robot = 1,
}

/// Room for a target's label on the wire (bytes of UTF-8, null-padded):
/// a Slicer markup's name has 64.
pub const TARGET_LABEL_BYTES: usize = 64;

/// What a navigation command asks of the controller.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NavigationKind {
    /// End the target in hand, drop the queue, and go to this target.
    Move = 1,
    /// Append this target to the queue.
    Queue = 2,
    /// Hold at once where the robot is, dropping every target.
    Stop = 3,
    /// Hold at once and switch the drives off: no setpoint until `Enable`.
    Emergency = 4,
    /// START_UP: drives on, and a latched drive fault cleared if the drives
    /// answer; the controller answers with a [`DriveEvent`] naming this
    /// command's `seq`.
    Enable = 5,
    /// End the target in hand, drop the queue, and put the needle into this
    /// target (the robot aligned): by the controller's needle strategy
    /// where it runs one (`[needle]`: aligned out of tissue, inserted,
    /// re-inserted where it would miss), else as [`NavigationKind::Move`].
    Insert = 6,
    /// End the target in hand, drop the queue, and draw the needle back to
    /// this point moving the insertion alone, translation and rotation held
    /// where they are: the needle is in tissue, which a sideways motion
    /// would tear.
    Withdraw = 7,
}

impl NavigationKind {
    /// The kind of a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        [
            Self::Move,
            Self::Queue,
            Self::Stop,
            Self::Emergency,
            Self::Enable,
            Self::Insert,
            Self::Withdraw,
        ]
        .into_iter()
        .find(|k| *k as u32 == code)
    }

    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            NavigationKind::Move => "move",
            NavigationKind::Queue => "queue",
            NavigationKind::Stop => "stop",
            NavigationKind::Emergency => "emergency",
            NavigationKind::Enable => "enable",
            NavigationKind::Insert => "insert",
            NavigationKind::Withdraw => "withdraw",
        }
    }
}

/// A command from the navigation (the OpenIGTLink bridge) to the controller.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("needle_bridge::NavigationCommand.v2")]
pub struct NavigationCommand {
    /// This stream's own sequence number.
    pub seq: u64,
    /// When the message that caused it was received (ns).
    pub received_ns: u64,
    /// The target point (mm), for `Move` and `Queue`.
    pub point_mm: [f64; 3],
    /// The target's id, as the controller reports it back.
    pub target_id: u32,
    /// A [`TargetFrameCode`]: the frame of `point_mm`.
    pub frame: u32,
    /// A [`NavigationKind`] code.
    pub kind: u32,
    /// The target's label (UTF-8, null-padded, cut at a character boundary).
    pub label: [u8; TARGET_LABEL_BYTES],
}

impl NavigationCommand {
    /// A command of `kind`; a target's fields zero.
    pub fn new(seq: u64, received_ns: u64, kind: NavigationKind) -> Self {
        Self {
            seq,
            received_ns,
            point_mm: [0.0; 3],
            target_id: 0,
            frame: TargetFrameCode::Robot as u32,
            kind: kind as u32,
            label: [0; TARGET_LABEL_BYTES],
        }
    }

    /// A `Move` or `Queue` of target `id` labelled `label` at `point_mm` in `frame`.
    pub fn target(
        seq: u64,
        received_ns: u64,
        kind: NavigationKind,
        id: u32,
        label: &str,
        point_mm: [f64; 3],
        frame: TargetFrameCode,
    ) -> Self {
        Self {
            point_mm,
            target_id: id,
            frame: frame as u32,
            label: text_field(label),
            ..Self::new(seq, received_ns, kind)
        }
    }

    /// The kind, or `None` for an unknown code.
    pub fn kind(&self) -> Option<NavigationKind> {
        NavigationKind::from_code(self.kind)
    }

    /// The label.
    pub fn label(&self) -> String {
        field_text(&self.label)
    }
}

/// `text` null-padded into `N` bytes, cut at a character boundary.
fn text_field<const N: usize>(text: &str) -> [u8; N] {
    let mut bytes = [0u8; N];
    let mut end = text.len().min(N);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
    bytes
}

/// The text of a null-padded field (invalid UTF-8 replaced).
fn field_text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// How a target ended, as the controller reports it.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetOutcome {
    /// Outside the workspace (or on the axis): no setpoint was sent for it.
    Refused = 1,
    /// On target for the dwell.
    Converged = 2,
    /// Timed out, or the run stopped, before it converged.
    NotConverged = 3,
}

impl TargetOutcome {
    /// The outcome of a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        [Self::Refused, Self::Converged, Self::NotConverged]
            .into_iter()
            .find(|s| *s as u32 == code)
    }
}

/// Room for a target event's reason text (bytes of UTF-8, null-padded).
pub const TARGET_REASON_BYTES: usize = 120;

/// A target's end, controller → whoever shows it (the OpenIGTLink bridge).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("needle_bridge::TargetEvent.v1")]
pub struct TargetEvent {
    /// This stream's own sequence number.
    pub seq: u64,
    /// When the controller decided (ns).
    pub decided_ns: u64,
    /// The target, in scanner coordinates (mm).
    pub target_scanner_mm: [f64; 3],
    /// The target's id.
    pub target_id: u32,
    /// A [`TargetOutcome`] code.
    pub outcome: u32,
    /// Why, for a refusal; otherwise what the controller noted of how it
    /// ended, if anything (a needle strategy's insertion: `insertion 1 of
    /// 3: predicted miss 1.40 mm, drawn back`). UTF-8, null-padded, cut at
    /// a character boundary.
    pub reason: [u8; TARGET_REASON_BYTES],
}

impl TargetEvent {
    /// An event with `reason` cut to fit.
    pub fn new(
        seq: u64,
        decided_ns: u64,
        target_id: u32,
        target_scanner_mm: [f64; 3],
        outcome: TargetOutcome,
        reason: &str,
    ) -> Self {
        Self {
            seq,
            decided_ns,
            target_scanner_mm,
            target_id,
            outcome: outcome as u32,
            reason: text_field(reason),
        }
    }

    /// The outcome, or `None` for an unknown code.
    pub fn outcome(&self) -> Option<TargetOutcome> {
        TargetOutcome::from_code(self.outcome)
    }

    /// The reason text (lossy if a peer wrote bad bytes).
    pub fn reason(&self) -> String {
        field_text(&self.reason)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorded_joints_survive_the_wire() {
        let m = MarkerSample::new(
            9,
            12345,
            777,
            &[Some(Point3::new(1.0, 2.0, 3.0)), None],
            Some(Point3::new(7.0, 8.0, 9.0)),
            [Some(3.0), None, Some(40.0)],
        )
        .unwrap();
        assert_eq!(m.acquired_ns, 777);
        assert_eq!(m.source_t_ns, 12345);
        assert_eq!(m.recorded_joints(), [Some(3.0), None, Some(40.0)]);
        assert_eq!(
            m.markers().collect::<Vec<_>>(),
            [Some(Point3::new(1.0, 2.0, 3.0)), None]
        );
        assert_eq!(m.tip(), Some(Point3::new(7.0, 8.0, 9.0)));
    }

    #[test]
    fn seventeen_markers_do_not_fit() {
        let err = MarkerSample::new(1, 0, 0, &[None; 17], None, [None; 3]).unwrap_err();
        assert_eq!(err.markers, 17);
    }

    #[test]
    fn pose_round_trips_its_isometry() {
        let t = Isometry3::new(
            nalgebra::Vector3::new(1.0, 2.0, 3.0),
            nalgebra::Vector3::new(0.3, -0.2, 0.1),
        );
        let mut p = PoseEstimate::empty(
            &MarkerSample::new(0, 0, 0, &[None; 3], None, [None; 3]).unwrap(),
            PoseStatus::Ok,
        );
        p.set_scanner_from_marker(&t);
        assert!((p.scanner_from_marker().to_homogeneous() - t.to_homogeneous()).amax() < 1e-12);
        for s in PoseStatus::ALL {
            assert_eq!(PoseStatus::from_code(s as u32), Some(s));
        }
    }

    #[test]
    fn payloads_are_fixed_size() {
        // Sizes are part of the wire contract: a change here is a new type name.
        assert_eq!(
            std::mem::size_of::<MarkerSample>(),
            8 * 4 + 16 * 3 * 8 + 24 + 24 + 24 + 8
        );
        assert_eq!(std::mem::size_of::<JointState>(), 8 * 3 + 24 + 8 + 8 + 24);
        assert_eq!(
            std::mem::size_of::<PoseEstimate>(),
            8 * 4 + 24 + 32 + 8 * 6 + 24 + 24 + 16
        );
        assert_eq!(
            std::mem::size_of::<JointSetpoint>(),
            8 * 6 + 24 + 24 + 24 + 8 + 8
        );
        assert_eq!(std::mem::size_of::<TargetEvent>(), 16 + 24 + 8 + 120);
        let e = TargetEvent::new(1, 2, 3, [0.0; 3], TargetOutcome::Refused, &"é".repeat(100));
        assert_eq!(e.reason(), "é".repeat(60));
        assert_eq!(e.outcome(), Some(TargetOutcome::Refused));
        assert_eq!(
            std::mem::size_of::<NavigationCommand>(),
            16 + 24 + 12 + TARGET_LABEL_BYTES + 4
        );
        let c = NavigationCommand::target(
            1,
            2,
            NavigationKind::Queue,
            7,
            "apex-left",
            [1.0, 2.0, 3.0],
            TargetFrameCode::Scanner,
        );
        assert_eq!(c.label(), "apex-left");
        assert_eq!(c.kind(), Some(NavigationKind::Queue));
        for code in 1..=5 {
            assert_eq!(
                NavigationKind::from_code(code).map(|k| k as u32),
                Some(code)
            );
        }
        assert_eq!(NavigationKind::from_code(0), None);
        for code in 0..=6 {
            assert_eq!(
                SetpointStatus::from_code(code).map(|s| s as u32),
                Some(code)
            );
        }
        assert_eq!(
            std::mem::size_of::<DriveEvent>(),
            24 + 16 + TARGET_REASON_BYTES
        );
        let d = DriveEvent::new(
            1,
            2,
            None,
            DriveState::Fault,
            DriveFault::Stall,
            Some(2),
            "insertion: stall",
        );
        assert_eq!(d.answers(), None);
        assert_eq!(
            DriveEvent::new(1, 2, Some(0), DriveState::Ready, DriveFault::None, None, "").answers(),
            Some(0)
        );
        assert_eq!(
            (d.state(), d.fault(), d.joint(), d.text().as_str()),
            (
                Some(DriveState::Fault),
                Some(DriveFault::Stall),
                Some(2),
                "insertion: stall"
            )
        );
        for f in DriveFault::ALL {
            assert_eq!(DriveFault::from_code(f as u32), Some(f));
        }
        let mut j = JointState::new(0, 0, [0.0; 3]);
        j.drive_flags = JointState::not_ready_flag(1) | JointState::limit_flag(2);
        assert!(j.not_ready(1) && !j.not_ready(2) && j.limit_tripped(2) && !j.limit_tripped(1));
    }
}
