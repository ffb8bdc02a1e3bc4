"""A ROS 2 peer of ros-bridge over Eclipse Cyclone DDS (not ours): the
types by ROS 2's wire names, as rmw_cyclonedds spells them.

    ros2_peer.py watch UNTIL_FILE       read every topic; check the URDF's tip
    ros2_peer.py control SCENARIO ...   drive the robot over /desired_*

Prints one JSON object on stdout: what it saw and what it checked. The
Rust test (tests/tests/suite/ros2.rs) asserts on it.
"""

import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass

import numpy as np
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float32, float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


def ros(pkg, name):
    return f"{pkg}::msg::dds_::{name}_"


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename=ros("std_msgs", "Header")):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename=ros("sensor_msgs", "JointState")):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


@dataclass
class Vector3(IdlStruct, typename=ros("geometry_msgs", "Vector3")):
    x: float64
    y: float64
    z: float64


@dataclass
class Point(IdlStruct, typename=ros("geometry_msgs", "Point")):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename=ros("geometry_msgs", "Quaternion")):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Transform(IdlStruct, typename=ros("geometry_msgs", "Transform")):
    translation: Vector3
    rotation: Quaternion


@dataclass
class TransformStamped(IdlStruct, typename=ros("geometry_msgs", "TransformStamped")):
    header: Header
    child_frame_id: str
    transform: Transform


@dataclass
class TFMessage(IdlStruct, typename=ros("tf2_msgs", "TFMessage")):
    transforms: sequence[TransformStamped]


@dataclass
class Pose(IdlStruct, typename=ros("geometry_msgs", "Pose")):
    position: Point
    orientation: Quaternion


@dataclass
class PoseStamped(IdlStruct, typename=ros("geometry_msgs", "PoseStamped")):
    header: Header
    pose: Pose


@dataclass
class String(IdlStruct, typename=ros("std_msgs", "String")):
    data: str


@dataclass
class ColorRGBA(IdlStruct, typename=ros("std_msgs", "ColorRGBA")):
    r: float32
    g: float32
    b: float32
    a: float32


@dataclass
class CompressedImage(IdlStruct, typename=ros("sensor_msgs", "CompressedImage")):
    header: Header
    format: str
    data: sequence[uint8]


@dataclass
class UVCoordinate(IdlStruct, typename=ros("visualization_msgs", "UVCoordinate")):
    u: float32
    v: float32


@dataclass
class MeshFile(IdlStruct, typename=ros("visualization_msgs", "MeshFile")):
    filename: str
    data: sequence[uint8]


@dataclass
class Marker(IdlStruct, typename=ros("visualization_msgs", "Marker")):
    header: Header
    ns: str
    id: int32
    type: int32
    action: int32
    pose: Pose
    scale: Vector3
    color: ColorRGBA
    lifetime: Duration
    frame_locked: bool
    points: sequence[Point]
    colors: sequence[ColorRGBA]
    texture_resource: str
    texture: CompressedImage
    uv_coordinates: sequence[UVCoordinate]
    text: str
    mesh_resource: str
    mesh_file: MeshFile
    mesh_use_embedded_materials: bool


@dataclass
class MarkerArray(IdlStruct, typename=ros("visualization_msgs", "MarkerArray")):
    markers: sequence[Marker]


@dataclass
class KeyValue(IdlStruct, typename=ros("diagnostic_msgs", "KeyValue")):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename=ros("diagnostic_msgs", "DiagnosticStatus")):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename=ros("diagnostic_msgs", "DiagnosticArray")):
    header: Header
    status: sequence[DiagnosticStatus]


@dataclass
class NotAPose(IdlStruct, typename=ros("geometry_msgs", "PoseStamped")):
    """What a broken peer sends on /desired_position: the right type name,
    bytes that are not a PoseStamped."""

    data: sequence[uint8]


SENSOR = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(100))
LATCHED = Qos(
    Policy.Reliability.Reliable(1_000_000_000),
    Policy.Durability.TransientLocal,
    Policy.History.KeepLast(1),
)
RELIABLE = Qos(Policy.Reliability.Reliable(1_000_000_000), Policy.History.KeepLast(100))


def ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def matrix(t):
    """parent_from_child of a geometry_msgs/Transform, 4×4."""
    q = t.rotation
    x, y, z, w = q.x, q.y, q.z, q.w
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = [t.translation.x, t.translation.y, t.translation.z]
    return m


