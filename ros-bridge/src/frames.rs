//! The ROS side's frames, units and clock.
//!
//! Inside the loop lengths are mm and stamps `CLOCK_MONOTONIC` ns; on the
//! ROS graph they are m (REP 103) and ROS time, the system clock. Only this
//! crate converts, and only here.

use nalgebra::{Isometry3, Point3};

use crate::msg::{Header, Point, Pose, Quaternion, Time, Transform, TransformStamped, Vector3};

/// REP 105 frame names of the loop.
pub mod name {
    /// The scanner frame S: the ROS graph's world.
    pub const SCANNER: &str = "scanner";
    /// The robot frame R: origin at the needle's exit point at home, z along
    /// the rotation axis toward positive translation.
    pub const ROBOT_BASE: &str = "robot_base";
    /// The Z-frame mount.
    pub const ZFRAME: &str = "zframe";
    /// The needle tip (ẑ along the needle).
    pub const NEEDLE_TIP: &str = "needle_tip";
}

/// The joints' names on `/joint_states`, in the loop's order: m, rad, m.
pub const JOINT_NAMES: [&str; 3] = ["translation", "rotation", "insertion"];

/// m per mm.
pub const M_PER_MM: f64 = 1e-3;

/// A point in mm as a ROS point in m.
pub fn point_m(p: &Point3<f64>) -> Point {
    Vector3 {
        x: p.x * M_PER_MM,
        y: p.y * M_PER_MM,
        z: p.z * M_PER_MM,
    }
}

/// A ROS point in m as a point in mm.
pub fn point_mm(p: &Point) -> Point3<f64> {
    Point3::new(p.x / M_PER_MM, p.y / M_PER_MM, p.z / M_PER_MM)
}

/// An isometry in mm as a ROS transform in m.
pub fn transform_m(iso_mm: &Isometry3<f64>) -> Transform {
    let v = iso_mm.translation.vector * M_PER_MM;
    let q = iso_mm.rotation.quaternion();
    Transform {
        translation: Vector3 {
            x: v.x,
            y: v.y,
            z: v.z,
        },
        rotation: Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        },
    }
}

/// An isometry in mm as a ROS pose in m.
pub fn pose_m(iso_mm: &Isometry3<f64>) -> Pose {
    let t = transform_m(iso_mm);
    Pose {
        position: t.translation,
        orientation: t.rotation,
    }
}

/// `parent_from_child` (mm) stamped as tf2 has it.
pub fn stamped(
    parent: &str,
    child: &str,
    parent_from_child_mm: &Isometry3<f64>,
    stamp: Time,
) -> TransformStamped {
    TransformStamped {
        header: Header {
            stamp,
            frame_id: parent.into(),
        },
        child_frame_id: child.into(),
        transform: transform_m(parent_from_child_mm),
    }
}

/// The loop's monotonic stamps as ROS time: the system clock's offset
/// from the monotonic clock, measured by the shell. Re-measured when the
/// system clock is stepped; a sample is never re-stamped with its arrival.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosClock {
    /// `CLOCK_REALTIME − CLOCK_MONOTONIC` (ns).
    pub wall_minus_monotonic_ns: i64,
}

impl RosClock {
    /// The ROS time of the monotonic stamp `monotonic_ns`.
    pub fn stamp(&self, monotonic_ns: u64) -> Time {
        Time::from_unix_ns((monotonic_ns as i64).saturating_add(self.wall_minus_monotonic_ns))
    }

    /// The monotonic stamp of a ROS time (0 before the monotonic epoch).
    pub fn monotonic_ns(&self, stamp: &Time) -> u64 {
        stamp
            .unix_ns()
            .saturating_sub(self.wall_minus_monotonic_ns)
            .max(0) as u64
    }

    /// Whether a new measurement `wall_minus_monotonic_ns` has drifted from
    /// this one by more than `tolerance_ns` (the system clock was stepped or
    /// slewed): the offset is then replaced.
    pub fn drifted(&self, wall_minus_monotonic_ns: i64, tolerance_ns: i64) -> bool {
        (wall_minus_monotonic_ns - self.wall_minus_monotonic_ns).abs() > tolerance_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, UnitQuaternion, Vector3 as V3};

    #[test]
    fn a_stamp_goes_to_ros_time_and_back() {
        let clock = RosClock {
            wall_minus_monotonic_ns: 1_766_000_000_000_000_000,
        };
        let t = clock.stamp(12_345_678_901);
        assert_eq!(t.nanosec, 345_678_901);
        assert_eq!(i64::from(t.sec), 1_766_000_000 + 12);
        assert_eq!(clock.monotonic_ns(&t), 12_345_678_901);
    }

    #[test]
    fn negative_times_keep_nanoseconds_below_a_second() {
        let t = Time::from_unix_ns(-1);
        assert_eq!((t.sec, t.nanosec), (-1, 999_999_999));
        assert_eq!(t.unix_ns(), -1);
    }

    #[test]
    fn a_transform_is_in_metres_and_keeps_its_rotation() {
        let iso = Isometry3::from_parts(
            Translation3::new(10.0, -20.0, 30.0),
            UnitQuaternion::from_axis_angle(&V3::y_axis(), 0.7),
        );
        let t = transform_m(&iso);
        assert_relative_eq!(t.translation.x, 0.010);
        assert_relative_eq!(t.translation.y, -0.020);
        assert_relative_eq!(t.translation.z, 0.030);
        let q = iso.rotation.quaternion();
        assert_eq!(
            [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w],
            [q.i, q.j, q.k, q.w]
        );
        let p = Point3::new(1.5, 2.5, -3.5);
        assert_relative_eq!(point_mm(&point_m(&p)), p, epsilon = 1e-12);
    }

    #[test]
    fn drift_is_judged_against_the_tolerance() {
        let clock = RosClock {
            wall_minus_monotonic_ns: 1_000,
        };
        assert!(!clock.drifted(1_500, 1_000));
        assert!(clock.drifted(2_001, 1_000));
        assert!(clock.drifted(-1, 1_000));
    }
}
