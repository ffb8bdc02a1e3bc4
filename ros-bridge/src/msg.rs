//! The ROS 2 messages the bridge speaks, field for field as their `.msg`
//! definitions (ROS 2 Humble and later), so that serde's CDR is ROS's CDR.
//!
//! The field order is the wire: a field moved is a message no ROS node can
//! read. Each type's ROS name is its [`RosType`], the name DDS matches
//! topics by (`<pkg>::msg::dds_::<Type>_`, as `rmw_cyclonedds` and
//! `rmw_fastrtps` spell it).

use serde::{Deserialize, Serialize};

/// A message type with its ROS package and name.
pub trait RosType {
    /// The ROS package (`sensor_msgs`).
    const PACKAGE: &'static str;
    /// The type's name in the package (`JointState`).
    const NAME: &'static str;
}

macro_rules! ros_type {
    ($t:ty, $pkg:literal, $name:literal) => {
        impl RosType for $t {
            const PACKAGE: &'static str = $pkg;
            const NAME: &'static str = $name;
        }
    };
}

/// builtin_interfaces/Time: seconds and nanoseconds since the Unix epoch
/// (ROS time is the system clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds past `sec`, below 10⁹.
    pub nanosec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the epoch (clamped to what `sec` holds).
    pub fn from_unix_ns(ns: i64) -> Self {
        let sec = ns.div_euclid(1_000_000_000);
        Self {
            sec: sec.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the epoch.
    pub fn unix_ns(&self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// builtin_interfaces/Duration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RosDuration {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds past `sec`.
    pub nanosec: u32,
}

/// std_msgs/Header.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    /// When the data was acquired (not when it was sent).
    pub stamp: Time,
    /// The frame the data is in (REP 105 name).
    pub frame_id: String,
}

/// sensor_msgs/JointState: m and rad (REP 103).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp: the encoders' acquisition time.
    pub header: Header,
    /// Joint names, in the order of `position`.
    pub name: Vec<String>,
    /// Positions (m for a prismatic joint, rad for a revolute one).
    pub position: Vec<f64>,
    /// Velocities, or empty.
    pub velocity: Vec<f64>,
    /// Efforts, or empty.
    pub effort: Vec<f64>,
}
ros_type!(JointState, "sensor_msgs", "JointState");

/// control_msgs/InterfaceValue: one joint's state interfaces.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct InterfaceValue {
    /// The interfaces' names (`position`, or a hardware's own: `limit`).
    pub interface_names: Vec<String>,
    /// Their values, in the order of the names.
    pub values: Vec<f64>,
}

/// control_msgs/DynamicJointState: every state interface of every joint,
/// as ros2_control's `joint_state_broadcaster` publishes them on
/// `/dynamic_joint_states` (a hardware's limit switches among them).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DynamicJointState {
    /// When.
    pub header: Header,
    /// The joints, in the order of `interface_values`.
    pub joint_names: Vec<String>,
    /// Each joint's interfaces.
    pub interface_values: Vec<InterfaceValue>,
}
ros_type!(DynamicJointState, "control_msgs", "DynamicJointState");

/// geometry_msgs/Vector3.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// geometry_msgs/Point (m).
pub type Point = Vector3;

/// geometry_msgs/Quaternion (x, y, z, w order on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// geometry_msgs/Transform (m).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    /// The child frame's origin in the parent frame.
    pub translation: Vector3,
    /// The child frame's orientation in the parent frame.
    pub rotation: Quaternion,
}

/// geometry_msgs/TransformStamped: `header.frame_id` is the parent,
/// `child_frame_id` the child; the transform maps child coordinates into
/// the parent's (tf2's `parent_from_child`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// `parent_from_child`.
    pub transform: Transform,
}

/// tf2_msgs/TFMessage.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}
ros_type!(TfMessage, "tf2_msgs", "TFMessage");

/// geometry_msgs/Pose (m).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// geometry_msgs/PoseStamped.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose in `header.frame_id`.
    pub pose: Pose,
}
ros_type!(PoseStamped, "geometry_msgs", "PoseStamped");

/// geometry_msgs/PoseArray.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseArray {
    /// Stamp and frame.
    pub header: Header,
    /// The poses.
    pub poses: Vec<Pose>,
}
ros_type!(PoseArray, "geometry_msgs", "PoseArray");

/// std_msgs/String.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}
ros_type!(StringMsg, "std_msgs", "String");

