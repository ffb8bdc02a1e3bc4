//! What the tracker sees and the registration makes of it: the markers'
//! sample and the robot's pose.

use super::*;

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
