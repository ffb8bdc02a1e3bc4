//! The flags of `registration run`, `calibrate` and `temporal-calibrate`,
//! typed where the launcher can build them (`transport::command_line`
//! writes their command line); the flags every process shares are the
//! supervisor's.

use std::path::PathBuf;

/// What `registration run` is to do.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct RunArgs {
    /// Calibration JSON (from `registration calibrate`).
    #[arg(long)]
    pub calibration: PathBuf,
    /// Robot configuration (TOML): the [registration] gates and the stale timeout.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// What `registration calibrate` fits, from which recordings.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct CalibrateArgs {
    /// A rotation sweep feed file (with translation_mm); give two or more.
    #[arg(long = "sweep", value_name = "FILE", required = true)]
    pub sweeps: Vec<PathBuf>,
    /// The needle feed file: tip readings with insertion_mm at the home pose.
    #[arg(long, value_name = "FILE")]
    pub needle: PathBuf,
    /// Where to write the calibration JSON.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// A ground-truth calibration (as tracker-feed synth-calibration writes)
    /// to report the errors against.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Fit without outlier rejection (to see what the rejection is worth).
    #[arg(long)]
    pub plain_least_squares: bool,
    /// One JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// What `registration temporal-calibrate` times, against what.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct TemporalArgs {
    /// The tracking feed file, stamped as the tracker stamps.
    #[arg(long)]
    pub feed: PathBuf,
    /// The joint-state file recorded beside it (the encoders).
    #[arg(long)]
    pub joints: PathBuf,
    /// Calibration JSON, to turn the markers into measured joints.
    #[arg(long)]
    pub calibration: PathBuf,
    /// Robot configuration (TOML), for the gates.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The longest delay searched (ms).
    #[arg(long, value_name = "MS", default_value_t = 1000.0)]
    pub max_delay_ms: f64,
    /// The truth of a simulated recording (`tracker-feed synth-temporal`'s
    /// truth.json), to report the estimate against.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// One JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flags_round_trip_through_their_command_line() {
        transport::command_line::round_trip(&RunArgs {
            calibration: "/run/calibration.json".into(),
            config: Some("/run/robot.toml".into()),
        })
        .unwrap();
        transport::command_line::round_trip(&CalibrateArgs {
            sweeps: vec!["/r/sweep_0.csv".into(), "/r/sweep_1.csv".into()],
            needle: "/r/needle.csv".into(),
            out: "/r/calibration.json".into(),
            truth: Some("/r/truth.json".into()),
            plain_least_squares: true,
            json: true,
        })
        .unwrap();
        transport::command_line::round_trip(&TemporalArgs {
            feed: "/r/feed.csv".into(),
            joints: "/r/joints.csv".into(),
            calibration: "/r/calibration.json".into(),
            config: Some("/r/robot.toml".into()),
            max_delay_ms: 500.0,
            truth: Some("/r/truth.json".into()),
            json: true,
        })
        .unwrap();
    }
}
