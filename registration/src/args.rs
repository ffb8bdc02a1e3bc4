//! `registration run`'s own flags, typed where the launcher can build them
//! (`transport::command_line` writes their command line); the flags every
//! process shares are the supervisor's.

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_run_flags_round_trip_through_their_command_line() {
        transport::command_line::round_trip(&RunArgs {
            calibration: "/run/calibration.json".into(),
            config: Some("/run/robot.toml".into()),
        })
        .unwrap();
    }
}
