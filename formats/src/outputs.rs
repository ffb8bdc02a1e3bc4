//! What the simulator's recording commands write beside their recordings,
//! and print with `--json`: the files a calibration is made from and the
//! truth it is judged by. The launcher and the tests read them through the
//! same structs the commands write them with.

use serde::{Deserialize, Serialize};

/// `tracker-feed synth-calibration --json`: the recording of a robot's
/// calibration sweeps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFiles {
    /// The sweep feed files, one per joint swept.
    pub sweeps: Vec<String>,
    /// The needle tip readings.
    pub needle: String,
    /// The true calibration (a calibration file).
    pub truth: String,
    /// The seed the robot was made from.
    pub seed: u64,
}

/// `tracker-feed synth-temporal --json`: a recording of the robot stepping,
/// tracked and read by its encoders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TemporalFiles {
    /// The tracking feed file.
    pub feed: String,
    /// The joint-state file recorded beside it.
    pub joints: String,
    /// Its truth ([`TemporalTruth`]).
    pub truth: String,
    /// Tracking samples written.
    pub tracking_samples: usize,
    /// Encoder readings written.
    pub encoder_readings: usize,
}

/// A temporal recording's truth (`truth.json`): how late its tracker was,
/// and each drive's transmission, joint = scale · encoder + offset −
/// side · backlash / 2 (translation, rotation, insertion; mm or rad).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TemporalTruth {
    /// How far the stamps are off the acquisitions (ms): the latency for
    /// arrival stamps, none for acquisition stamps.
    pub delay_ms: f64,
    /// The tracker's latency (ms).
    pub tracking_latency_ms: f64,
    /// Its jitter (ms).
    pub tracking_jitter_ms: f64,
    /// What its stamps are (`acquisition`, `arrival`).
    pub stamps: String,
    /// Its rate (Hz).
    pub rate_hz: f64,
    /// The joints' lag behind the motors (ms).
    pub joint_lag_ms: f64,
    /// The motors' lag behind their commands (ms).
    pub motor_lag_ms: f64,
    /// Each drive's scale.
    pub scale: [f64; 3],
    /// Each drive's offset.
    pub offset: [f64; 3],
    /// Each drive's backlash.
    pub backlash: [f64; 3],
}