class Graph:
    """The peer's readers of every topic the bridge publishes."""

    def __init__(self):
        self.dp = DomainParticipant(0)
        dp = self.dp

        def reader(topic, kind, qos):
            return DataReader(dp, Topic(dp, "rt" + topic, kind), qos=qos)

        self.readers = {
            "/joint_states": reader("/joint_states", JointState, SENSOR),
            "/tf": reader("/tf", TFMessage, SENSOR),
            "/tf_static": reader("/tf_static", TFMessage, LATCHED),
            "/robot_description": reader("/robot_description", String, LATCHED),
            "/end_effector_pose": reader("/end_effector_pose", PoseStamped, SENSOR),
            "/needle_bridge/targets": reader("/needle_bridge/targets", MarkerArray, LATCHED),
            "/diagnostics": reader("/diagnostics", DiagnosticArray, RELIABLE),
        }
        self.seen = {topic: [] for topic in self.readers}
        self.kinds = {topic: r.topic.data_type for topic, r in self.readers.items()}

    def read(self):
        for topic, r in self.readers.items():
            # Only data: a writer that leaves is told as an InvalidSample.
            kind = self.kinds[topic]
            self.seen[topic].extend(m for m in r.take(256) if isinstance(m, kind))

    def last(self, topic):
        return self.seen[topic][-1] if self.seen[topic] else None

    def writer(self, topic, kind):
        return DataWriter(self.dp, Topic(self.dp, "rt" + topic, kind), qos=RELIABLE)


def urdf_tips(graph):
    """Loads /robot_description into yourdfpy and computes the tip of every
    /joint_states; compares each with /tf's needle_tip and, through /tf's
    scanner → robot_base, with /end_effector_pose of the same stamp."""
    import yourdfpy

    description = graph.last("/robot_description")
    with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as f:
        f.write(description.data)
        path = f.name
    robot = yourdfpy.URDF.load(path, load_meshes=False, build_scene_graph=True)
    tips = {}
    scanner_from_robot = None
    for m in graph.seen["/tf"]:
        for t in m.transforms:
            if t.header.frame_id == "robot_base" and t.child_frame_id == "needle_tip":
                tips[ns(t.header.stamp)] = matrix(t.transform)[:3, 3]
            if t.header.frame_id == "scanner" and t.child_frame_id == "robot_base":
                scanner_from_robot = matrix(t.transform)
    poses = {ns(p.header.stamp): p for p in graph.seen["/end_effector_pose"]}
    worst_tf = 0.0
    worst_pose = 0.0
    compared = 0
    for js in graph.seen["/joint_states"]:
        stamp = ns(js.header.stamp)
        if stamp not in tips or stamp not in poses or scanner_from_robot is None:
            continue
        robot.update_cfg(dict(zip(js.name, js.position)))
        tip_robot = robot.get_transform("needle_tip", "robot_base")[:3, 3]
        worst_tf = max(worst_tf, float(np.linalg.norm(tip_robot - tips[stamp])))
        p = poses[stamp].pose.position
        tip_scanner = (scanner_from_robot @ np.append(tip_robot, 1.0))[:3]
        worst_pose = max(worst_pose, float(np.linalg.norm(tip_scanner - [p.x, p.y, p.z])))
        compared += 1
    return {
        "joints": [j.name for j in robot.robot.joints],
        "compared": compared,
        "worst_tf_m": worst_tf,
        "worst_pose_m": worst_pose,
    }


def summary(graph):
    out = {}
    for topic, msgs in graph.seen.items():
        entry = {"count": len(msgs)}
        stamps = []
        for m in msgs:
            if hasattr(m, "header"):
                stamps.append(ns(m.header.stamp))
            elif hasattr(m, "transforms") and m.transforms:
                stamps.append(ns(m.transforms[0].header.stamp))
        if stamps:
            entry["first_ns"] = stamps[0]
            entry["last_ns"] = stamps[-1]
        out[topic] = entry
    pose = graph.last("/end_effector_pose")
    if pose is not None:
        p = pose.pose.position
        out["/end_effector_pose"]["last_m"] = [p.x, p.y, p.z]
        out["/end_effector_pose"]["frame_id"] = pose.header.frame_id
    js = graph.last("/joint_states")
    if js is not None:
        out["/joint_states"]["names"] = list(js.name)
        out["/joint_states"]["frame_id"] = js.header.frame_id
    out["/tf"]["pairs"] = sorted(
        {f"{t.header.frame_id}>{t.child_frame_id}" for m in graph.seen["/tf"] for t in m.transforms}
    )
    out["/tf_static"]["pairs"] = sorted(
        {f"{t.header.frame_id}>{t.child_frame_id}" for m in graph.seen["/tf_static"] for t in m.transforms}
    )
    targets = graph.last("/needle_bridge/targets")
    if targets is not None:
        out["/needle_bridge/targets"]["texts"] = [m.text for m in targets.markers if m.text]
        out["/needle_bridge/targets"]["frames"] = sorted({m.header.frame_id for m in targets.markers})
    # Every status /diagnostics said, each once: "name: LEVEL message".
    out["/diagnostics"]["said"] = sorted(
        {f"{s.name}: {s.level} {s.message}" for m in graph.seen["/diagnostics"] for s in m.status}
    )
    diagnostics = graph.last("/diagnostics")
    if diagnostics is not None:
        out["/diagnostics"]["status"] = {
            s.name: {"level": s.level, "message": s.message, "values": {v.key: v.value for v in s.values}}
            for s in diagnostics.status
        }
    return out


def watch(until_file):
    """Reads until `until_file` exists (the test writes it once the run
    ended), then a second more for what is still on its way."""
    graph = Graph()
    while not os.path.exists(until_file):
        graph.read()
        time.sleep(0.01)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        graph.read()
        time.sleep(0.01)
    result = summary(graph)
    result["urdf"] = urdf_tips(graph) if graph.last("/robot_description") else None
    return result


