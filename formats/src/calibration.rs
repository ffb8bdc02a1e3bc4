//! The calibration file (design §3, §7): the robot frame in scanner
//! coordinates, the marker body on the end-effector, and how good the fit was.
//!
//! Transforms are 4×4 homogeneous matrices written row by row, named for what
//! they map (`scanner_from_robot` maps robot coordinates to scanner
//! coordinates). The marker model holds each marker's coordinates in the marker
//! frame M, which is the three-point frame of markers m1, m2, m3 (design §2); the
//! reader checks that, so a model in any other frame is refused.
//!
//! A file without `quality` is valid: that is how tracker-feed writes the ground
//! truth of a synthetic recording, in the same format as the estimate it is
//! compared with.

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use shared_types::{MAX_MARKERS, MIN_MARKERS};

/// The `format` value every calibration file carries.
pub const CALIBRATION_FORMAT: &str = "needle-bridge calibration";
/// The version of the layout this crate reads and writes.
pub const CALIBRATION_VERSION: u32 = 1;

/// Tolerance on the marker model being expressed in its own three-point frame (mm).
const MODEL_FRAME_TOLERANCE_MM: f64 = 1e-4;

/// A calibration, as the processes use it.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The robot frame R (at home) in scanner coordinates.
    pub scanner_from_robot: Isometry3<f64>,
    /// The marker body M on the end-effector at the home pose, in robot coordinates.
    pub robot_from_marker_home: Isometry3<f64>,
    /// Measured exit angle of the needle from the axis (rad).
    pub exit_angle_rad: f64,
    /// Marker coordinates in the marker frame (mm), m1 first.
    pub marker_model_mm: Vec<Point3<f64>>,
    /// Fit quality; absent for ground truth.
    pub quality: Option<CalibrationQuality>,
    /// The tracker's delay and the drives' transmissions, where a temporal
    /// calibration measured them (`guidance calibrate` does): a real
    /// robot's run takes both from here.
    pub timing: Option<TrackingTiming>,
}

/// What temporal calibration measured of a robot and its tracker: how late
/// a tracked sample is against the encoders' clock, and how each joint
/// follows its motor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingTiming {
    /// How long before its arrival a tracked sample was acquired (ms).
    pub delay_ms: f64,
    /// Its standard error (ms).
    pub delay_sigma_ms: f64,
    /// The joints' lag behind their motors (ms).
    pub lag_ms: f64,
    /// Each drive's transmission (encoder to joint), as measured.
    pub transmissions: Vec<robot_model::Transmission>,
}

/// Every quality figure of a calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationQuality {
    /// One entry per fitted circle (per sweep and marker).
    pub circles: Vec<CircleQuality>,
    /// Circles left out of the axis fit as outliers.
    pub circles_rejected: usize,
    /// RMS distance of the kept circle centres from the axis line (mm).
    pub axis_rms_mm: f64,
    /// Largest angle between a kept circle's plane normal and the axis (degrees).
    pub axis_normal_max_deg: f64,
    /// Tip readings used for the needle line.
    pub tip_readings_used: usize,
    /// Tip readings rejected as outliers.
    pub tip_readings_rejected: usize,
    /// RMS distance of the kept tip readings from the needle line (mm).
    pub needle_rms_mm: f64,
    /// Shortest distance between the axis and the needle line (mm); ≈ 0 for a
    /// needle that leaves from the axis.
    pub axis_needle_skew_mm: f64,
    /// Mean of (tip's distance along the needle from the origin − recorded
    /// insertion) (mm): where the insertion encoder's zero lies relative to the
    /// exit point. Absent when the needle file records no insertion values.
    pub insertion_zero_offset_mm: Option<f64>,
    /// RMS residual of the marker model fitted to the home-pose markers (mm).
    pub marker_model_fre_mm: f64,
}

/// The fit of one marker's circle in one sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CircleQuality {
    /// Sweep index, in the order the sweeps were given.
    pub sweep: usize,
    /// Marker number, 1-based as in the feed file (`m1` is 1).
    pub marker: usize,
    /// Readings of this marker in this sweep.
    pub points: usize,
    /// Readings rejected as outliers.
    pub points_rejected: usize,
    /// RMS 3-D distance of the kept readings from the circle (mm).
    pub rms_mm: f64,
    /// Fitted radius (mm).
    pub radius_mm: f64,
    /// Angle the kept readings span around the circle (degrees).
    pub arc_deg: f64,
    /// Whether the axis fit rejected this circle's centre.
    pub rejected: bool,
}

