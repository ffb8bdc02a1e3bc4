//! `ros-bridge`'s own flags, typed where the launcher can build them
//! (`transport::command_line` writes their command line); the flags every
//! process shares are the supervisor's.

use std::path::PathBuf;

/// What the bridge offers the ROS graph, and whether it drives a robot.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct BridgeArgs {
    /// Calibration JSON (from `registration calibrate`): the robot base and
    /// exit angle. Without it (a robot being calibrated, with --robot) the
    /// robot base is taken as the scanner's frame and the exit angle as
    /// the configuration's, and the bridge says so.
    #[arg(long, required_unless_present = "robot")]
    pub calibration: Option<PathBuf>,
    /// Robot configuration (TOML): the limits, [zframe], [needle], the stale timeout.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Most /joint_states per second (the encoders read at up to 1 kHz).
    #[arg(long, default_value_t = 100.0)]
    pub joint_rate: f64,
    /// Take targets (/desired_position) and commands (/desired_command:
    /// HOME, RETRACT, ABORT, STOP) from the ROS graph. Without it the
    /// bridge only publishes.
    #[arg(long)]
    pub control: bool,
    /// Drive a real robot through its ros2_control driver, as `[ros2]` in
    /// --config maps it: the driver's joint states become the loop's
    /// encoder readings, and the controller's setpoints its position
    /// command (std_msgs/Float64MultiArray). The bridge then publishes no
    /// /joint_states of its own.
    #[arg(long)]
    pub robot: bool,
    /// With --robot: the drives' calibrated transmissions (what
    /// `registration temporal-calibrate --json` printed, or a calibration
    /// that holds them), which the drive host applies: the loop's joint
    /// states are in joint space, the driver is commanded through them.
    #[arg(long, value_name = "FILE", requires = "robot")]
    pub transmissions: Option<PathBuf>,
    /// Let DDS use every network interface. Without it DDS stays on the
    /// loopback interface: control over DDS reaches whatever shares the
    /// domain, so the network must be asked for.
    #[arg(long)]
    pub network: bool,
    /// The DDS domain [default: $ROS_DOMAIN_ID, else 0].
    #[arg(long)]
    pub domain_id: Option<u16>,
    /// Also write every message published, and each marker sample as
    /// geometry_msgs/PoseArray on /needle_bridge/markers, to this ROS 2
    /// bag (MCAP; replaced if it exists).
    #[arg(long, value_name = "FILE.mcap")]
    pub bag: Option<PathBuf>,
    /// Write this file once every topic is offered (for launchers and tests).
    #[arg(long, value_name = "FILE")]
    pub ready_file: Option<PathBuf>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bridge_flags_round_trip_through_their_command_line() {
        let args = BridgeArgs {
            calibration: Some("/run/calibration.json".into()),
            config: Some("/run/robot.toml".into()),
            joint_rate: 50.0,
            control: true,
            robot: true,
            transmissions: Some("/run/transmissions.json".into()),
            network: true,
            domain_id: Some(7),
            bag: Some("/run/run.mcap".into()),
            ready_file: Some("/run/ros-ready".into()),
        };
        transport::command_line::round_trip(&args).unwrap();
        // A robot being calibrated: no calibration yet.
        transport::command_line::round_trip(&BridgeArgs {
            calibration: None,
            control: false,
            network: false,
            ..args
        })
        .unwrap();
    }
}
