//! `controller run`'s own flags, typed where the launcher can build them:
//! `guidance run` fills in a [`RunArgs`] and writes its command line with
//! `transport::command_line`, so a flag renamed or retyped here is followed
//! or fails the launcher's build. The flags every process shares
//! (`ProcessArgs`) are the supervisor's.

use std::path::PathBuf;

use formats::targets::TargetFrame;

use crate::needle::StrategyKind;
use crate::servo::{Encoders, ServoMode};

/// What `controller run` is to do.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct RunArgs {
    /// Calibration JSON (from `registration calibrate`).
    #[arg(long)]
    pub calibration: PathBuf,
    /// Targets file, visited in order: CSV `id,x_mm,y_mm,z_mm`, or 3D Slicer
    /// markups (`.mrk.json`, `.fcsv`, in RAS); without it, targets come only
    /// from the navigation and the controller runs until stopped.
    #[arg(long)]
    pub targets: Option<PathBuf>,
    /// The frame of the targets file.
    #[arg(long, value_enum, default_value_t = TargetFrame::Scanner)]
    pub target_frame: TargetFrame,
    /// Robot configuration (TOML): limits and the [servo] section.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// How the loop is closed: encoders inside and tracking outside
    /// (`fused`; tracking alone for a target when no encoder reports), or
    /// tracking alone per pose (`tracking`, the servo before encoders).
    #[arg(long, value_enum, default_value_t = ServoMode::Fused)]
    pub servo: ServoMode,
    /// Open loop: the encoders alone, no tracking correction (for
    /// comparison: what the robot does without tracking).
    #[arg(long, conflicts_with = "servo")]
    pub open_loop: bool,
    /// How long before its stamp a pose was acquired (ms): for a tracker
    /// that stamps arrival rather than acquisition, its delay as measured by
    /// `registration temporal-calibrate`.
    #[arg(long, value_name = "MS", default_value_t = 0.0)]
    pub tracking_delay_ms: f64,
    /// The drives' transmissions (the output of `registration
    /// temporal-calibrate --json`): the fused servo then predicts the bias
    /// at each target before a pose has measured it there, and approaches
    /// nearer (`predicted_stand_off_sigmas`).
    #[arg(long, value_name = "FILE")]
    pub transmissions: Option<PathBuf>,
    /// Start at this target of the file, skipping the ones before it (a
    /// restarted controller resumes where the one before it ended).
    #[arg(long, default_value_t = 0)]
    pub skip_targets: usize,
    /// How the needle is put into tissue, with `[needle]` in `--config`
    /// (design §10): aligned with the tip out of tissue, then inserted,
    /// aimed at the target as a straight line (`straight`), or for the bend
    /// and push the model predicts, with the tip watched and the needle
    /// re-inserted where it would miss (`compensated`, the default with
    /// `[needle]`). The targets of `--targets` go to the strategy, and so
    /// do the navigation's inserts (its aligns and retracts go to the
    /// controller as before).
    #[arg(long, value_enum)]
    pub needle_strategy: Option<StrategyKind>,
    /// Answer START_UP without testing the drives first (`[faults]
    /// start_up_test = false`): no joint is stepped.
    #[arg(long)]
    pub no_start_up_test: bool,
    /// Whether the robot's drives report readings: `expected` waits for
    /// them (START_UP's self-test, the fused law) even before their
    /// publisher appears, as `guidance run` asks for a robot with encoders;
    /// `auto` takes a joint-state stream with no publisher for a robot
    /// without encoders (a replay without them).
    #[arg(long, value_enum, default_value_t = Encoders::Auto)]
    pub encoders: Encoders,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every field set off its default survives the command line the
    /// launcher writes.
    #[test]
    fn the_run_flags_round_trip_through_their_command_line() {
        let args = RunArgs {
            calibration: "/run/calibration.json".into(),
            targets: Some("/run/targets.csv".into()),
            target_frame: TargetFrame::Robot,
            config: Some("/run/robot.toml".into()),
            servo: ServoMode::Tracking,
            open_loop: false,
            tracking_delay_ms: 152.5,
            transmissions: Some("/run/transmissions.json".into()),
            skip_targets: 2,
            needle_strategy: Some(StrategyKind::Straight),
            no_start_up_test: true,
            encoders: Encoders::Expected,
        };
        transport::command_line::round_trip(&args).unwrap();
        transport::command_line::round_trip(&RunArgs {
            servo: ServoMode::Fused,
            open_loop: true,
            ..args
        })
        .unwrap();
    }
}
