//! Per-sample pose: markers → marker frame → robot pose and measured joints
//! (design §5), with the gates that refuse what cannot be trusted.

use formats::calibration::Calibration;
use nalgebra::{Isometry3, Point3, Vector3};
use robot_model::{MeasuredJoints, RegistrationConfig, measured_joints};
use shared_types::wire::{MarkerSample, PoseEstimate, PoseStatus};

use crate::frame::{FrameError, fit_rigid};

/// A usable (or gated) estimate of the robot's state from one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// The marker frame in scanner coordinates.
    pub scanner_from_marker: Isometry3<f64>,
    /// Fiducial registration error of the fit (mm).
    pub fre_mm: f64,
    /// Markers used.
    pub markers_used: usize,
    /// Measured translation and rotation, and the base-motion residual.
    pub measured: MeasuredJoints,
    /// Insertion measured from a tip reading (mm), when the sample has one.
    pub measured_insertion_mm: Option<f64>,
    /// That tip reading in the robot frame (mm).
    pub tip_robot: Option<Point3<f64>>,
}

/// What registration makes of one sample: a status, and the pose where a fit
/// exists (also for a fit refused by a gate, so the report can show why).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// `Ok`, or why the sample cannot be used.
    pub status: PoseStatus,
    /// The fit, where there is one.
    pub pose: Option<Pose>,
}

/// Turns marker samples into poses with a calibration and the gates.
#[derive(Debug, Clone)]
pub struct PoseEstimator {
    model: Vec<Point3<f64>>,
    robot_from_scanner: Isometry3<f64>,
    marker_home_from_robot: Isometry3<f64>,
    needle_home: Vector3<f64>,
    gates: RegistrationConfig,
}

impl PoseEstimator {
    /// An estimator for a calibrated robot.
    pub fn new(calibration: &Calibration, gates: RegistrationConfig) -> Self {
        let a = calibration.exit_angle_rad;
        Self {
            model: calibration.marker_model_mm.clone(),
            robot_from_scanner: calibration.robot_from_scanner(),
            marker_home_from_robot: calibration.robot_from_marker_home.inverse(),
            needle_home: Vector3::new(-a.sin(), 0.0, a.cos()),
            gates,
        }
    }

    /// The estimate for markers (scanner frame, `None` where not seen) and an
    /// optional tip reading.
    pub fn estimate(&self, markers: &[Option<Point3<f64>>], tip: Option<Point3<f64>>) -> Estimate {
        let refused = |status| Estimate { status, pose: None };
        let fit = match fit_rigid(&self.model, markers) {
            Ok(fit) => fit,
            Err(FrameError::TooFewMarkers { .. }) => return refused(PoseStatus::TooFewMarkers),
            Err(FrameError::NonFinite { .. }) => return refused(PoseStatus::NonFinite),
            Err(FrameError::Coincident { .. } | FrameError::Collinear { .. }) => {
                return refused(PoseStatus::Degenerate);
            }
            Err(FrameError::CountMismatch { .. }) => return refused(PoseStatus::ModelMismatch),
        };
        // E = robot_from_scanner · scanner_from_marker(now) · marker_from_robot_home
        let end_effector =
            self.robot_from_scanner * fit.scanner_from_marker * self.marker_home_from_robot;
        let measured = measured_joints(&end_effector);
        let tip_robot = tip
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .map(|tip| self.robot_from_scanner * tip);
        let measured_insertion_mm = tip_robot.map(|tip_robot| {
            let exit_point = Point3::new(0.0, 0.0, measured.translation_mm);
            let needle =
                nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), measured.rotation_rad)
                    * self.needle_home;
            (tip_robot - exit_point).dot(&needle)
        });
        let pose = Pose {
            scanner_from_marker: fit.scanner_from_marker,
            fre_mm: fit.fre_mm,
            markers_used: fit.markers_used,
            measured,
            measured_insertion_mm,
            tip_robot,
        };
        let g = &self.gates;
        let status = if fit.fre_mm > g.max_fre_mm {
            PoseStatus::FreTooHigh
        } else if measured.base_offset_mm > g.max_base_offset_mm
            || measured.base_tilt_rad.to_degrees() > g.max_base_tilt_deg
        {
            PoseStatus::BaseMoved
        } else {
            PoseStatus::Ok
        };
        Estimate {
            status,
            pose: Some(pose),
        }
    }

    /// The estimate for a wire sample, as a wire payload stamped `registered_ns`.
    pub fn estimate_sample(&self, sample: &MarkerSample, registered_ns: u64) -> PoseEstimate {
        // On the stack: this runs for every sample and allocates nothing.
        let mut markers = [None; shared_types::MAX_MARKERS];
        let mut count = 0;
        for (slot, m) in markers.iter_mut().zip(sample.markers()) {
            *slot = m;
            count += 1;
        }
        let estimate = self.estimate(&markers[..count], sample.tip());
        let mut out = to_wire(sample, &estimate, registered_ns);
        if let Some(target) = sample
            .image_target()
            .filter(|p| p.iter().all(|v| v.is_finite()))
        {
            out.image_target_robot_mm = (self.robot_from_scanner * target).coords.into();
            out.has_image_target = 1;
        }
        out
    }
}

