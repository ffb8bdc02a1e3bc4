//! What the loop shows the ROS graph, decided without I/O: the shell hands
//! [`RosView`] the loop's samples with the time, and publishes what it
//! returns.
//!
//! - `/joint_states` from the encoder readings, at most one per
//!   `joint_interval_ns` (the freshest; the rest count as superseded), in
//!   joint space: each reading corrected by the bias the controller
//!   measured against tracking ([`JointBelief`]), the loop's best belief of
//!   where the needle is; with `/tf`'s `robot_base → needle_tip` and
//!   `/end_effector_pose` from the same joints, so a URDF tool's tip of the
//!   one is the other;
//! - `/tf`'s `scanner → robot_base` with each usable pose, stamped with its
//!   markers' acquisition;
//! - `/needle_bridge/targets` when a target starts or ends;
//! - `/diagnostics` once a second: tracking, the drives, the hops, the
//!   accounting.
//!
//! Every reading and pose handed in is counted: published (processed),
//! superseded, rejected with its reason, or lost (gaps in `seq`).

use std::collections::BTreeMap;

use nalgebra::Isometry3;
use robot_model::{ExitAngle, Joints, needle_frame};
use shared_types::stats::{Latency, SampleCounts};
use shared_types::wire::{
    DriveEvent, DriveState, JointSetpoint, JointState as Encoders, MarkerSample, PoseEstimate,
    PoseStatus, TargetEvent, TargetOutcome,
};
use transport::sequenced::SequencedInput;

use crate::frames::{JOINT_NAMES, M_PER_MM, RosClock, name, point_m, pose_m, stamped};
use crate::msg::{ColorRgba, Header, JointState, Pose, PoseArray, PoseStamped, TfMessage, Vector3};

mod belief;
mod status;

pub use belief::JointBelief;

/// Hop names of the bridge's diagnostics and stats.
pub mod hop {
    /// Encoder acquisition → `/joint_states` handed to DDS.
    pub const ENCODERS_TO_ROS: &str = "encoders_to_ros";
    /// Pose published by registration → `/tf` handed to DDS.
    pub const POSE_TO_ROS: &str = "pose_to_ros";
}

/// The bag's topic of the marker samples.
pub const MARKERS_TOPIC: &str = "/needle_bridge/markers";

/// How the readings handed to [`RosView::on_joint_states`] came.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// They woke the bridge.
    Fresh,
    /// They piled up while the bridge slept until its next slot.
    Backlog,
}

/// How long a reading that waited for a fresher one is held at most before
/// it is published anyway (ns): a driver that publishes slower than the
/// slot, or a stream that stopped, still shows its last reading.
pub const LINGER_NS: u64 = 5_000_000;

/// How the view paces what it publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewConfig {
    /// Least time between two `/joint_states` (ns).
    pub joint_interval_ns: u64,
    /// No usable pose for this long is stale tracking (ns).
    pub stale_after_ns: u64,
    /// How often `/diagnostics` goes out (ns); and at once when the
    /// encoders go stale or come back.
    pub diagnostics_every_ns: u64,
    /// No encoder reading for this long is a stale driver (ns): the
    /// controller holds (`servo.encoder_stale_ms`).
    pub encoders_stale_after_ns: u64,
}

/// A reading's messages: `/joint_states`, its `/tf` and `/end_effector_pose`.
#[derive(Debug, Clone, PartialEq)]
pub struct JointOutputs {
    /// `/joint_states`.
    pub joint_state: JointState,
    /// `/tf`: `robot_base → needle_tip`.
    pub tf: TfMessage,
    /// `/end_effector_pose`: the needle tip in `scanner`.
    pub end_effector: PoseStamped,
    /// The reading's acquisition (ns, monotonic).
    pub acquired_ns: u64,
}

/// What became of a target, as `/needle_bridge/targets` colours it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetState {
    /// The controller is on it.
    InHand,
    /// Reached.
    Converged,
    /// Ended before it was reached.
    NotConverged,
    /// Out of reach: no setpoint was sent.
    Refused,
}

