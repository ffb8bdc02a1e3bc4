//! How far one calibration is from another (an estimate from its ground truth).

use formats::calibration::Calibration;

/// The errors a user judges a calibration by.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibrationErrors {
    /// Angle between the two rotation axes ẑ (degrees).
    pub axis_deg: f64,
    /// Angle between the two x̂ axes (degrees): the home rotation's zero.
    pub x_axis_deg: f64,
    /// Distance between the two origins (mm).
    pub origin_mm: f64,
    /// Difference of the exit angles (degrees, absolute).
    pub exit_angle_deg: f64,
    /// Largest distance between corresponding marker positions at home, in
    /// scanner coordinates (mm).
    pub marker_home_mm: f64,
}

impl CalibrationErrors {
    /// `estimate` against `truth`.
    pub fn between(estimate: &Calibration, truth: &Calibration) -> Self {
        let angle = |a: nalgebra::Vector3<f64>, b: nalgebra::Vector3<f64>| {
            a.normalize()
                .dot(&b.normalize())
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        };
        let (e, t) = (&estimate.scanner_from_robot, &truth.scanner_from_robot);
        let axis = |iso: &nalgebra::Isometry3<f64>, v: nalgebra::Vector3<f64>| iso.rotation * v;
        let home = |c: &Calibration| c.scanner_from_robot * c.robot_from_marker_home;
        let (he, ht) = (home(estimate), home(truth));
        let marker_home_mm = estimate
            .marker_model_mm
            .iter()
            .zip(&truth.marker_model_mm)
            .map(|(a, b)| (he * a - ht * b).norm())
            .fold(0.0, f64::max);
        Self {
            axis_deg: angle(
                axis(e, nalgebra::Vector3::z()),
                axis(t, nalgebra::Vector3::z()),
            ),
            x_axis_deg: angle(
                axis(e, nalgebra::Vector3::x()),
                axis(t, nalgebra::Vector3::x()),
            ),
            origin_mm: (e.translation.vector - t.translation.vector).norm(),
            exit_angle_deg: (estimate.exit_angle_rad - truth.exit_angle_rad)
                .abs()
                .to_degrees(),
            marker_home_mm,
        }
    }
}
