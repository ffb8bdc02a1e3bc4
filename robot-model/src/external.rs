//! A real robot and tracker, outside needle-bridge (`guidance run --robot
//! ros2 --tracker igtl:…`): how the robot's ros2_control driver names and
//! signs its joints (`[ros2]`), and which of the tracker's tools are the
//! markers and the needle tip (`[tracker]`).
//!
//! ```toml
//! [ros2]
//! joint_states_topic = "/joint_states"
//! command_topic = "/forward_position_controller/commands"
//! # In the command's order: driver = sign · joint + offset (m or rad).
//! joints = [
//!     { name = "base_slide", joint = "translation", sign = 1.0 },
//!     { name = "needle_turn", joint = "rotation", sign = -1.0, offset_m_or_rad = 0.01 },
//!     { name = "needle_feed", joint = "insertion" },
//! ]
//!
//! [tracker]
//! markers = ["Marker1ToTracker", "Marker2ToTracker", "Marker3ToTracker@0/0/5"]
//! tip = "NeedleTipToTracker"
//! ```

use serde::{Deserialize, Serialize};

use crate::settings::SettingError;
use crate::workspace::Joint;

/// One of the driver's joints: its name on `/joint_states` and in the
/// command, which of ours it is, and how its value maps to ours.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverJoint {
    /// The driver's name for it (URDF joint name).
    pub name: String,
    /// Which joint of ours: `translation`, `rotation` or `insertion`.
    pub joint: Joint,
    /// +1 or −1: the driver counts the other way.
    #[serde(default = "plus_one")]
    pub sign: f64,
    /// The driver's value at our zero, in its units (m for translation and
    /// insertion, rad for rotation).
    #[serde(default)]
    pub offset_m_or_rad: f64,
}

fn plus_one() -> f64 {
    1.0
}

impl DriverJoint {
    /// The driver's value (m or rad) for ours (mm or rad).
    pub fn to_driver(&self, ours: f64) -> f64 {
        self.sign * to_si(self.joint, ours) + self.offset_m_or_rad
    }

    /// Our value (mm or rad) for the driver's (m or rad).
    pub fn from_driver(&self, driver: f64) -> f64 {
        from_si(self.joint, (driver - self.offset_m_or_rad) / self.sign)
    }
}

/// Ours (mm or rad) in REP 103 units (m or rad).
pub fn to_si(joint: Joint, ours: f64) -> f64 {
    match joint {
        Joint::Rotation => ours,
        Joint::Translation | Joint::Insertion => ours * 1e-3,
    }
}

/// REP 103 units (m or rad) in ours (mm or rad).
pub fn from_si(joint: Joint, si: f64) -> f64 {
    match joint {
        Joint::Rotation => si,
        Joint::Translation | Joint::Insertion => si * 1e3,
    }
}

/// The robot's ros2_control driver (`[ros2]`): where its joint states and
/// its commands are, and its joints in the command's order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2RobotConfig {
    /// The driver's joint states (a `joint_state_broadcaster`).
    pub joint_states_topic: String,
    /// The position command (a `forward_command_controller`'s
    /// std_msgs/Float64MultiArray).
    pub command_topic: String,
    /// The driver's joints, in the order its command takes them.
    pub joints: Vec<DriverJoint>,
    /// The state interface that says a joint is at its limit switch (1
    /// there, 0 off it), on `dynamic_joint_states_topic`; none: the driver
    /// says nothing of its limits.
    pub limit_interface: Option<String>,
    /// Every state interface of every joint (a `joint_state_broadcaster`'s
    /// control_msgs/DynamicJointState), read for `limit_interface`.
    pub dynamic_joint_states_topic: String,
}

impl Default for Ros2RobotConfig {
    fn default() -> Self {
        let joint = |name: &str, joint| DriverJoint {
            name: name.into(),
            joint,
            sign: 1.0,
            offset_m_or_rad: 0.0,
        };
        Self {
            joint_states_topic: "/joint_states".into(),
            command_topic: "/forward_position_controller/commands".into(),
            joints: vec![
                joint("translation", Joint::Translation),
                joint("rotation", Joint::Rotation),
                joint("insertion", Joint::Insertion),
            ],
            limit_interface: None,
            dynamic_joint_states_topic: "/dynamic_joint_states".into(),
        }
    }
}