impl TargetState {
    fn name(self) -> &'static str {
        match self {
            TargetState::InHand => "in hand",
            TargetState::Converged => "converged",
            TargetState::NotConverged => "not converged",
            TargetState::Refused => "refused",
        }
    }

    fn color(self) -> ColorRgba {
        let (r, g, b) = match self {
            TargetState::InHand => (1.0, 0.85, 0.0),
            TargetState::Converged => (0.1, 0.8, 0.2),
            TargetState::NotConverged => (1.0, 0.5, 0.0),
            TargetState::Refused => (0.9, 0.1, 0.1),
        };
        ColorRgba { r, g, b, a: 1.0 }
    }
}

#[derive(Debug, Clone, PartialEq)]
struct ShownTarget {
    scanner_mm: [f64; 3],
    state: TargetState,
    note: String,
}

/// The view's state.
#[derive(Debug)]
pub struct RosView {
    config: ViewConfig,
    clock: RosClock,
    scanner_from_robot: Isometry3<f64>,
    exit_angle: ExitAngle,
    joint_input: SequencedInput,
    /// What became of the encoder readings.
    pub joint_counts: SampleCounts,
    pose_input: SequencedInput,
    /// What became of the poses.
    pub pose_counts: SampleCounts,
    last_joint_sent_ns: Option<u64>,
    /// The freshest reading not yet published, and when it was taken.
    pending_joints: Option<(Encoders, u64)>,
    /// The encoders corrected by the controller's measured bias.
    belief: JointBelief,
    last_usable_pose_ns: Option<u64>,
    /// When the last `scanner → robot_base` went out (registration's stamp).
    last_pose_tf_ns: Option<u64>,
    last_pose_status: Option<PoseStatus>,
    last_diagnostics_ns: Option<u64>,
    /// When the last encoder reading arrived.
    last_reading_ns: Option<u64>,
    /// Whether the last `/diagnostics` showed the encoders stale.
    stale_encoders_shown: bool,
    targets: BTreeMap<u32, ShownTarget>,
    targets_changed: bool,
    drives: Option<String>,
    encoder_flags: u32,
    markers_to_pose: Latency,
    pose_to_setpoint: Latency,
    /// Encoder acquisition → published, as the shell measured it.
    pub encoders_to_ros: Latency,
    /// Pose published → `/tf` published, as the shell measured it.
    pub pose_to_ros: Latency,
}

impl RosView {
    /// A view of the calibrated robot.
    pub fn new(
        config: ViewConfig,
        clock: RosClock,
        scanner_from_robot: Isometry3<f64>,
        exit_angle: ExitAngle,
    ) -> Self {
        Self {
            config,
            clock,
            scanner_from_robot,
            exit_angle,
            joint_input: SequencedInput::default(),
            joint_counts: SampleCounts::default(),
            pose_input: SequencedInput::default(),
            pose_counts: SampleCounts::default(),
            last_joint_sent_ns: None,
            pending_joints: None,
            belief: JointBelief::default(),
            last_usable_pose_ns: None,
            last_pose_tf_ns: None,
            last_pose_status: None,
            last_diagnostics_ns: None,
            last_reading_ns: None,
            stale_encoders_shown: false,
            targets: BTreeMap::new(),
            targets_changed: false,
            drives: None,
            encoder_flags: 0,
            markers_to_pose: Latency::default(),
            pose_to_setpoint: Latency::default(),
            encoders_to_ros: Latency::default(),
            pose_to_ros: Latency::default(),
        }
    }

    /// The clock stamps are converted with, replaced when the system clock
    /// was stepped.
    pub fn set_clock(&mut self, clock: RosClock) {
        self.clock = clock;
    }

    /// The clock stamps are converted with.
    pub fn clock(&self) -> RosClock {
        self.clock
    }

    /// A new encoder stream (a restarted feed): its numbering starts afresh.
    pub fn new_joint_stream(&mut self) {
        self.joint_input.restart();
    }

    /// A new pose stream (a restarted registration).
    pub fn new_pose_stream(&mut self) {
        self.pose_input.restart();
    }

    /// When the next `/joint_states` may go out (ns), if one has.
    pub fn next_joint_slot_ns(&self) -> Option<u64> {
        self.last_joint_sent_ns
            .map(|t| t.saturating_add(self.config.joint_interval_ns))
    }