/// What is wrong with a calibration file.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationFileError {
    /// Not JSON, or a field missing or of the wrong type; serde_json's message
    /// names the field, line and column.
    #[error("{source_name}: {message}")]
    Json {
        /// The file name given to the reader.
        source_name: String,
        /// serde_json's message.
        message: String,
    },
    /// The file could not be read.
    #[error("{source_name}: cannot read: {message}")]
    Io {
        /// The file name.
        source_name: String,
        /// The operating system's message.
        message: String,
    },
    /// A field that parses but is not a valid calibration.
    #[error("{source_name}: field `{field}`: {reason}")]
    Invalid {
        /// The file name given to the reader.
        source_name: String,
        /// The offending field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationJson {
    format: String,
    version: u32,
    scanner_from_robot: [[f64; 4]; 4],
    robot_from_marker_home: [[f64; 4]; 4],
    exit_angle_deg: f64,
    marker_model_mm: Vec<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    quality: Option<CalibrationQuality>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    timing: Option<TrackingTiming>,
}

impl Calibration {
    /// The robot frame from scanner coordinates (the inverse of `scanner_from_robot`).
    pub fn robot_from_scanner(&self) -> Isometry3<f64> {
        self.scanner_from_robot.inverse()
    }

    /// The calibration as pretty-printed JSON.
    pub fn to_json(&self) -> String {
        let file = CalibrationJson {
            format: CALIBRATION_FORMAT.to_string(),
            version: CALIBRATION_VERSION,
            scanner_from_robot: isometry_to_rows(&self.scanner_from_robot),
            robot_from_marker_home: isometry_to_rows(&self.robot_from_marker_home),
            exit_angle_deg: self.exit_angle_rad.to_degrees(),
            marker_model_mm: self
                .marker_model_mm
                .iter()
                .map(|p| [p.x, p.y, p.z])
                .collect(),
            quality: self.quality.clone(),
            timing: self.timing.clone(),
        };
        let mut text = serde_json::to_string_pretty(&file).expect("calibration serialises");
        text.push('\n');
        text
    }

    /// Reads and checks the calibration file at `path`.
    pub fn read_file(path: &std::path::Path) -> Result<Self, CalibrationFileError> {
        use std::io::Read;
        /// A calibration is a few kB; a file far larger is not one.
        const MAX_BYTES: u64 = 16 << 20;
        let name = path.display().to_string();
        let io = |message: String| CalibrationFileError::Io {
            source_name: name.clone(),
            message,
        };
        let mut text = String::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_BYTES + 1).read_to_string(&mut text))
            .map_err(|e| io(e.to_string()))?;
        if text.len() as u64 > MAX_BYTES {
            return Err(io(format!(
                "larger than {MAX_BYTES} bytes: not a calibration file"
            )));
        }
        Self::from_json(&text, &name)
    }

    /// Parses and checks a calibration file; `source_name` names it in errors.
    pub fn from_json(text: &str, source_name: &str) -> Result<Self, CalibrationFileError> {
        let file: CalibrationJson =
            serde_json::from_str(text).map_err(|e| CalibrationFileError::Json {
                source_name: source_name.to_string(),
                message: e.to_string(),
            })?;
        let invalid = |field, reason: String| CalibrationFileError::Invalid {
            source_name: source_name.to_string(),
            field,
            reason,
        };
        if file.format != CALIBRATION_FORMAT {
            return Err(invalid(
                "format",
                format!("`{}`, expected `{CALIBRATION_FORMAT}`", file.format),
            ));
        }
        if file.version != CALIBRATION_VERSION {
            return Err(invalid(
                "version",
                format!(
                    "{} is not supported; this build reads version {CALIBRATION_VERSION}",
                    file.version
                ),
            ));
        }
        let scanner_from_robot = robot_model::rigid_from_homogeneous(&file.scanner_from_robot)
            .map_err(|r| invalid("scanner_from_robot", r))?;
        let robot_from_marker_home =
            robot_model::rigid_from_homogeneous(&file.robot_from_marker_home)
                .map_err(|r| invalid("robot_from_marker_home", r))?;
        let a = file.exit_angle_deg;
        if !(a.is_finite() && a > 0.0 && a < 180.0) {
            return Err(invalid(
                "exit_angle_deg",
                format!("{a} is outside (0, 180)"),
            ));
        }
        let n = file.marker_model_mm.len();
        if !(MIN_MARKERS..=MAX_MARKERS).contains(&n) {
            return Err(invalid(
                "marker_model_mm",
                format!("{n} markers; need {MIN_MARKERS} to {MAX_MARKERS}"),
            ));
        }
        if let Some(i) = file
            .marker_model_mm
            .iter()
            .position(|p| p.iter().any(|v| !v.is_finite()))
        {
            return Err(invalid(
                "marker_model_mm",
                format!("marker {} has a non-finite coordinate", i + 1),
            ));
        }
        let marker_model_mm: Vec<Point3<f64>> = file
            .marker_model_mm
            .iter()
            .map(|p| Point3::from(*p))
            .collect();
        check_model_frame(&marker_model_mm).map_err(|r| invalid("marker_model_mm", r))?;
        if let Some(t) = &file.timing {
            check_timing(t).map_err(|(field, r)| invalid(field, r))?;
        }
        Ok(Self {
            scanner_from_robot,
            robot_from_marker_home,
            exit_angle_rad: a.to_radians(),
            marker_model_mm,
            quality: file.quality,
            timing: file.timing,
        })
    }
}