impl Ros2RobotConfig {
    /// Refuses a mapping that does not name each of our joints once, with
    /// distinct driver names, signs of ±1 and finite offsets, or a topic
    /// that is not an absolute ROS name.
    pub fn check(&self) -> Result<(), SettingError> {
        let invalid = |field, reason: String| SettingError { field, reason };
        for (field, topic) in [
            ("ros2.joint_states_topic", &self.joint_states_topic),
            ("ros2.command_topic", &self.command_topic),
            (
                "ros2.dynamic_joint_states_topic",
                &self.dynamic_joint_states_topic,
            ),
        ] {
            let ok = topic.starts_with('/')
                && topic.len() > 1
                && !topic.ends_with('/')
                && topic[1..].split('/').all(|part| {
                    !part.is_empty() && part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                });
            if !ok {
                return Err(invalid(
                    field,
                    format!(
                        "`{topic}` is not an absolute ROS topic name (/a/b, letters, digits and _)"
                    ),
                ));
            }
        }
        if self
            .limit_interface
            .as_ref()
            .is_some_and(|i| i.trim().is_empty())
        {
            return Err(invalid(
                "ros2.limit_interface",
                "an empty name: give the state interface that says a joint is at its limit, or leave it out".into(),
            ));
        }
        if self.joints.len() != 3 {
            return Err(invalid(
                "ros2.joints",
                format!(
                    "{} joints given; the robot has 3 (translation, rotation, insertion)",
                    self.joints.len()
                ),
            ));
        }
        for (i, j) in self.joints.iter().enumerate() {
            if j.name.trim().is_empty() {
                return Err(invalid(
                    "ros2.joints",
                    format!("joint {}: an empty name", i + 1),
                ));
            }
            if self.joints[..i].iter().any(|k| k.name == j.name) {
                return Err(invalid(
                    "ros2.joints",
                    format!("joint {}: `{}` named twice", i + 1, j.name),
                ));
            }
            if self.joints[..i].iter().any(|k| k.joint == j.joint) {
                return Err(invalid(
                    "ros2.joints",
                    format!(
                        "joint {} (`{}`): {} mapped twice",
                        i + 1,
                        j.name,
                        j.joint.name()
                    ),
                ));
            }
            if j.sign != 1.0 && j.sign != -1.0 {
                return Err(invalid(
                    "ros2.joints",
                    format!(
                        "joint {} (`{}`): sign {} must be 1 or -1",
                        i + 1,
                        j.name,
                        j.sign
                    ),
                ));
            }
            if !j.offset_m_or_rad.is_finite() {
                return Err(invalid(
                    "ros2.joints",
                    format!(
                        "joint {} (`{}`): offset_m_or_rad {} is not finite",
                        i + 1,
                        j.name,
                        j.offset_m_or_rad
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The driver joint that is `ours`.
    pub fn driver_joint(&self, ours: Joint) -> Option<&DriverJoint> {
        self.joints.iter().find(|j| j.joint == ours)
    }
}

/// The live tracker's tools (`[tracker]`): the markers in order, each
/// `Name` or `Name@X/Y/Z` (a point in the tool's frame, mm), and the tool
/// whose position is the needle tip (a tip coil, or the tip found on a
/// confirmation image), if any.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// The marker tools, 3 to 16 (none: no live tracker configured).
    pub markers: Vec<String>,
    /// The needle tip's tool.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tip: Option<String>,
}

impl TrackerConfig {
    /// Refuses a marker count outside 3–16 (none is allowed: no live
    /// tracker), or a tool name that is empty or also a marker.
    pub fn check(&self) -> Result<(), SettingError> {
        let n = self.markers.len();
        if n != 0 && !crate::TOOL_MARKERS.contains(&n) {
            return Err(SettingError {
                field: "tracker.markers",
                reason: format!(
                    "{n} tools given; the markers are {} to {}",
                    crate::TOOL_MARKERS.start(),
                    crate::TOOL_MARKERS.end()
                ),
            });
        }
        if let Some(tip) = &self.tip {
            let device = |s: &str| s.split('@').next().unwrap_or("").trim().to_string();
            if device(tip).is_empty() || self.markers.iter().any(|m| device(m) == device(tip)) {
                return Err(SettingError {
                    field: "tracker.tip",
                    reason: format!("`{tip}` must name a tool that is not a marker"),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_driver_mapping_goes_there_and_back() {
        let j = DriverJoint {
            name: "slide".into(),
            joint: Joint::Translation,
            sign: -1.0,
            offset_m_or_rad: 0.02,
        };
        assert!((j.to_driver(10.0) - 0.01).abs() < 1e-12);
        assert!((j.from_driver(j.to_driver(12.5)) - 12.5).abs() < 1e-9);
        let r = DriverJoint {
            joint: Joint::Rotation,
            ..j
        };
        assert!((r.to_driver(0.1) - (-0.1 + 0.02)).abs() < 1e-12);
    }

    #[test]
    fn a_mapping_that_misses_or_repeats_a_joint_is_refused_by_name() {
        let mut c = Ros2RobotConfig::default();
        assert_eq!(c.check(), Ok(()));
        c.joints[2].joint = Joint::Rotation;
        let e = c.check().unwrap_err();
        assert_eq!(e.field, "ros2.joints");
        assert!(e.reason.contains("joint 3 (`insertion`)"), "{e}");
        let mut c = Ros2RobotConfig::default();
        c.joints[1].sign = 2.0;
        assert!(c.check().unwrap_err().reason.contains("sign 2"));
        let mut c = Ros2RobotConfig::default();
        c.joints.pop();
        assert!(c.check().unwrap_err().reason.contains("2 joints given"));
        let c = Ros2RobotConfig {
            command_topic: "commands".into(),
            ..Ros2RobotConfig::default()
        };
        assert_eq!(c.check().unwrap_err().field, "ros2.command_topic");
    }

    #[test]
    fn a_tip_that_is_a_marker_or_too_few_markers_are_refused() {
        let mut t = TrackerConfig {
            markers: vec!["A".into(), "B".into(), "C@0/0/1".into()],
            tip: Some("C".into()),
        };
        assert_eq!(t.check().unwrap_err().field, "tracker.tip");
        t.tip = Some("Tip".into());
        assert_eq!(t.check(), Ok(()));
        t.markers.pop();
        assert_eq!(t.check().unwrap_err().field, "tracker.markers");
    }

    #[test]
    fn the_tables_read_from_toml_and_a_bad_value_names_its_field() {
        let text = r#"
[ros2]
command_topic = "/arm/commands"
joints = [
  { name = "slide", joint = "translation" },
  { name = "turn", joint = "rotation", sign = -1.0 },
  { name = "feed", joint = "insertion", offset_m_or_rad = 0.001 },
]
[tracker]
markers = ["M1", "M2", "M3@0/0/5"]
tip = "Tip"
"#;
        let c = crate::RobotConfig::from_toml_str(text).expect("config");
        assert_eq!(c.ros2.command_topic, "/arm/commands");
        assert_eq!(c.ros2.joints[1].sign, -1.0);
        assert_eq!(
            c.ros2
                .driver_joint(Joint::Insertion)
                .map(|j| j.name.as_str()),
            Some("feed")
        );
        assert_eq!(c.tracker.tip.as_deref(), Some("Tip"));
        let e = crate::RobotConfig::from_toml_str(&text.replace("\"insertion\"", "\"needle\""))
            .unwrap_err();
        assert!(e.to_string().contains("needle"), "{e}");
        let e = crate::RobotConfig::from_toml_str(&text.replace("sign = -1.0", "sign = 0.5"))
            .unwrap_err();
        assert!(
            e.to_string().contains("ros2.joints") && e.to_string().contains("`turn`"),
            "{e}"
        );
    }
}
