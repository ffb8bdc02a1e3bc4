//! controller: from a target in scanner coordinates to joint setpoints.
//!
//! A target picked on an MR image is a point in scanner coordinates. The
//! controller maps it into the robot frame with the calibration
//! (`robot_from_scanner`), solves the inverse kinematics, and refuses the target
//! if the joints that reach it lie outside the workspace, naming the joint and
//! the amount. The key decision is that a refused target never becomes a
//! clamped "nearest" setpoint: a needle placed somewhere else than asked is
//! worse than no motion.
//!
//! [`servo::Controller`] walks the targets in order and closes the loop in
//! two parts: an inner loop on the drives' encoders, and an outer correction
//! from tracking that matches each pose, by its acquisition time, against
//! the encoder history of that moment ([`encoders`], [`fused`]). It holds
//! when tracking or the encoders go stale, each by its own learned or
//! configured time, and it latches the drive faults the drive host found in
//! the readings (`drive_host::readings`), which hold every joint until a
//! START_UP they answer. The tracking-only servo of before stays as a mode
//! ([`tracking`]), so runs can show what the encoders buy.
//!
//! The library is pure but for [`service`], the process's loop, which waits
//! on a transport (through the seam of `transport::link`) and stamps with
//! the clock; `main.rs` wires services, files and flags to it. [`args`] is
//! `controller run`'s flags, typed for the launcher that builds them.
//!
//! A process crate: it stands on the ground floor (`shared-types`, `formats`,
//! `transport`, `robot-model`) and on no other process crate.
#![deny(missing_docs)]

pub mod args;
pub mod encoders;
pub mod fused;
pub mod needle;
pub mod service;
pub mod servo;
pub mod tracking;

use nalgebra::{Isometry3, Point3};
use robot_model::{Joints, Refusal, Robot};

pub use formats::targets::TargetFrame;

/// A point to put the needle tip on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// The point (mm).
    pub point_mm: Point3<f64>,
    /// The frame `point_mm` is in.
    pub frame: TargetFrame,
}

/// A target whose frame needs a calibration that was not given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "target is in scanner coordinates but no calibration was given to map it into the robot frame"
)]
pub struct NoCalibration;

impl Target {
    /// The target in robot coordinates; a scanner-frame target needs `robot_from_scanner`.
    pub fn in_robot_frame(
        &self,
        robot_from_scanner: Option<&Isometry3<f64>>,
    ) -> Result<Point3<f64>, NoCalibration> {
        match self.frame {
            TargetFrame::Robot => Ok(self.point_mm),
            TargetFrame::Scanner => robot_from_scanner
                .map(|t| t * self.point_mm)
                .ok_or(NoCalibration),
        }
    }
}

/// Joint setpoints that put the tip on `target_robot` (robot frame), or why not.
pub fn plan(robot: &Robot, target_robot: &Point3<f64>) -> Result<Joints, Refusal> {
    robot.reach(target_robot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Vector3;
    use robot_model::RobotConfig;

    #[test]
    fn scanner_target_goes_through_the_calibration() {
        let robot = RobotConfig::default().robot().unwrap();
        let scanner_from_robot =
            Isometry3::new(Vector3::new(10.0, 20.0, -5.0), Vector3::new(0.0, 0.3, 0.1));
        let in_robot = Point3::new(-40.0, 0.0, 40.0);
        let target = Target {
            point_mm: scanner_from_robot * in_robot,
            frame: TargetFrame::Scanner,
        };
        let p = target
            .in_robot_frame(Some(&scanner_from_robot.inverse()))
            .unwrap();
        let q = plan(&robot, &p).unwrap();
        assert_relative_eq!(q.insertion_mm, 40.0 * 2f64.sqrt(), epsilon = 1e-9);
        assert_eq!(target.in_robot_frame(None), Err(NoCalibration));
    }
}
