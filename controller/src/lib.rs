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

/// Why a transmissions file is refused.
#[derive(Debug, thiserror::Error)]
pub enum TransmissionsError {
    /// Not JSON (serde_json's message names the line and column).
    #[error("not JSON: {0}")]
    Json(String),
    /// A transmission with a field missing or of the wrong kind.
    #[error("{key}: {message}")]
    Field {
        /// Where the list is (`estimate.transmissions`, `timing.transmissions`).
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// JSON, but neither file that holds transmissions.
    #[error(
        "no `estimate.transmissions` or `timing.transmissions` (expected the output of \
         `registration temporal-calibrate --json`, or a calibration `guidance calibrate` measured)"
    )]
    Missing,
    /// A transmission no drive has.
    #[error("{key}")]
    Invalid {
        /// Where the list is.
        key: &'static str,
        /// What is wrong.
        #[source]
        error: robot_model::TransmissionError,
    },
}

/// Each drive's transmission, by joint, from what `registration
/// temporal-calibrate --json` printed (`estimate.transmissions`) or from a
/// calibration file whose timing was measured (`timing.transmissions`).
pub fn transmissions_from_json(
    text: &str,
) -> Result<[Option<robot_model::Transmission>; 3], TransmissionsError> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| TransmissionsError::Json(e.to_string()))?;
    let (key, list) = [
        ("estimate", "estimate.transmissions"),
        ("timing", "timing.transmissions"),
    ]
    .into_iter()
    .find_map(|(section, key)| Some((key, value.get(section)?.get("transmissions")?)))
    .ok_or(TransmissionsError::Missing)?;
    let list: Vec<robot_model::Transmission> =
        serde_json::from_value(list.clone()).map_err(|e| TransmissionsError::Field {
            key,
            message: e.to_string(),
        })?;
    robot_model::transmissions_by_joint(&list)
        .map_err(|error| TransmissionsError::Invalid { key, error })
}

/// A transmissions file refused, named.
#[derive(Debug, thiserror::Error)]
pub enum TransmissionsFileError {
    /// It could not be read.
    #[error("cannot read {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
    /// It was read, and is not transmissions.
    #[error("{path}")]
    Content {
        /// The file.
        path: String,
        /// What is wrong.
        #[source]
        error: TransmissionsError,
    },
}

/// [`transmissions_from_json`] of the file at `path`; errors name the file.
pub fn read_transmissions_file(
    path: &std::path::Path,
) -> Result<[Option<robot_model::Transmission>; 3], TransmissionsFileError> {
    let name = || path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| TransmissionsFileError::Io {
        path: name(),
        message: e.to_string(),
    })?;
    transmissions_from_json(&text).map_err(|error| TransmissionsFileError::Content {
        path: name(),
        error,
    })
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

#[cfg(test)]
mod transmissions_tests {
    use super::*;

    #[test]
    fn a_transmissions_file_is_read_by_joint_and_bad_ones_say_where() {
        let good = r#"{"estimate": {"delay_ms": 0.1, "transmissions": [
            {"joint": "rotation", "scale": 0.986, "scale_sigma": 0.0015,
             "offset": 1.02, "offset_sigma": 0.007, "backlash": 0.21, "backlash_sigma": 0.02}]}}"#;
        let t = transmissions_from_json(good).unwrap();
        assert!(t[0].is_none() && t[2].is_none());
        assert_eq!(t[1].map(|t| t.backlash), Some(Some(0.21)));
        let e = transmissions_from_json("{\"estimate\":").unwrap_err();
        assert!(e.to_string().contains("line 1"), "{e}");
        let e = transmissions_from_json(r#"{"delay_ms": 3}"#).unwrap_err();
        assert!(matches!(e, TransmissionsError::Missing), "{e}");
        // A calibration that holds them.
        let calibrated = good.replace("\"estimate\"", "\"timing\"");
        assert_eq!(transmissions_from_json(&calibrated).unwrap(), t);
        let e = transmissions_from_json(&calibrated.replace("\"scale\": 0.986", "\"scale\": -1"));
        assert!(
            e.unwrap_err()
                .to_string()
                .starts_with("timing.transmissions")
        );
        let e = transmissions_from_json(&good.replace("\"scale\": 0.986", "\"scale\": -1"));
        let e = e.unwrap_err();
        let chain = format!("{e}: {}", std::error::Error::source(&e).unwrap());
        assert_eq!(
            chain,
            "estimate.transmissions: rotation: scale = -1: a finite number > 0"
        );
        let e = transmissions_from_json(&good.replace("\"scale_sigma\": 0.0015,", ""));
        assert!(
            e.unwrap_err()
                .to_string()
                .contains("missing field `scale_sigma`")
        );
    }
}
