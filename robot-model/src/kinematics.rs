//! Forward and inverse kinematics (design §4).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// Radial distance below which a target counts as on the rotation axis (mm).
///
/// On the axis the rotation is undefined and the insertion would be zero, so no
/// joint values inside any workspace reach it.
const ON_AXIS_TOLERANCE_MM: f64 = 1e-6;

/// The fixed angle between the needle and the rotation axis, `acos(n̂ · ẑ)`.
///
/// Held in radians; `0 < a < π` so that `sin a > 0` and the inverse exists.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExitAngle(f64);

/// An exit angle that is not strictly between 0° and 180°, or not finite.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("exit angle {degrees}° is outside (0°, 180°)")]
pub struct ExitAngleError {
    /// The rejected angle, in degrees.
    pub degrees: f64,
}

impl ExitAngle {
    /// The seed's exit angle, 45°.
    pub const SEED: ExitAngle = ExitAngle(std::f64::consts::FRAC_PI_4);

    /// An exit angle from radians.
    pub fn from_radians(radians: f64) -> Result<Self, ExitAngleError> {
        if radians.is_finite() && radians > 0.0 && radians < std::f64::consts::PI {
            Ok(Self(radians))
        } else {
            Err(ExitAngleError {
                degrees: radians.to_degrees(),
            })
        }
    }

    /// An exit angle from degrees.
    pub fn from_degrees(degrees: f64) -> Result<Self, ExitAngleError> {
        Self::from_radians(degrees.to_radians())
    }

    /// The angle in radians.
    pub fn radians(self) -> f64 {
        self.0
    }

    /// The angle in degrees.
    pub fn degrees(self) -> f64 {
        self.0.to_degrees()
    }
}

/// Joint values `q = (t, θ, L)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Joints {
    /// Translation of the end-effector along ẑ from home (mm).
    pub translation_mm: f64,
    /// Rotation about ẑ from home, right-handed (rad).
    pub rotation_rad: f64,
    /// Needle insertion beyond the exit point, along the needle (mm).
    pub insertion_mm: f64,
}

/// The joints as the wire and the drives carry them: `[translation mm,
/// rotation rad, insertion mm]`, in that order, everywhere.
impl From<[f64; 3]> for Joints {
    fn from([translation_mm, rotation_rad, insertion_mm]: [f64; 3]) -> Self {
        Self {
            translation_mm,
            rotation_rad,
            insertion_mm,
        }
    }
}

impl From<Joints> for [f64; 3] {
    fn from(q: Joints) -> Self {
        [q.translation_mm, q.rotation_rad, q.insertion_mm]
    }
}

impl Joints {
    /// `[translation mm, rotation rad, insertion mm]`, the wire's order.
    pub fn to_array(self) -> [f64; 3] {
        self.into()
    }
}

/// A target on the rotation axis: the needle, leaving the axis at the exit
/// angle, cannot reach it with any insertion inside the workspace.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "target lies on the rotation axis (radial distance {radial_mm:.6} mm); the needle leaves the axis and cannot reach it"
)]
pub struct OnAxis {
    /// The target's distance from the axis (mm).
    pub radial_mm: f64,
}

/// Needle tip in the robot frame: `Tz(t) · Rz(θ) · (−L sin a, 0, L cos a)`.
pub fn forward(q: &Joints, exit_angle: ExitAngle) -> Point3<f64> {
    let (sin_a, cos_a) = exit_angle.radians().sin_cos();
    let (sin_t, cos_t) = q.rotation_rad.sin_cos();
    let radial = q.insertion_mm * sin_a;
    Point3::new(
        -radial * cos_t,
        -radial * sin_t,
        q.translation_mm + q.insertion_mm * cos_a,
    )
}

/// The needle as a frame in the robot frame, `robot_from_needle`: its origin
/// is the tip and its ẑ the needle's direction (from the exit point toward the
/// tip); its x̂ is the robot's x̂ turned with the end-effector and tilted with
/// the needle, so a viewer's needle model keeps its roll.
/// `Tz(t) · Rz(θ) · Ry(−a) · Tz(L)`.
pub fn needle_frame(q: &Joints, exit_angle: ExitAngle) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, q.translation_mm),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q.rotation_rad),
    ) * Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -exit_angle.radians()),
    ) * Translation3::new(0.0, 0.0, q.insertion_mm)
}

