//! The run's calibration steps, through the real binaries as a user would
//! calibrate a real robot: a simulated calibration recording of the robot
//! the plant simulates, then `registration calibrate` on its sweeps; and,
//! where the tracker's stamps cannot be trusted, a recording of the robot
//! stepping, then `registration temporal-calibrate` for the tracker's delay.

use shared_types::process::Process;
use std::path::{Path, PathBuf};

use formats::outputs::{CalibrationFiles, TemporalFiles, TemporalTruth};
use registration::CalibrationErrors;
use registration::outputs::TemporallyCalibrated;
use registration::temporal::DelayEstimate;
use simulator::SimulatedConfig;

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
    pub errors_vs_truth: Option<CalibrationErrors>,
}

impl Calibrated {
    /// One line for the user: how far the calibration is from the truth.
    pub fn summary(&self) -> String {
        let f =
            |of: fn(&CalibrationErrors) -> f64| self.errors_vs_truth.as_ref().map_or(f64::NAN, of);
        format!(
            "calibrated from {} sweeps: axis {:.4}°, origin {:.3} mm, exit angle {:.4}° from the truth",
            self.sweeps.len(),
            f(|e| e.axis_deg),
            f(|e| e.origin_mm),
            f(|e| e.exit_angle_deg)
        )
    }
}

/// Why the step failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationStepError {
    /// A binary failed or could not run.
    #[error(transparent)]
    Step(#[from] SupervisorError),
    /// A step's flags that its typed command line cannot write, or the
    /// defaults of a child's flags that do not parse.
    #[error("a calibration step's flags: {0}")]
    Flags(String),
    /// A binary's `--json` output is not what it should be.
    #[error("{process}: unexpected output: {detail}")]
    Output {
        /// Which binary.
        process: Process,
        /// What was wrong.
        detail: String,
    },
}

/// `subcommand` and the flags that parse back into `args`, the child's own
/// flags' type.
pub fn command<T: clap::Args + serde::Serialize>(
    subcommand: &str,
    args: &T,
) -> Result<Vec<String>, CalibrationStepError> {
    let flags = transport::command_line::flags_of(args)
        .map_err(|e| CalibrationStepError::Flags(e.to_string()))?;
    Ok([vec![subcommand.to_string()], flags].concat())
}

/// A child's flags as their defaults make them, given those without one.
pub fn defaults<T: clap::Args + clap::FromArgMatches>(
    given: &[&str],
) -> Result<T, CalibrationStepError> {
    transport::command_line::parsed(given).map_err(|e| CalibrationStepError::Flags(e.to_string()))
}

/// `registration temporal-calibrate`'s flags for a stepping recording
/// (its markers and joint states), printing its estimate as JSON; with
/// `truth`, the recording's true delay to report against. The rest are
/// registration's defaults.
pub fn temporal_args(
    (feed, joints): (PathBuf, PathBuf),
    calibration: &Path,
    config: Option<&Path>,
    truth: Option<PathBuf>,
) -> Result<registration::args::TemporalArgs, CalibrationStepError> {
    Ok(registration::args::TemporalArgs {
        feed,
        joints,
        calibration: calibration.to_path_buf(),
        config: config.map(Path::to_path_buf),
        truth,
        json: true,
        ..defaults(&["--feed=-", "--joints=-", "--calibration=-"])?
    })
}

/// Runs `process args` to its end and reads the one JSON object it prints,
/// as `T`.
fn output_of<T: serde::de::DeserializeOwned>(
    binaries: &Binaries,
    process: Process,
    args: &[String],
) -> Result<T, CalibrationStepError> {
    serde_json::from_slice(&binaries.run_to_end(process, args)?).map_err(|e| {
        CalibrationStepError::Output {
            process,
            detail: e.to_string(),
        }
    })
}

/// Records the robot of `config`'s `[plant]` (its seed, markers, exit
/// angle and marker noise) into `dir/calibration-recording`, and calibrates
/// it into `dir/calibration.json`.
pub fn calibrate_simulated_robot(
    binaries: &Binaries,
    dir: &Path,
    config: &SimulatedConfig,
) -> Result<Calibrated, CalibrationStepError> {
    let plant = config.plant;
    let rec = dir.join("calibration-recording");
    let synth = tracker_feed::args::SynthArgs {
        out_dir: rec,
        seed: plant.seed,
        markers: plant.markers,
        exit_angle_deg: config.exit_angle_deg,
        noise_mm: plant.marker_noise_mm,
        json: true,
        ..defaults(&["--out-dir=-"])?
    };
    let files: CalibrationFiles = output_of(
        binaries,
        Process::TrackerFeed,
        &command("synth-calibration", &synth)?,
    )?;
    let sweeps: Vec<PathBuf> = files.sweeps.iter().map(PathBuf::from).collect();
    let calibration = dir.join("calibration.json");
    let calibrate = registration::args::CalibrateArgs {
        sweeps: sweeps.clone(),
        needle: files.needle.into(),
        out: calibration.clone(),
        truth: Some(files.truth.into()),
        plain_least_squares: false,
        json: true,
    };
    let args = command("calibrate", &calibrate)?;
    let out: registration::outputs::Calibrated = output_of(binaries, Process::Registration, &args)?;
    Ok(Calibrated {
        calibration,
        sweeps,
        errors_vs_truth: out.errors_vs_truth,
    })
}