/// The longest tracking delay a calibration may hold (ms), as
/// `registration temporal-calibrate` searches.
const MAX_TRACKING_DELAY_MS: f64 = 10_000.0;

/// A measured timing is finite, its delay one a tracker can have, and its
/// transmissions each a drive's.
fn check_timing(t: &TrackingTiming) -> Result<(), (&'static str, String)> {
    let d = t.delay_ms;
    if !(d.is_finite() && (-MAX_TRACKING_DELAY_MS..=MAX_TRACKING_DELAY_MS).contains(&d)) {
        return Err((
            "timing.delay_ms",
            format!("{d} is outside ±{MAX_TRACKING_DELAY_MS} ms"),
        ));
    }
    for (field, v) in [
        ("timing.delay_sigma_ms", t.delay_sigma_ms),
        ("timing.lag_ms", t.lag_ms),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err((field, format!("{v}: expected a finite time ≥ 0 ms")));
        }
    }
    robot_model::transmissions_by_joint(&t.transmissions)
        .map_err(|e| ("timing.transmissions", e.to_string()))?;
    Ok(())
}

/// The model's own three-point frame must be the identity: the centroid of
/// m1…m3 at the origin, m2 − m1 along +x, and m3 − m1 in the x–y plane with
/// y > 0 (so that x̂ × (m3 − m1) points along +z).
fn check_model_frame(model: &[Point3<f64>]) -> Result<(), String> {
    let (m1, m2, m3) = (model[0], model[1], model[2]);
    let centroid = (m1.coords + m2.coords + m3.coords) / 3.0;
    let x = m2 - m1;
    let off = [centroid.norm(), x.y.abs(), x.z.abs(), (m3 - m1).z.abs()]
        .into_iter()
        .fold(0.0, f64::max);
    if off > MODEL_FRAME_TOLERANCE_MM || x.x <= 0.0 || (m3 - m1).y <= 0.0 {
        return Err(format!(
            "the model is not expressed in the three-point frame of its markers m1, m2, m3 \
             (off by {off:.6} mm); write it with m1–m3's centroid at the origin, m2 − m1 along +x \
             and m3 in the x–y plane at y > 0"
        ));
    }
    Ok(())
}

