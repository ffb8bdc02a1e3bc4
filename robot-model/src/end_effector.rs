//! Measured joints from the tracked end-effector pose (design §5).

use nalgebra::{Isometry3, Vector3};

/// The observable joints read off the end-effector's pose, and what is left
/// over when that pose is not a pure `Tz(t)·Rz(θ)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasuredJoints {
    /// Measured translation `t̂ = E.z` (mm).
    pub translation_mm: f64,
    /// Measured rotation `θ̂ = atan2(E₁₀, E₀₀)` (rad).
    pub rotation_rad: f64,
    /// Off-axis translation of `E` (mm): the end-effector has moved sideways
    /// relative to the calibrated axis, i.e. the base moved against the scanner.
    pub base_offset_mm: f64,
    /// Tilt of `E`'s z axis away from the robot's ẑ (rad).
    pub base_tilt_rad: f64,
}

/// Decomposes `robot_from_end_effector`
/// (`= robot_from_scanner · scanner_from_marker(now) · marker_from_robot_home`)
/// into measured translation and rotation plus the base-motion residual.
pub fn measured_joints(robot_from_end_effector: &Isometry3<f64>) -> MeasuredJoints {
    let m = robot_from_end_effector.rotation.to_rotation_matrix();
    let t = robot_from_end_effector.translation.vector;
    let z = m * Vector3::z();
    MeasuredJoints {
        translation_mm: t.z,
        rotation_rad: m[(1, 0)].atan2(m[(0, 0)]),
        base_offset_mm: t.x.hypot(t.y),
        base_tilt_rad: z.z.clamp(-1.0, 1.0).acos(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn pure_joint_motion_has_no_residual() {
        let e = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 12.5),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -0.3),
        );
        let m = measured_joints(&e);
        assert_relative_eq!(m.translation_mm, 12.5);
        assert_relative_eq!(m.rotation_rad, -0.3, epsilon = 1e-12);
        assert_relative_eq!(m.base_offset_mm, 0.0);
        assert_relative_eq!(m.base_tilt_rad, 0.0, epsilon = 1e-7);
    }

    #[test]
    fn base_shift_and_tilt_show_in_the_residual() {
        let e = Isometry3::from_parts(
            Translation3::new(3.0, 4.0, 10.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.02),
        );
        let m = measured_joints(&e);
        assert_relative_eq!(m.base_offset_mm, 5.0);
        assert_relative_eq!(m.base_tilt_rad, 0.02, epsilon = 1e-9);
    }
}
