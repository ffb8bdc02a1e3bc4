//! The run's calibration step: a simulated calibration recording of the
//! robot the plant simulates, then `registration calibrate` on it, through
//! the real binaries, as a user would calibrate a real robot from its sweeps.

use std::path::{Path, PathBuf};

use robot_model::RobotConfig;

use crate::supervisor::{Binaries, SupervisorError};

/// What the calibration step made.
#[derive(Debug, Clone)]
pub struct Calibrated {
    /// The calibration file.
    pub calibration: PathBuf,
    /// The sweep files it was made from.
    pub sweeps: Vec<PathBuf>,
    /// The calibration's errors against the simulated robot's truth, as
    /// `registration calibrate --truth` reports them.
    pub errors_vs_truth: serde_json::Value,
}

impl Calibrated {
    /// One line for the user: how far the calibration is from the truth.
    pub fn summary(&self) -> String {
        let e = &self.errors_vs_truth;
        let f = |k: &str| e[k].as_f64().unwrap_or(f64::NAN);
        format!(
            "calibrated from {} sweeps: axis {:.4}°, origin {:.3} mm, exit angle {:.4}° from the truth",
            self.sweeps.len(),
            f("axis_deg"),
            f("origin_mm"),
            f("exit_angle_deg")
        )
    }
}

/// Why the step failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationStepError {
    /// A binary failed or could not run.
    #[error(transparent)]
    Step(#[from] SupervisorError),
    /// A binary's `--json` output is not what it should be.
    #[error("{process}: unexpected output: {detail}")]
    Output {
        /// Which binary.
        process: &'static str,
        /// What was wrong.
        detail: String,
    },
}

/// Records the robot of `config`'s `[plant]` (its seed, markers, exit
/// angle and marker noise) into `dir/calibration-recording`, and calibrates
/// it into `dir/calibration.json`.
pub fn calibrate_simulated_robot(
    binaries: &Binaries,
    dir: &Path,
    config: &RobotConfig,
) -> Result<Calibrated, CalibrationStepError> {
    let path = |p: &Path| p.display().to_string();
    let plant = config.plant;
    let rec = dir.join("calibration-recording");
    let synth = binaries.run_to_end(
        "tracker-feed",
        &[
            "synth-calibration".into(),
            "--json".into(),
            "--out-dir".into(),
            path(&rec),
            "--seed".into(),
            plant.seed.to_string(),
            "--markers".into(),
            plant.markers.to_string(),
            "--exit-angle-deg".into(),
            config.exit_angle_deg.to_string(),
            "--noise-mm".into(),
            plant.marker_noise_mm.to_string(),
        ],
    )?;
    let files: serde_json::Value =
        serde_json::from_slice(&synth).map_err(|e| CalibrationStepError::Output {
            process: "tracker-feed",
            detail: e.to_string(),
        })?;
    let text = |key: &str| {
        files[key]
            .as_str()
            .map(str::to_string)
            .ok_or_else(|| CalibrationStepError::Output {
                process: "tracker-feed",
                detail: format!("no `{key}` file named"),
            })
    };
    let sweeps: Vec<PathBuf> = files["sweeps"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|s| s.as_str().map(PathBuf::from))
        .collect();
    let calibration = dir.join("calibration.json");
    let mut args = vec!["calibrate".to_string(), "--json".into()];
    for s in &sweeps {
        args.extend(["--sweep".into(), path(s)]);
    }
    args.extend([
        "--needle".into(),
        text("needle")?,
        "--truth".into(),
        text("truth")?,
        "--out".into(),
        path(&calibration),
    ]);
    let out: serde_json::Value =
        serde_json::from_slice(&binaries.run_to_end("registration", &args)?).map_err(|e| {
            CalibrationStepError::Output {
                process: "registration",
                detail: e.to_string(),
            }
        })?;
    Ok(Calibrated {
        calibration,
        sweeps,
        errors_vs_truth: out["errors_vs_truth"].clone(),
    })
}
