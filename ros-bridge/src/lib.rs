//! The guidance loop on the ROS 2 graph, decided without I/O.
//!
//! The `ros-bridge` process shell subscribes to the loop's iceoryx2
//! services and speaks DDS as ROS 2 does (topics `rt/<name>`, types
//! `<pkg>::msg::dds_::<Type>_`, CDR); this library holds everything it
//! decides:
//!
//! - [`msg`]: the ROS messages, field for field;
//! - [`frames`]: REP 105 frame names, mm → m (REP 103), monotonic stamps →
//!   ROS time;
//! - [`urdf`]: the calibrated robot for `/robot_description`;
//! - [`view`]: what the loop's samples become on `/joint_states`, `/tf`,
//!   `/end_effector_pose`, `/needle_bridge/targets` and `/diagnostics`;
//! - [`bag`]: the run as a ROS 2 bag in MCAP;
//! - [`robot`]: a real robot's ros2_control driver as the loop's encoders and
//!   its setpoints as the driver's command (`--robot`);
//! - [`control`]: `/desired_position` and `/desired_command` as navigation
//!   commands to the controller (`--ros2-control`).
//!
//! A process crate: it stands on the ground floor (shared-types,
//! robot-model), on no other process crate.

pub mod args;
pub mod bag;
pub mod control;
pub mod frames;
pub mod msg;
pub mod robot;
pub mod urdf;
pub mod view;