def tip_scanner(graph):
    p = graph.last("/end_effector_pose")
    return None if p is None else np.array([p.pose.position.x, p.pose.position.y, p.pose.position.z])


def insertion(graph):
    js = graph.last("/joint_states")
    return None if js is None else js.position[2]


def wait_for(graph, what, condition, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        graph.read()
        if condition():
            return True
        time.sleep(0.01)
    raise SystemExit(f"timed out after {timeout_s} s waiting for {what}")


def settled(graph, timeout_s=10.0, still_m=2e-6, over_s=0.5):
    """Waits until the tip has moved less than still_m over over_s."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        graph.read()
        start = tip_scanner(graph)
        t0 = time.monotonic()
        while time.monotonic() - t0 < over_s:
            graph.read()
            time.sleep(0.01)
        now = tip_scanner(graph)
        if start is not None and now is not None and np.linalg.norm(now - start) < still_m:
            return now
    raise SystemExit("the tip did not come to rest")


def pose_stamped(frame, xyz_m):
    x, y, z = xyz_m
    return PoseStamped(
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id=frame),
        pose=Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
    )


def control(targets_scanner_m, target_robot_m):
    """Targets in both frames, reached; STOP, ABORT and RETRACT mid-motion;
    malformed and refused input. Each step records what it saw."""
    graph = Graph()
    position = graph.writer("/desired_position", PoseStamped)
    command = graph.writer("/desired_command", String)
    garbage = graph.writer("/desired_position", NotAPose)
    wait_for(graph, "the first /end_effector_pose", lambda: tip_scanner(graph) is not None, 30)
    # The writers matched before anything is sent.
    wait_for(graph, "the bridge's subscriptions", lambda: len(position.get_matched_subscriptions()) > 0, 30)
    time.sleep(0.5)
    steps = []

    def converged():
        targets = graph.last("/needle_bridge/targets")
        return 0 if targets is None else sum(m.text.endswith(": converged") for m in targets.markers)

    def reach(frame, xyz_m):
        # Reached: one more target shown converged, and the tip at rest.
        before = converged()
        position.write(pose_stamped(frame, xyz_m))
        wait_for(graph, f"a target at {xyz_m} ({frame}) converged", lambda: converged() > before, 60)
        rest = settled(graph)
        steps.append({"step": f"reach {frame}", "converged_before": before, "converged_after": converged(), "tip_m": list(rest)})

    def interrupt(word):
        # A far target, then the word while the robot moves toward it.
        before = tip_scanner(graph)
        converged_before = converged()
        position.write(pose_stamped("scanner", targets_scanner_m[1]))
        wait_for(graph, "motion", lambda: np.linalg.norm(tip_scanner(graph) - before) > 2e-3, 30)
        command.write(String(data=word))
        rest = settled(graph)
        time.sleep(1.0)
        graph.read()
        later = tip_scanner(graph)
        steps.append(
            {
                "step": word,
                "moved_after_rest_m": float(np.linalg.norm(later - rest)),
                "moved_before_rest_m": float(np.linalg.norm(rest - before)),
                "converged_before": converged_before,
                "converged_after": converged(),
            }
        )

    reach("scanner", targets_scanner_m[0])
    reach("robot_base", target_robot_m)
    interrupt("STOP")
    interrupt("ABORT")
    # RETRACT: the insertion alone goes back.
    reach("scanner", targets_scanner_m[0])
    inserted = insertion(graph)
    command.write(String(data="RETRACT"))
    wait_for(graph, "the needle drawn back", lambda: insertion(graph) < inserted - 1e-3, 30)
    rest = settled(graph)
    time.sleep(1.0)
    graph.read()
    steps.append(
        {
            "step": "RETRACT",
            "inserted_m": inserted,
            "insertion_m": insertion(graph),
            "moved_after_rest_m": float(np.linalg.norm(tip_scanner(graph) - rest)),
        }
    )
    # Refused and malformed: none moves the robot, none stops the bridge.
    before = tip_scanner(graph)
    position.write(pose_stamped("map", targets_scanner_m[0]))
    position.write(pose_stamped("scanner", [math.nan, 0.0, 0.0]))
    position.write(pose_stamped("scanner", [5.0, 5.0, 5.0]))
    command.write(String(data="DANCE"))
    garbage.write(NotAPose(data=[1, 2, 3]))
    time.sleep(1.5)
    graph.read()
    steps.append({"step": "refused", "moved_m": float(np.linalg.norm(tip_scanner(graph) - before))})
    # Still alive: one more target after all that.
    reach("scanner", targets_scanner_m[1])
    graph.read()
    result = summary(graph)
    result["steps"] = steps
    return result


def main():
    mode = sys.argv[1]
    if mode == "watch":
        result = watch(sys.argv[2])
    elif mode == "control":
        spec = json.loads(sys.argv[2])
        result = control(spec["scanner_m"], spec["robot_m"])
    else:
        raise SystemExit(f"unknown mode {mode}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