/// std_msgs/ColorRGBA (0–1).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ColorRgba {
    /// Red.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity.
    pub a: f32,
}

/// sensor_msgs/CompressedImage (a marker's texture; the bridge sends none).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// `jpeg` or `png`.
    pub format: String,
    /// The image.
    pub data: Vec<u8>,
}

/// visualization_msgs/UVCoordinate.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UvCoordinate {
    /// u.
    pub u: f32,
    /// v.
    pub v: f32,
}

/// visualization_msgs/MeshFile.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MeshFile {
    /// Its name.
    pub filename: String,
    /// Its bytes.
    pub data: Vec<u8>,
}

/// visualization_msgs/Marker (Humble's definition, texture and mesh file
/// included).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Marker {
    /// Stamp and frame.
    pub header: Header,
    /// Namespace: with `id`, what the marker is to RViz.
    pub ns: String,
    /// Id within `ns`.
    pub id: i32,
    /// Shape ([`Marker::SPHERE`], [`Marker::TEXT_VIEW_FACING`]).
    #[serde(rename = "type")]
    pub kind: i32,
    /// [`Marker::ADD`] or [`Marker::DELETE`].
    pub action: i32,
    /// Where.
    pub pose: Pose,
    /// Size (m); a text's height is `scale.z`.
    pub scale: Vector3,
    /// Colour.
    pub color: ColorRgba,
    /// How long RViz keeps it (zero: until replaced).
    pub lifetime: RosDuration,
    /// Whether it moves with its frame.
    pub frame_locked: bool,
    /// Points of line and list shapes.
    pub points: Vec<Point>,
    /// Per-point colours.
    pub colors: Vec<ColorRgba>,
    /// Texture resource.
    pub texture_resource: String,
    /// Texture.
    pub texture: CompressedImage,
    /// Texture coordinates.
    pub uv_coordinates: Vec<UvCoordinate>,
    /// A text marker's text.
    pub text: String,
    /// Mesh resource.
    pub mesh_resource: String,
    /// Mesh file.
    pub mesh_file: MeshFile,
    /// Whether a mesh brings its own materials.
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    /// A sphere.
    pub const SPHERE: i32 = 2;
    /// Text facing the viewer.
    pub const TEXT_VIEW_FACING: i32 = 9;
    /// Add or replace.
    pub const ADD: i32 = 0;
}

/// visualization_msgs/MarkerArray.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MarkerArray {
    /// The markers.
    pub markers: Vec<Marker>,
}
ros_type!(MarkerArray, "visualization_msgs", "MarkerArray");

/// diagnostic_msgs/KeyValue.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct KeyValue {
    /// The key.
    pub key: String,
    /// Its value, as text.
    pub value: String,
}

/// diagnostic_msgs/DiagnosticStatus.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`DiagnosticStatus::OK`], `WARN`, `ERROR` or `STALE`.
    pub level: u8,
    /// What is reported on (`needle_bridge: tracking`).
    pub name: String,
    /// The state in a line.
    pub message: String,
    /// The hardware it is about.
    pub hardware_id: String,
    /// The figures.
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    /// All is well.
    pub const OK: u8 = 0;
    /// Working, with a warning.
    pub const WARN: u8 = 1;
    /// Not working.
    pub const ERROR: u8 = 2;
    /// No news.
    pub const STALE: u8 = 3;
}

/// diagnostic_msgs/DiagnosticArray.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// Stamp.
    pub header: Header,
    /// One status per thing reported on.
    pub status: Vec<DiagnosticStatus>,
}
ros_type!(DiagnosticArray, "diagnostic_msgs", "DiagnosticArray");

/// std_msgs/MultiArrayDimension.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MultiArrayDimension {
    /// The dimension's name.
    pub label: String,
    /// Its size.
    pub size: u32,
    /// Its stride.
    pub stride: u32,
}

/// std_msgs/MultiArrayLayout.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MultiArrayLayout {
    /// The dimensions.
    pub dim: Vec<MultiArrayDimension>,
    /// Where the data begins.
    pub data_offset: u32,
}

/// std_msgs/Float64MultiArray: what ros2_control's
/// `forward_command_controller` takes, one value per joint.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Float64MultiArray {
    /// The layout (empty: a flat list).
    pub layout: MultiArrayLayout,
    /// The values.
    pub data: Vec<f64>,
}
ros_type!(Float64MultiArray, "std_msgs", "Float64MultiArray");
