//! A run as a ROS 2 bag in MCAP (`--bag FILE.mcap`): profile `ros2`, each
//! topic a channel of CDR messages (as on the wire) whose schema is its
//! type's `.msg` definition with every nested type's after it
//! (`ros2msg`), so `ros2 bag`, Foxglove, PlotJuggler and rosbags read it.
//!
//! Generic over where it writes (a file, a buffer in the tests): the shell
//! opens the file.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use serde::Serialize;

use crate::msg::RosType;

/// Why the bag could not be written.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// MCAP's writer failed (an I/O error, most likely).
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message that CDR cannot encode.
    #[error("CDR encoding of a {type_name} on {topic}: {detail}")]
    Encode {
        /// The topic.
        topic: String,
        /// Its type.
        type_name: String,
        /// What CDR said.
        detail: String,
    },
    /// A type with no definition here.
    #[error("no .msg definition of {0}")]
    NoDefinition(String),
}

/// Each type's own `.msg` definition and the types it nests, by full name.
/// Only what the bridge writes.
const DEFINITIONS: &[(&str, &str, &[&str])] = &[
    (
        "builtin_interfaces/Time",
        "int32 sec\nuint32 nanosec\n",
        &[],
    ),
    (
        "builtin_interfaces/Duration",
        "int32 sec\nuint32 nanosec\n",
        &[],
    ),
    (
        "std_msgs/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
        &["builtin_interfaces/Time"],
    ),
    ("std_msgs/String", "string data\n", &[]),
    (
        "std_msgs/ColorRGBA",
        "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
        &[],
    ),
    (
        "sensor_msgs/JointState",
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
        &["std_msgs/Header"],
    ),
    (
        "sensor_msgs/CompressedImage",
        "std_msgs/Header header\nstring format\nuint8[] data\n",
        &["std_msgs/Header"],
    ),
    (
        "geometry_msgs/Vector3",
        "float64 x\nfloat64 y\nfloat64 z\n",
        &[],
    ),
    (
        "geometry_msgs/Point",
        "float64 x\nfloat64 y\nfloat64 z\n",
        &[],
    ),
    (
        "geometry_msgs/Quaternion",
        "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
        &[],
    ),
    (
        "geometry_msgs/Transform",
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
        &["geometry_msgs/Vector3", "geometry_msgs/Quaternion"],
    ),
    (
        "geometry_msgs/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
        &["std_msgs/Header", "geometry_msgs/Transform"],
    ),
    (
        "geometry_msgs/Pose",
        "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
        &["geometry_msgs/Point", "geometry_msgs/Quaternion"],
    ),
    (
        "geometry_msgs/PoseStamped",
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
        &["std_msgs/Header", "geometry_msgs/Pose"],
    ),
    (
        "geometry_msgs/PoseArray",
        "std_msgs/Header header\ngeometry_msgs/Pose[] poses\n",
        &["std_msgs/Header", "geometry_msgs/Pose"],
    ),
    (
        "tf2_msgs/TFMessage",
        "geometry_msgs/TransformStamped[] transforms\n",
        &["geometry_msgs/TransformStamped"],
    ),
    (
        "visualization_msgs/UVCoordinate",
        "float32 u\nfloat32 v\n",
        &[],
    ),
    (
        "visualization_msgs/MeshFile",
        "string filename\nuint8[] data\n",
        &[],
    ),
    (
        "visualization_msgs/Marker",
        "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
         geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
         builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n\
         std_msgs/ColorRGBA[] colors\nstring texture_resource\nsensor_msgs/CompressedImage texture\n\
         visualization_msgs/UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n\
         visualization_msgs/MeshFile mesh_file\nbool mesh_use_embedded_materials\n",
        &[
            "std_msgs/Header",
            "geometry_msgs/Pose",
            "geometry_msgs/Vector3",
            "std_msgs/ColorRGBA",
            "builtin_interfaces/Duration",
            "geometry_msgs/Point",
            "sensor_msgs/CompressedImage",
            "visualization_msgs/UVCoordinate",
            "visualization_msgs/MeshFile",
        ],
    ),
    (
        "visualization_msgs/MarkerArray",
        "visualization_msgs/Marker[] markers\n",
        &["visualization_msgs/Marker"],
    ),
    (
        "diagnostic_msgs/KeyValue",
        "string key\nstring value\n",
        &[],
    ),
    (
        "diagnostic_msgs/DiagnosticStatus",
        "byte level\nstring name\nstring message\nstring hardware_id\ndiagnostic_msgs/KeyValue[] values\n",
        &["diagnostic_msgs/KeyValue"],
    ),
    (
        "diagnostic_msgs/DiagnosticArray",
        "std_msgs/Header header\ndiagnostic_msgs/DiagnosticStatus[] status\n",
        &["std_msgs/Header", "diagnostic_msgs/DiagnosticStatus"],
    ),
    (
        "std_msgs/MultiArrayDimension",
        "string label\nuint32 size\nuint32 stride\n",
        &[],
    ),
    (
        "std_msgs/MultiArrayLayout",
        "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n",
        &["std_msgs/MultiArrayDimension"],
    ),
    (
        "std_msgs/Float64MultiArray",
        "std_msgs/MultiArrayLayout layout\nfloat64[] data\n",
        &["std_msgs/MultiArrayLayout"],
    ),
];