    /// The readings drained since the last call, which came as `arrival`
    /// says: the messages of the reading to publish, if one is due.
    ///
    /// A reading that woke the bridge in an open slot goes out at once. One
    /// that waited while the bridge slept waits on for a fresher one (or
    /// `LINGER_NS`, for a driver slower than the slot): so what goes out
    /// is as fresh as the stream allows, not a millisecond old.
    pub fn on_joint_states(
        &mut self,
        drained: &[Encoders],
        arrival: Arrival,
        now_ns: u64,
    ) -> Option<JointOutputs> {
        if !drained.is_empty() {
            self.last_reading_ns = Some(now_ns);
        }
        for r in drained {
            self.belief.on_reading(r);
        }
        if let Some(reading) = self.joint_input.freshest(drained, &mut self.joint_counts) {
            self.encoder_flags = reading.drive_flags;
            if reading.known_mask & Encoders::ALL_KNOWN != Encoders::ALL_KNOWN {
                self.joint_counts.reject("a_joint_not_read");
            } else if reading.joints.iter().any(|v| !v.is_finite()) {
                self.joint_counts.reject("not_finite");
            } else if self.pending_joints.replace((reading, now_ns)).is_some() {
                self.joint_counts.superseded += 1;
            }
        }
        let (_, pending_since_ns) = self.pending_joints?;
        let slot_open = self.next_joint_slot_ns().is_none_or(|slot| now_ns >= slot);
        let due = match arrival {
            Arrival::Fresh => !drained.is_empty(),
            Arrival::Backlog => false,
        } || now_ns.saturating_sub(pending_since_ns) >= LINGER_NS;
        if !(slot_open && due) {
            return None;
        }
        let (reading, _) = self.pending_joints.take()?;
        self.joint_counts.processed += 1;
        self.last_joint_sent_ns = Some(now_ns);
        Some(self.joint_outputs(&reading))
    }

    /// The run ends: a reading still waiting for its slot was overtaken by
    /// the end.
    pub fn finish(&mut self) {
        if self.pending_joints.take().is_some() {
            self.joint_counts.superseded += 1;
        }
    }

    fn joint_outputs(&self, reading: &Encoders) -> JointOutputs {
        let [t, r, l] = self.belief.joints(reading.joints);
        let stamp = self.clock.stamp(reading.acquired_ns);
        let robot_from_tip = needle_frame(
            &Joints {
                translation_mm: t,
                rotation_rad: r,
                insertion_mm: l,
            },
            self.exit_angle,
        );
        JointOutputs {
            joint_state: JointState {
                header: Header {
                    stamp,
                    frame_id: String::new(),
                },
                name: JOINT_NAMES.iter().map(|n| (*n).to_string()).collect(),
                position: vec![t * M_PER_MM, r, l * M_PER_MM],
                velocity: Vec::new(),
                effort: Vec::new(),
            },
            tf: TfMessage {
                transforms: vec![stamped(
                    name::ROBOT_BASE,
                    name::NEEDLE_TIP,
                    &robot_from_tip,
                    stamp,
                )],
            },
            end_effector: PoseStamped {
                header: Header {
                    stamp,
                    frame_id: name::SCANNER.into(),
                },
                pose: pose_m(&(self.scanner_from_robot * robot_from_tip)),
            },
            acquired_ns: reading.acquired_ns,
        }
    }

    /// A marker sample as geometry_msgs/PoseArray in `scanner`, stamped with
    /// its acquisition: marker `i` is pose `i` (NaN where it was not seen),
    /// orientation the identity (a marker is a point).
    pub fn markers(&self, sample: &MarkerSample) -> PoseArray {
        PoseArray {
            header: Header {
                stamp: self.clock.stamp(sample.acquired_ns),
                frame_id: name::SCANNER.into(),
            },
            poses: sample
                .markers()
                .map(|m| Pose {
                    position: m.map_or(
                        Vector3 {
                            x: f64::NAN,
                            y: f64::NAN,
                            z: f64::NAN,
                        },
                        |p| point_m(&p),
                    ),
                    ..Pose::default()
                })
                .collect(),
        }
    }