/// A sample stream's registration: the stream gates, then the estimate.
#[derive(Debug, Clone)]
pub struct Registrar {
    estimator: PoseEstimator,
    gate: crate::StreamGate,
}

impl Registrar {
    /// Registration of one stream of samples.
    pub fn new(calibration: &Calibration, gates: RegistrationConfig) -> Self {
        Self {
            gate: crate::StreamGate::new(&gates),
            estimator: PoseEstimator::new(calibration, gates),
        }
    }

    /// The stream starts again (its source was restarted): time order and
    /// the jump gate's reference are forgotten.
    pub fn new_stream(&mut self) {
        self.gate = crate::StreamGate::new_like(&self.gate);
    }

    /// The pose of the next sample of the stream, which arrived at
    /// `arrived_ns` on this host's clock (`None` offline, where there is no
    /// arrival to compare its stamp with): a gate's status with no fit, or
    /// the estimate (a usable one becomes the jump gate's reference). The
    /// caller stamps `registered_ns`.
    pub fn register(&mut self, sample: &MarkerSample, arrived_ns: Option<u64>) -> PoseEstimate {
        if arrived_ns.is_some_and(|now| sample.acquired_ns > now) {
            return PoseEstimate::empty(sample, PoseStatus::StampAhead);
        }
        if let Some(status) = self.gate.check_time(sample) {
            return PoseEstimate::empty(sample, status);
        }
        let mut pose = self.estimator.estimate_sample(sample, 0);
        let fitted = matches!(
            pose.status(),
            Some(PoseStatus::Ok | PoseStatus::FreTooHigh | PoseStatus::BaseMoved)
        );
        if fitted && self.gate.jumped(sample) {
            pose.status = PoseStatus::MarkerJump as u32;
        }
        if pose.status() == Some(PoseStatus::Ok) {
            self.gate.accept(sample);
        }
        pose
    }
}