/// Joint values that put the tip at `tip` (robot frame), before any workspace
/// limits: `ρ = √(x² + y²)`, `L = ρ / sin a`, `t = z − L cos a`,
/// `θ = atan2(−y, −x)` (atan2 keeps the sign of θ, which the seed's arccos lost).
pub fn inverse(tip: &Point3<f64>, exit_angle: ExitAngle) -> Result<Joints, OnAxis> {
    let radial_mm = tip.x.hypot(tip.y);
    if radial_mm.is_nan() || radial_mm <= ON_AXIS_TOLERANCE_MM {
        return Err(OnAxis { radial_mm });
    }
    let (sin_a, cos_a) = exit_angle.radians().sin_cos();
    let insertion_mm = radial_mm / sin_a;
    let rotation_rad = (-tip.y).atan2(-tip.x);
    Ok(Joints {
        translation_mm: tip.z - insertion_mm * cos_a,
        // atan2(−0, ·) is −0; report the home rotation as plain 0.
        rotation_rad: if rotation_rad == 0.0 {
            0.0
        } else {
            rotation_rad
        },
        insertion_mm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    #[test]
    fn joints_cross_as_translation_rotation_insertion() {
        let q = Joints::from([1.0, 2.0, 3.0]);
        assert_eq!(
            (q.translation_mm, q.rotation_rad, q.insertion_mm),
            (1.0, 2.0, 3.0)
        );
        assert_eq!(q.to_array(), [1.0, 2.0, 3.0]);
        assert_eq!(<[f64; 3]>::from(q), [1.0, 2.0, 3.0]);
    }

    #[test]
    fn seed_target_in_front_of_home_is_zero_translation_and_rotation() {
        let q = inverse(&Point3::new(-40.0, 0.0, 40.0), ExitAngle::SEED).unwrap();
        assert_relative_eq!(q.translation_mm, 0.0, epsilon = 1e-9);
        assert_relative_eq!(q.rotation_rad, 0.0, epsilon = 1e-12);
        // 40 / sin 45° = 56.5685…; the seed quotes 56.569.
        assert_relative_eq!(q.insertion_mm, 56.569, epsilon = 5e-4);
    }

    #[test]
    fn seed_target_on_the_axis_is_refused() {
        let err = inverse(&Point3::new(0.0, 0.0, 40.0), ExitAngle::SEED).unwrap_err();
        assert_eq!(err.radial_mm, 0.0);
    }

    #[test]
    fn nan_target_is_refused_not_propagated() {
        assert!(inverse(&Point3::new(f64::NAN, 1.0, 2.0), ExitAngle::SEED).is_err());
    }

    #[test]
    fn positive_rotation_turns_the_home_needle_toward_minus_y() {
        // Right-handed Rz(θ) applied to the home needle direction (−sin a, 0, cos a):
        // a small positive θ moves the tip to negative y.
        let q = Joints {
            translation_mm: 0.0,
            rotation_rad: 10f64.to_radians(),
            insertion_mm: 50.0,
        };
        let tip = forward(&q, ExitAngle::SEED);
        assert!(tip.y < 0.0 && tip.x < 0.0);
        let back = inverse(&tip, ExitAngle::SEED).unwrap();
        assert_relative_eq!(back.rotation_rad, q.rotation_rad, epsilon = 1e-12);
    }

    #[test]
    fn exit_angle_outside_open_interval_is_refused() {
        for deg in [0.0, 180.0, -5.0, f64::NAN, f64::INFINITY] {
            assert!(ExitAngle::from_degrees(deg).is_err(), "{deg}° accepted");
        }
        assert_relative_eq!(
            ExitAngle::from_degrees(45.0).unwrap().radians(),
            ExitAngle::SEED.radians()
        );
    }

    proptest! {
        /// IK ∘ FK is the identity for any joints with L > 0 and |θ| < π.
        #[test]
        fn inverse_undoes_forward(
            t in -100.0..100.0f64,
            theta in -3.1..3.1f64,
            l in 0.5..200.0f64,
            a_deg in 5.0..175.0f64,
        ) {
            let a = ExitAngle::from_degrees(a_deg).unwrap();
            let q = Joints { translation_mm: t, rotation_rad: theta, insertion_mm: l };
            let back = inverse(&forward(&q, a), a).unwrap();
            prop_assert!((back.translation_mm - t).abs() < 1e-9);
            prop_assert!((back.rotation_rad - theta).abs() < 1e-9);
            prop_assert!((back.insertion_mm - l).abs() < 1e-9);
        }

        /// FK ∘ IK is the identity for any point off the axis.
        #[test]
        fn forward_undoes_inverse(
            x in -200.0..200.0f64, y in -200.0..200.0f64, z in -200.0..200.0f64,
            a_deg in 5.0..175.0f64,
        ) {
            prop_assume!(x.hypot(y) > 1e-3);
            let a = ExitAngle::from_degrees(a_deg).unwrap();
            let p = Point3::new(x, y, z);
            let tip = forward(&inverse(&p, a).unwrap(), a);
            prop_assert!((tip - p).norm() < 1e-9);
        }
    }

    #[test]
    fn needle_frame_puts_the_tip_at_the_origin_and_the_needle_on_z() {
        let a = ExitAngle::SEED;
        for q in [
            Joints {
                translation_mm: 0.0,
                rotation_rad: 0.0,
                insertion_mm: 56.569,
            },
            Joints {
                translation_mm: 12.5,
                rotation_rad: -0.4,
                insertion_mm: 70.0,
            },
        ] {
            let frame = needle_frame(&q, a);
            let tip = forward(&q, a);
            assert!((frame.translation.vector - tip.coords).norm() < 1e-12);
            let exit = Point3::new(0.0, 0.0, q.translation_mm);
            let along = (tip - exit).normalize();
            assert!((frame.rotation * Vector3::z() - along).norm() < 1e-12);
        }
    }
}