    /// The poses drained since the last call: `scanner → robot_base` of the
    /// freshest usable one, with the registration of the robot, stamped
    /// with its markers' acquisition; at most one per `joint_interval_ns`
    /// of registration's publishing (on two cores each DDS write wakes a
    /// thread, and 500 a second of a constant transform cost the loop).
    pub fn on_poses(&mut self, drained: &[PoseEstimate]) -> Option<(TfMessage, PoseEstimate)> {
        let pose = self.pose_input.freshest(drained, &mut self.pose_counts)?;
        self.markers_to_pose
            .record_between(pose.acquired_ns, pose.registered_ns);
        self.last_pose_status = pose.status();
        self.pose_counts.count_pose(pose.status());
        if pose.status() != Some(PoseStatus::Ok) {
            return None;
        }
        self.last_usable_pose_ns = Some(pose.acquired_ns);
        // The registration is constant: at most one a slot, as the joints.
        if self
            .last_pose_tf_ns
            .is_some_and(|t| pose.registered_ns.saturating_sub(t) < self.config.joint_interval_ns)
        {
            return None;
        }
        self.last_pose_tf_ns = Some(pose.registered_ns);
        let tf = TfMessage {
            transforms: vec![stamped(
                name::SCANNER,
                name::ROBOT_BASE,
                &self.scanner_from_robot,
                self.clock.stamp(pose.acquired_ns),
            )],
        };
        Some((tf, pose))
    }

    /// The setpoints drained since the last call: the target in hand, and
    /// the bias each measured.
    pub fn on_setpoints(&mut self, drained: &[JointSetpoint]) {
        for s in drained {
            self.belief.on_setpoint(s);
        }
        for s in drained.iter().filter(|s| s.registered_ns != 0) {
            self.pose_to_setpoint
                .record_between(s.registered_ns, s.commanded_ns);
        }
        let Some(s) = drained.last() else {
            return;
        };
        if s.target_id == 0 || self.targets.contains_key(&s.target_id) {
            return;
        }
        self.targets.insert(
            s.target_id,
            ShownTarget {
                scanner_mm: s.target_scanner_mm,
                state: TargetState::InHand,
                note: String::new(),
            },
        );
        self.targets_changed = true;
    }

    /// A target ended.
    pub fn on_target_event(&mut self, event: &TargetEvent) {
        let state = match event.outcome() {
            Some(TargetOutcome::Converged) => TargetState::Converged,
            Some(TargetOutcome::NotConverged) => TargetState::NotConverged,
            Some(TargetOutcome::Refused) => TargetState::Refused,
            None => return,
        };
        self.targets.insert(
            event.target_id,
            ShownTarget {
                scanner_mm: event.target_scanner_mm,
                state,
                note: event.reason(),
            },
        );
        self.targets_changed = true;
    }