/// The wire payload of an estimate.
pub fn to_wire(sample: &MarkerSample, estimate: &Estimate, registered_ns: u64) -> PoseEstimate {
    let mut out = PoseEstimate::empty(sample, estimate.status);
    out.registered_ns = registered_ns;
    if let Some(p) = &estimate.pose {
        out.set_scanner_from_marker(&p.scanner_from_marker);
        out.measured_translation_mm = p.measured.translation_mm;
        out.measured_rotation_rad = p.measured.rotation_rad;
        out.base_offset_mm = p.measured.base_offset_mm;
        out.base_tilt_rad = p.measured.base_tilt_rad;
        out.fre_mm = p.fre_mm;
        out.markers_used = p.markers_used as u32;
        if let (Some(l), Some(tip)) = (p.measured_insertion_mm, p.tip_robot) {
            out.measured_insertion_mm = l;
            out.tip_robot_mm = tip.coords.into();
            out.has_insertion = 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A calibration of a robot at a made-up pose, with four markers on the
    /// end-effector, and a way to see the markers at any joints.
    struct Rig {
        calibration: Calibration,
        markers_home_robot: Vec<Point3<f64>>,
    }

    impl Rig {
        fn new() -> Self {
            let scanner_from_robot = Isometry3::new(
                Vector3::new(20.0, -35.0, 80.0),
                Vector3::new(0.4, -0.9, 0.2),
            );
            let markers_home_robot = vec![
                Point3::new(20.0, 5.0, -10.0),
                Point3::new(-15.0, 18.0, -25.0),
                Point3::new(3.0, -22.0, -5.0),
                Point3::new(-12.0, -10.0, -35.0),
            ];
            let home: Vec<Point3<f64>> = markers_home_robot
                .iter()
                .map(|p| scanner_from_robot * p)
                .collect();
            let frame = crate::marker_frame(&home[0], &home[1], &home[2]).unwrap();
            let calibration = Calibration {
                scanner_from_robot,
                robot_from_marker_home: scanner_from_robot.inverse() * frame,
                exit_angle_rad: std::f64::consts::FRAC_PI_4,
                marker_model_mm: home.iter().map(|p| frame.inverse() * p).collect(),
                quality: None,
                timing: None,
            };
            Self {
                calibration,
                markers_home_robot,
            }
        }

        fn markers(&self, t: f64, theta: f64, base: Isometry3<f64>) -> Vec<Option<Point3<f64>>> {
            let ee = Isometry3::from_parts(
                Translation3::new(0.0, 0.0, t),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
            );
            self.markers_home_robot
                .iter()
                .map(|p| Some(self.calibration.scanner_from_robot * base * ee * p))
                .collect()
        }
    }

    #[test]
    fn measured_joints_and_insertion_come_back_from_the_markers() {
        let rig = Rig::new();
        let est = PoseEstimator::new(&rig.calibration, RegistrationConfig::default());
        let (t, theta, l) = (12.0, -0.3, 55.0);
        let tip_robot = robot_model::forward(
            &robot_model::Joints {
                translation_mm: t,
                rotation_rad: theta,
                insertion_mm: l,
            },
            robot_model::ExitAngle::SEED,
        );
        let e = est.estimate(
            &rig.markers(t, theta, Isometry3::identity()),
            Some(rig.calibration.scanner_from_robot * tip_robot),
        );
        assert_eq!(e.status, PoseStatus::Ok);
        let p = e.pose.unwrap();
        assert_relative_eq!(p.measured.translation_mm, t, epsilon = 1e-9);
        assert_relative_eq!(p.measured.rotation_rad, theta, epsilon = 1e-9);
        assert_relative_eq!(p.measured_insertion_mm.unwrap(), l, epsilon = 1e-9);
        assert!(p.fre_mm < 1e-9 && p.measured.base_offset_mm < 1e-9);
    }

    #[test]
    fn a_shifted_base_is_flagged() {
        let rig = Rig::new();
        let est = PoseEstimator::new(&rig.calibration, RegistrationConfig::default());
        let moved = Isometry3::translation(3.0, 0.0, 0.0);
        let e = est.estimate(&rig.markers(10.0, 0.1, moved), None);
        assert_eq!(e.status, PoseStatus::BaseMoved);
        assert_relative_eq!(e.pose.unwrap().measured.base_offset_mm, 3.0, epsilon = 1e-9);
    }

    #[test]
    fn each_unusable_sample_gets_its_status() {
        let rig = Rig::new();
        let est = PoseEstimator::new(&rig.calibration, RegistrationConfig::default());
        let mut m = rig.markers(5.0, 0.0, Isometry3::identity());
        m[0] = None;
        m[1] = None;
        assert_eq!(est.estimate(&m, None).status, PoseStatus::TooFewMarkers);
        let mut m = rig.markers(5.0, 0.0, Isometry3::identity());
        m[2] = Some(Point3::new(f64::NAN, 0.0, 0.0));
        assert_eq!(est.estimate(&m, None).status, PoseStatus::NonFinite);
        let mut m = rig.markers(5.0, 0.0, Isometry3::identity());
        m[3] = m[3].map(|p| p + Vector3::new(6.0, 0.0, 0.0));
        assert_eq!(est.estimate(&m, None).status, PoseStatus::FreTooHigh);
        assert_eq!(
            est.estimate(&m[..3], None).status,
            PoseStatus::ModelMismatch
        );
        let same = Some(Point3::new(1.0, 1.0, 1.0));
        assert_eq!(
            est.estimate(&[same, same, same, None], None).status,
            PoseStatus::Degenerate
        );
    }
}