/// What the temporal calibration step measured of the simulated tracker.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TimedTracker {
    /// The estimate, as `registration temporal-calibrate --json` gives it.
    pub estimate: DelayEstimate,
    /// The tracker's delay (ms).
    pub delay_ms: f64,
    /// The simulator's truth (ms).
    pub true_delay_ms: Option<f64>,
    /// The recording it was made from.
    pub recording: PathBuf,
    /// `registration temporal-calibrate --json`'s output, as the controller
    /// reads it (`--transmissions`).
    pub file: PathBuf,
    /// The simulator's truth (`synth-temporal`'s truth.json: the delay,
    /// and scale, offset and backlash by joint).
    pub truth: Option<TemporalTruth>,
}

impl TimedTracker {
    /// One line for the user: the estimate beside the truth.
    pub fn summary(&self) -> String {
        let e = &self.estimate;
        format!(
            "tracking delay {:.1} ± {:.1} ms by temporal calibration (joint lag {:.1} ms; {} poses); the simulator's is {}",
            self.delay_ms,
            e.delay_sigma_ms,
            e.lag_ms,
            e.poses_used,
            self.true_delay_ms
                .map_or("unknown".to_string(), |t| format!("{t:.1} ms"))
        )
    }

    /// Lines for the user: each drive's transmission beside the
    /// simulator's.
    pub fn transmissions_summary(&self) -> Vec<String> {
        self.estimate
            .transmissions
            .iter()
            .map(|t| registration::temporal::describe_transmission(t, self.truth.as_ref()))
            .collect()
    }
}

/// The recording the drives' transmissions are measured from when the
/// run's own tracker is not to be timed: 40 s of steps tracked at 10 Hz,
/// stamped at acquisition (an MR tracker's rate; a faster one adds samples
/// but not tip readings, which set the insertion's precision).
pub fn transmission_recording() -> simulator::timing::ScannerArgs {
    simulator::timing::ScannerArgs {
        rate: 10.0,
        tracking_latency_ms: 0.0,
        tracking_jitter_ms: 0.0,
        stamps: simulator::timing::Stamps::Acquisition,
        stamp_offset_ms: 0.0,
        tracking_stops_after: None,
        encoder_rate: None,
    }
}

/// How long a temporal recording tracked at `rate_hz` lasts (s): at least
/// forty seconds, and sixty samples at a slow tracker.
pub fn temporal_recording_s(rate_hz: f64) -> f64 {
    (60.0 / rate_hz).max(40.0)
}

/// Records the robot of `config` stepping, watched by its encoders and by
/// the tracker of `scanner` (its rate, latency, jitter and stamps), into
/// `dir/temporal-recording`, and measures from it, with `calibration`, the
/// tracker's delay and the drives' transmissions (written whole to
/// `dir/temporal-calibration.json`).
pub fn time_simulated_tracker(
    binaries: &Binaries,
    dir: &Path,
    config: Option<&Path>,
    calibration: &Path,
    scanner: &simulator::timing::ScannerArgs,
) -> Result<TimedTracker, CalibrationStepError> {
    let rec = dir.join("temporal-recording");
    let synth = tracker_feed::args::SynthTemporalArgs {
        out_dir: rec.clone(),
        rate: scanner.rate,
        tracking_latency_ms: scanner.tracking_latency_ms,
        tracking_jitter_ms: scanner.tracking_jitter_ms,
        stamps: scanner.stamps,
        duration: temporal_recording_s(scanner.rate),
        config: config.map(Path::to_path_buf),
        json: true,
        ..defaults(&["--out-dir=-"])?
    };
    let files: TemporalFiles = output_of(
        binaries,
        Process::TrackerFeed,
        &command("synth-temporal", &synth)?,
    )?;
    let temporal = temporal_args(
        (files.feed.into(), files.joints.into()),
        calibration,
        config,
        Some(files.truth.into()),
    )?;
    let out: TemporallyCalibrated = output_of(
        binaries,
        Process::Registration,
        &command("temporal-calibrate", &temporal)?,
    )?;
    let file = dir.join("temporal-calibration.json");
    let written = serde_json::to_string(&out).map_err(|e| e.to_string());
    written
        .and_then(|text| std::fs::write(&file, text).map_err(|e| e.to_string()))
        .map_err(|e| CalibrationStepError::Output {
            process: Process::Registration,
            detail: format!("cannot write {}: {e}", file.display()),
        })?;
    Ok(TimedTracker {
        delay_ms: out.estimate.delay_ms,
        true_delay_ms: out.truth.as_ref().map(|t| t.delay_ms),
        truth: out.truth,
        estimate: out.estimate,
        recording: rec,
        file,
    })
}
