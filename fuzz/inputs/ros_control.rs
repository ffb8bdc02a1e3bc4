//! The ROS bridge's subscribed messages on arbitrary bytes: the first byte
//! picks the topic, the rest is what a DDS peer sent. `/desired_position`
//! (geometry_msgs/PoseStamped) and `/desired_command` (std_msgs/String)
//! decode or say why, and what decodes goes through the ROS control, which
//! gives commands or a refusal, never a panic; a robot driver's
//! `/joint_states` (sensor_msgs/JointState, `--robot`) decodes and goes
//! through the driver link, which gives an encoder reading or a refusal.
//!
//! One input, as the fuzz target (`fuzz_targets/ros_control.rs`) and the suite's
//! replay of the corpus (`tests/tests/suite/fuzz_corpus.rs`) both feed it.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use robot_model::{Joints, NavigationConfig, RobotConfig};
use ros_bridge::control::{RosControl, decode_cdr};
use ros_bridge::frames::RosClock;
use ros_bridge::msg::{JointState, PoseStamped, StringMsg};
use ros_bridge::robot::DriverLink;

/// Reads `data` as an untrusted peer or file would give it: a result or
/// an error, never a panic.
pub fn one(data: &[u8]) {
    let Some((&topic, bytes)) = data.split_first() else {
        return;
    };
    let Ok(robot) = RobotConfig::default().robot() else {
        return;
    };
    let least = robot.workspace().insertion_mm.lo();
    let mut control = RosControl::new(
        robot,
        Isometry3::from_parts(
            Translation3::new(5.0, -60.0, 20.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4),
        ),
        topic & 0x80 != 0,
        least,
        NavigationConfig::default(),
    );
    // Half the time the robot has reported where it is, the needle in.
    if topic & 0x40 != 0 {
        control.on_tracked(Joints {
            translation_mm: 10.0,
            rotation_rad: 0.1,
            insertion_mm: 60.0,
        });
    }
    if topic & 2 != 0 {
        let mut config = RobotConfig::default().ros2;
        config.joints[1].sign = if topic & 0x80 != 0 { -1.0 } else { 1.0 };
        let mut link = DriverLink::new(config);
        if let Ok(msg) = decode_cdr::<JointState>(bytes) {
            let clock = RosClock {
                wall_minus_monotonic_ns: 1_700_000_000_000_000_000,
            };
            if let Ok(reading) = link.on_joint_state(&msg, clock, 5_000_000_000) {
                let _ = link.driver_command(&reading.joints);
            }
        }
    } else if topic & 1 == 0 {
        if let Ok(msg) = decode_cdr::<PoseStamped>(bytes) {
            if let Ok(commands) = control.on_desired_position(&msg, 1) {
                for c in commands {
                    let _ = control.on_target_ended(c.target_id, true);
                }
            }
        }
    } else if let Ok(msg) = decode_cdr::<StringMsg>(bytes) {
        let _ = control.on_desired_command(&msg, 1);
    }
}
