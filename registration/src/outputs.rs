//! What `registration calibrate` and `registration temporal-calibrate`
//! print with `--json`: one object each, which the launcher reads through
//! the same structs.

use formats::calibration::CalibrationQuality;
use formats::outputs::TemporalTruth;
use serde::{Deserialize, Serialize};
use shared_types::stats::SampleCounts;

use crate::CalibrationErrors;
use crate::temporal::DelayEstimate;

/// `registration calibrate --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibrated {
    /// The calibration file written.
    pub out: String,
    /// The needle's exit angle (°).
    pub exit_angle_deg: f64,
    /// The robot's frame in the scanner's, row by row.
    pub scanner_from_robot: [[f64; 4]; 4],
    /// How well it fits.
    pub quality: CalibrationQuality,
    /// Its errors against the truth, with `--truth`.
    pub errors_vs_truth: Option<CalibrationErrors>,
}

/// `registration temporal-calibrate --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TemporallyCalibrated {
    /// The tracker's delay and the drives' transmissions.
    pub estimate: DelayEstimate,
    /// Tracking samples in the feed.
    pub tracked_samples: usize,
    /// What became of them in the registration.
    pub registered: SampleCounts,
    /// Encoder readings in the joint-state file.
    pub encoder_readings: usize,
    /// The recording's truth, with `--truth`.
    pub truth: Option<TemporalTruth>,
    /// The estimate's delay less the truth's (ms), with `--truth`.
    pub error_ms: Option<f64>,
}
