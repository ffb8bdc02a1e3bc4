//! The ROS bridge's subscribed messages on arbitrary bytes: the first byte
//! picks the topic, the rest is what a DDS peer sent. `/desired_position`
//! (geometry_msgs/PoseStamped) and `/desired_command` (std_msgs/String)
//! decode or say why, and what decodes goes through the ROS control, which
//! gives commands or a refusal, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use robot_model::{Joints, NavigationConfig, RobotConfig};
use ros_bridge::control::{RosControl, decode_cdr};
use ros_bridge::msg::{PoseStamped, StringMsg};

fuzz_target!(|data: &[u8]| {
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
    if topic & 1 == 0 {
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
});
