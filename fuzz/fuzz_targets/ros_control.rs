//! The ROS bridge's subscribed messages on arbitrary bytes: the first byte
//! picks the topic, the rest is what a DDS peer sent. `/desired_position`
//! (geometry_msgs/PoseStamped) and `/desired_command` (std_msgs/String)
//! decode or say why, and what decodes goes through the ROS control, which
//! gives commands or a refusal, never a panic; a robot driver's
//! `/joint_states` (sensor_msgs/JointState, `--robot`) decodes and goes
//! through the driver link, which gives an encoder reading or a refusal.
#![no_main]

#[path = "../inputs/ros_control.rs"]
mod input;

libfuzzer_sys::fuzz_target!(|data: &[u8]| input::one(data));