/// A rigid transform as 4 rows of 4.
pub fn isometry_to_rows(t: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = t.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Vector3;

    fn sample() -> Calibration {
        Calibration {
            scanner_from_robot: Isometry3::new(
                Vector3::new(10.0, -20.0, 30.0),
                Vector3::new(0.1, 0.2, -0.3),
            ),
            robot_from_marker_home: Isometry3::new(
                Vector3::new(-5.0, 1.0, 2.0),
                Vector3::new(0.0, 0.4, 0.0),
            ),
            exit_angle_rad: 0.7,
            marker_model_mm: vec![
                Point3::new(-10.0, -5.0, 0.0),
                Point3::new(10.0, -5.0, 0.0),
                Point3::new(0.0, 10.0, 0.0),
                Point3::new(1.0, 2.0, 8.0),
            ],
            quality: None,
            timing: None,
        }
    }

    #[test]
    fn calibration_round_trips_through_json() {
        let c = sample();
        let back = Calibration::from_json(&c.to_json(), "c.json").unwrap();
        assert_relative_eq!(
            back.scanner_from_robot,
            c.scanner_from_robot,
            epsilon = 1e-12
        );
        assert_relative_eq!(
            back.robot_from_marker_home,
            c.robot_from_marker_home,
            epsilon = 1e-12
        );
        assert_relative_eq!(back.exit_angle_rad, c.exit_angle_rad, epsilon = 1e-15);
        assert_eq!(back.marker_model_mm, c.marker_model_mm);
    }

    fn with(field: &str, value: serde_json::Value) -> String {
        let mut v: serde_json::Value = serde_json::from_str(&sample().to_json()).unwrap();
        v[field] = value;
        v.to_string()
    }

    fn error(text: &str) -> String {
        Calibration::from_json(text, "cal.json")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn non_rigid_transform_is_refused_with_its_field() {
        let text = with(
            "scanner_from_robot",
            serde_json::json!([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        );
        assert!(
            error(&text).starts_with(
                "cal.json: field `scanner_from_robot`: the rotation is not orthonormal"
            )
        );
        let text = with(
            "robot_from_marker_home",
            serde_json::json!([[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        );
        assert!(
            error(&text).contains("`robot_from_marker_home`: the rotation has determinant"),
            "{}",
            error(&text)
        );
    }

    #[test]
    fn a_measured_timing_round_trips_and_a_bad_one_is_named() {
        let timing = TrackingTiming {
            delay_ms: 151.2,
            delay_sigma_ms: 0.8,
            lag_ms: 29.0,
            transmissions: vec![robot_model::Transmission {
                joint: robot_model::Joint::Rotation,
                scale: 0.985,
                scale_sigma: 0.001,
                offset: -0.4,
                offset_sigma: 0.02,
                scale_offset_correlation: Some(-0.3),
                backlash: Some(0.2),
                backlash_sigma: Some(0.01),
            }],
        };
        let c = Calibration {
            timing: Some(timing.clone()),
            ..sample()
        };
        let back = Calibration::from_json(&c.to_json(), "c.json").unwrap();
        assert_eq!(back.timing, Some(timing));
        assert!(!sample().to_json().contains("timing"));

        let mut v: serde_json::Value = serde_json::from_str(&c.to_json()).unwrap();
        v["timing"]["delay_ms"] = serde_json::json!(-20000.0);
        let text = error(&v.to_string());
        assert!(
            text.starts_with("cal.json: field `timing.delay_ms`: -20000 is outside"),
            "{text}"
        );
        v["timing"]["delay_ms"] = serde_json::json!(150.0);
        v["timing"]["transmissions"][0]["scale"] = serde_json::json!(0.0);
        let text = error(&v.to_string());
        assert!(
            text.contains("field `timing.transmissions`: rotation: scale = 0"),
            "{text}"
        );
    }

    #[test]
    fn missing_field_is_named_with_its_position() {
        let mut v: serde_json::Value = serde_json::from_str(&sample().to_json()).unwrap();
        v.as_object_mut().unwrap().remove("exit_angle_deg");
        let text = error(&v.to_string());
        assert!(
            text.starts_with("cal.json: missing field `exit_angle_deg`"),
            "{text}"
        );
    }

    #[test]
    fn syntax_error_names_line_and_column() {
        let text = error("{\n  \"format\": \"needle-bridge calibration\",\n  \"version\": 1,,\n}");
        assert!(text.contains("line 3 column"), "{text}");
    }

    #[test]
    fn model_not_in_its_own_frame_is_refused() {
        let text = with(
            "marker_model_mm",
            serde_json::json!([[0, 0, 0], [10, 0, 0], [0, 10, 0]]),
        );
        assert!(error(&text).contains(
            "field `marker_model_mm`: the model is not expressed in the three-point frame"
        ));
    }

    #[test]
    fn too_few_markers_and_bad_angle_are_refused() {
        assert!(
            error(&with(
                "marker_model_mm",
                serde_json::json!([[0, 0, 0], [1, 0, 0]])
            ))
            .contains("2 markers")
        );
        assert!(
            error(&with("exit_angle_deg", serde_json::json!(0.0)))
                .contains("field `exit_angle_deg`: 0 is outside")
        );
        assert!(
            error(&with("version", serde_json::json!(7)))
                .contains("field `version`: 7 is not supported")
        );
    }
}