/// The `ros2msg` schema of `pkg/Type`: its definition, then each type it
/// nests (depth first, each once) after a line of `=` and `MSG: pkg/Type`.
pub fn schema(full_name: &str) -> Result<String, BagError> {
    let definition = |name: &str| {
        DEFINITIONS
            .iter()
            .find(|(n, _, _)| *n == name)
            .ok_or_else(|| BagError::NoDefinition(name.into()))
    };
    let (_, own, deps) = definition(full_name)?;
    let mut text = (*own).to_string();
    let mut done = vec![full_name.to_string()];
    let mut todo: Vec<&str> = deps.iter().rev().copied().collect();
    while let Some(name) = todo.pop() {
        if done.iter().any(|d| d == name) {
            continue;
        }
        let (_, def, nested) = definition(name)?;
        text.push_str(&"=".repeat(80));
        text.push_str(&format!("\nMSG: {name}\n{def}"));
        done.push(name.into());
        todo.extend(nested.iter().rev());
    }
    Ok(text)
}

/// A message as ROS puts it on the wire: the CDR little-endian
/// encapsulation header, then the CDR body.
pub fn cdr_bytes<M: Serialize>(message: &M) -> Result<Vec<u8>, String> {
    let body =
        cdr_encoding::to_vec::<M, byteorder::LittleEndian>(message).map_err(|e| e.to_string())?;
    let mut bytes = Vec::with_capacity(4 + body.len());
    bytes.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
    bytes.extend_from_slice(&body);
    Ok(bytes)
}

/// The bag being written.
pub struct Bag<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: BTreeMap<String, u16>,
    /// Messages written, by topic.
    pub written: BTreeMap<String, u64>,
}

impl<W: Write + Seek> Bag<W> {
    /// A bag written to `out`.
    pub fn new(out: W) -> Result<Self, BagError> {
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(None)
            .create(out)?;
        Ok(Self {
            writer,
            channels: BTreeMap::new(),
            written: BTreeMap::new(),
        })
    }

    /// Writes `message` on `topic`, received at `log_time_ns` (ROS time).
    pub fn write<M: RosType + Serialize>(
        &mut self,
        topic: &str,
        message: &M,
        log_time_ns: u64,
    ) -> Result<(), BagError> {
        let channel = match self.channels.get(topic) {
            Some(&c) => c,
            None => {
                let full = format!("{}/{}", M::PACKAGE, M::NAME);
                let schema = self.writer.add_schema(
                    &format!("{}/msg/{}", M::PACKAGE, M::NAME),
                    "ros2msg",
                    schema(&full)?.as_bytes(),
                )?;
                let c = self
                    .writer
                    .add_channel(schema, topic, "cdr", &BTreeMap::new())?;
                self.channels.insert(topic.to_string(), c);
                c
            }
        };
        let data = cdr_bytes(message).map_err(|detail| BagError::Encode {
            topic: topic.into(),
            type_name: format!("{}/{}", M::PACKAGE, M::NAME),
            detail,
        })?;
        let count = self.written.entry(topic.to_string()).or_default();
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: *count as u32,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            &data,
        )?;
        *count += 1;
        Ok(())
    }

    /// Writes the summary and index: the bag is complete.
    pub fn finish(mut self) -> Result<BTreeMap<String, u64>, BagError> {
        self.writer.finish()?;
        Ok(self.written)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{JointState, MarkerArray, TfMessage};

    #[test]
    fn a_schema_carries_every_nested_type_once_after_its_own() {
        let text = schema("tf2_msgs/TFMessage").expect("defined");
        assert!(text.starts_with("geometry_msgs/TransformStamped[] transforms\n"));
        let nested: Vec<&str> = text
            .lines()
            .filter_map(|l| l.strip_prefix("MSG: "))
            .collect();
        assert_eq!(
            nested,
            [
                "geometry_msgs/TransformStamped",
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "geometry_msgs/Transform",
                "geometry_msgs/Vector3",
                "geometry_msgs/Quaternion"
            ]
        );
        let marker = schema("visualization_msgs/MarkerArray").expect("defined");
        assert_eq!(marker.matches("MSG: std_msgs/Header\n").count(), 1);
        assert!(matches!(
            schema("nav_msgs/Path"),
            Err(BagError::NoDefinition(_))
        ));
    }

    #[test]
    fn every_type_the_bridge_writes_has_a_definition() {
        fn full<M: RosType>() -> String {
            format!("{}/{}", M::PACKAGE, M::NAME)
        }
        for name in [
            full::<JointState>(),
            full::<TfMessage>(),
            full::<MarkerArray>(),
            full::<crate::msg::PoseStamped>(),
            full::<crate::msg::PoseArray>(),
            full::<crate::msg::StringMsg>(),
            full::<crate::msg::DiagnosticArray>(),
            full::<crate::msg::Float64MultiArray>(),
        ] {
            schema(&name).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }

    #[test]
    fn a_message_is_its_cdr_with_the_little_endian_header() {
        let msg = crate::msg::StringMsg { data: "ab".into() };
        // Header, then the string: length 3 (with its NUL), bytes, NUL.
        assert_eq!(
            cdr_bytes(&msg).expect("encodes"),
            [0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', 0]
        );
    }

    #[test]
    fn a_bag_counts_what_it_wrote_by_topic() {
        let mut bag = Bag::new(std::io::Cursor::new(Vec::new())).expect("a bag");
        let js = JointState::default();
        for t in 0..3 {
            bag.write("/joint_states", &js, t).expect("written");
        }
        bag.write("/tf", &TfMessage::default(), 5).expect("written");
        let written = bag.finish().expect("finished");
        assert_eq!(written.get("/joint_states"), Some(&3));
        assert_eq!(written.get("/tf"), Some(&1));
    }
}