    /// The drives' state changed.
    pub fn on_drive_event(&mut self, event: &DriveEvent) {
        self.drives = match event.state() {
            // Stale drives are the view's own to judge (`/diagnostics`
            // STALE from the readings' age), not a fault.
            Some(DriveState::Ready | DriveState::Stale) => None,
            _ => Some(event.text()),
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{DiagnosticArray, DiagnosticStatus};
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, UnitQuaternion, Vector3 as V3};
    use robot_model::forward;

    const MS: u64 = 1_000_000;

    fn view() -> RosView {
        RosView::new(
            ViewConfig {
                joint_interval_ns: 10 * MS,
                stale_after_ns: 200 * MS,
                diagnostics_every_ns: 1_000 * MS,
                encoders_stale_after_ns: 50 * MS,
            },
            RosClock {
                wall_minus_monotonic_ns: 1_700_000_000_000_000_000,
            },
            Isometry3::from_parts(
                Translation3::new(10.0, -40.0, 25.0),
                UnitQuaternion::from_axis_angle(&V3::x_axis(), 0.3),
            ),
            ExitAngle::from_degrees(45.0).expect("an exit angle"),
        )
    }

    fn reading(seq: u64, at_ns: u64) -> Encoders {
        Encoders::new(seq, at_ns, [12.0, 0.2, 30.0 + seq as f64 * 0.01])
    }

    #[test]
    fn a_reading_goes_out_in_metres_with_its_tip_through_the_same_kinematics() {
        let mut v = view();
        let r = reading(1, 5 * MS);
        let out = v
            .on_joint_states(&[r], Arrival::Fresh, 5 * MS)
            .expect("published");
        assert_eq!(out.joint_state.name, JOINT_NAMES);
        assert_relative_eq!(out.joint_state.position[0], 0.012);
        assert_relative_eq!(out.joint_state.position[1], 0.2);
        assert_relative_eq!(out.joint_state.position[2], r.joints[2] * 1e-3);
        assert_eq!(out.joint_state.header.stamp, v.clock().stamp(5 * MS));
        let q = Joints {
            translation_mm: 12.0,
            rotation_rad: 0.2,
            insertion_mm: r.joints[2],
        };
        let tip = forward(&q, v.exit_angle);
        let t = &out.tf.transforms[0];
        assert_eq!(
            (t.header.frame_id.as_str(), t.child_frame_id.as_str()),
            ("robot_base", "needle_tip")
        );
        assert_relative_eq!(point_mm(&t.transform.translation), tip, epsilon = 1e-9);
        let scanner = v.scanner_from_robot * tip;
        assert_eq!(out.end_effector.header.frame_id, "scanner");
        assert_relative_eq!(
            point_mm(&out.end_effector.pose.position),
            scanner,
            epsilon = 1e-9
        );
    }

    use crate::frames::point_mm;

    #[test]
    fn readings_between_slots_wait_for_a_fresh_one_and_every_one_is_counted() {
        let mut v = view();
        assert!(
            v.on_joint_states(&[reading(1, 0)], Arrival::Fresh, 0)
                .is_some()
        );
        // Inside the slot: held, each newer one overtaking the last.
        assert!(
            v.on_joint_states(&[reading(2, MS)], Arrival::Fresh, MS)
                .is_none()
        );
        // Slept to the slot: the backlog waits for a fresher reading.
        let backlog = [reading(3, 8 * MS), reading(4, 9 * MS)];
        assert!(
            v.on_joint_states(&backlog, Arrival::Backlog, 10 * MS)
                .is_none()
        );
        let fresh = v
            .on_joint_states(&[reading(5, 11 * MS)], Arrival::Fresh, 11 * MS)
            .expect("the fresh one");
        assert_eq!(fresh.acquired_ns, 11 * MS);
        // A stream that stops: its last reading goes out after the linger.
        assert!(
            v.on_joint_states(&[reading(6, 15 * MS)], Arrival::Backlog, 21 * MS)
                .is_none()
        );
        let last = v
            .on_joint_states(&[], Arrival::Fresh, 21 * MS + LINGER_NS)
            .expect("the last one");
        assert_eq!(last.acquired_ns, 15 * MS);
        // A gap and a reading that misses a joint.
        let mut half = reading(9, 40 * MS);
        half.known_mask = 0b011;
        assert!(
            v.on_joint_states(&[half], Arrival::Fresh, 40 * MS)
                .is_none()
        );
        v.finish();
        let c = &v.joint_counts;
        assert_eq!(c.processed, 3);
        assert_eq!(c.superseded, 3);
        assert_eq!(c.lost, 2);
        assert_eq!(c.rejected.get("a_joint_not_read"), Some(&1));
        assert_eq!(c.total(), 9);
    }

    fn pose(seq: u64, at_ns: u64, status: PoseStatus) -> PoseEstimate {
        let sample = shared_types::wire::MarkerSample::new(seq, at_ns, at_ns, &[], None, [None; 3])
            .expect("a sample");
        let mut p = PoseEstimate::empty(&sample, status);
        p.seq = seq;
        p.registered_ns = at_ns + 20_000;
        p
    }

    #[test]
    fn a_usable_pose_gives_the_registration_and_stale_tracking_says_why() {
        let mut v = view();
        assert_eq!(v.tracking(0), Err("no pose yet".into()));
        assert!(v.on_poses(&[pose(1, MS, PoseStatus::FreTooHigh)]).is_none());
        assert!(v.tracking(2 * MS).unwrap_err().contains("fre_too_high"));
        let (tf, _) = v
            .on_poses(&[pose(2, 3 * MS, PoseStatus::Ok)])
            .expect("published");
        let t = &tf.transforms[0];
        assert_eq!(
            (t.header.frame_id.as_str(), t.child_frame_id.as_str()),
            ("scanner", "robot_base")
        );
        assert_eq!(t.header.stamp, v.clock().stamp(3 * MS));
        assert_eq!(
            t.transform,
            crate::frames::transform_m(&v.scanner_from_robot)
        );
        // Within the slot: tracking counts it, /tf does not repeat it.
        assert!(v.on_poses(&[pose(3, 4 * MS, PoseStatus::Ok)]).is_none());
        assert!(v.on_poses(&[pose(4, 13 * MS, PoseStatus::Ok)]).is_some());
        assert_eq!(v.tracking(100 * MS), Ok(()));
        let stale = v.tracking(300 * MS).unwrap_err();
        assert!(
            stale.starts_with("stale: no usable pose for 287 ms (last: ok)"),
            "{stale}"
        );
        let d = v.diagnostics(300 * MS);
        assert_eq!(d.status[0].level, crate::msg::DiagnosticStatus::ERROR);
        assert_eq!(d.status[0].message, stale);
        assert_eq!(v.pose_counts.processed, 3);
        assert_eq!(v.pose_counts.rejected.get("fre_too_high"), Some(&1));
    }

    #[test]
    fn diagnostics_go_out_once_per_interval() {
        let mut v = view();
        assert!(v.diagnostics_if_due(0).is_some());
        assert!(v.diagnostics_if_due(999 * MS).is_none());
        assert!(v.diagnostics_if_due(1_000 * MS).is_some());
    }

    #[test]
    fn a_driver_that_stops_is_told_at_once_and_again_when_it_comes_back() {
        let mut v = view();
        let drives = |d: &DiagnosticArray| (d.status[1].level, d.status[1].message.clone());
        v.on_joint_states(&[reading(1, 0)], Arrival::Fresh, 0);
        assert_eq!(
            drives(&v.diagnostics_if_due(0).expect("first")).0,
            DiagnosticStatus::OK
        );
        assert!(v.diagnostics_if_due(50 * MS).is_none(), "not stale yet");
        // Stale: out at once, not at the next second; said once.
        let (level, why) = drives(&v.diagnostics_if_due(60 * MS).expect("stale"));
        assert_eq!(level, DiagnosticStatus::STALE);
        assert_eq!(why, "stale: no encoder reading for 60 ms");
        assert!(v.diagnostics_if_due(70 * MS).is_none());
        v.on_joint_states(&[reading(2, 80 * MS)], Arrival::Fresh, 80 * MS);
        assert_eq!(
            drives(&v.diagnostics_if_due(80 * MS).expect("back")).0,
            DiagnosticStatus::OK
        );
    }

    #[test]
    fn a_target_shows_in_hand_then_as_it_ended() {
        let mut v = view();
        assert!(v.targets_if_changed(0).is_none());
        let setpoint = JointSetpoint {
            seq: 1,
            source_seq: 1,
            acquired_ns: 0,
            registered_ns: MS,
            encoders_ns: 0,
            commanded_ns: MS + 15_000,
            joints: [0.0; 3],
            predicted_joints: [0.0; 3],
            target_scanner_mm: [1.0, 2.0, 3.0],
            predicted_tip_error_mm: 1.0,
            target_id: 7,
            status: 0,
        };
        v.on_setpoints(&[setpoint]);
        let shown = v.targets_if_changed(MS).expect("a new target");
        assert_eq!(shown.markers.len(), 2);
        assert_eq!(shown.markers[1].text, "target 7: in hand");
        assert_relative_eq!(shown.markers[0].pose.position.z, 0.003);
        v.on_setpoints(&[setpoint]);
        assert!(v.targets_if_changed(2 * MS).is_none());
        v.on_target_event(&TargetEvent::new(
            1,
            3 * MS,
            7,
            [1.0, 2.0, 3.0],
            TargetOutcome::Converged,
            "",
        ));
        let shown = v.targets_if_changed(3 * MS).expect("an ended target");
        assert_eq!(shown.markers[1].text, "target 7: converged");
        assert_eq!(shown.markers[0].color, TargetState::Converged.color());
    }
}
