"""A robot that is not ours, for the tests: a ros2_control-style driver
over Eclipse Cyclone DDS, and a PlusServer-style OpenIGTLink tracker
watching it.

The driver takes std_msgs/Float64MultiArray position commands on its
command topic (a forward_command_controller), moves its motors after them
with a first-order lag, and publishes the motors' positions on
/joint_states at its own rate (a joint_state_broadcaster), stamped with
their acquisition time. Behind each motor the joint has backlash, a scale
and an offset, and lags again: what the markers see, not what the drives
read.

The tracker server sends, at its rate and its latency late, one TRANSFORM
per marker (Marker<i>ToTracker) and one for the needle tip
(NeedleTipToTracker), all stamped with the frame's acquisition, from the
robot's true joints at that moment, with noise.

It reads /needle_bridge/targets and, the moment a target is shown ended,
notes its own true tip's distance from it; and /diagnostics, noting what
it says of the drives while they are stale.

    ros2_robot.py SPEC.json

SPEC: {"port", "bind_all", "until_file", "joint_names", "signs", "offsets",
"command_topic", "joint_states_topic", "publish_hz", "tracker_hz",
"latency_ms", "seed", "pause_file", "pause_s", "targets_out",
"target_joints", "stop_file", "stop_target_joints", "fault_file",
"restart_file"}: once pause_file
appears, the driver publishes no joint states for pause_s (a driver that
stalls) the next time the loop's commands move it; once stop_file appears, it sends a target on /desired_position
(where its tip is at stop_target_joints) and, once it moves, STOP on
/desired_command, and notes how far it moved after. Faults: see `Faults`.
Prints one JSON object on stdout at the end.
"""

import json
import math
import os
import socket
import sys
import time
from dataclasses import dataclass

import numpy as np
import pyigtl
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, sequence, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ros2_peer import (
    LATCHED,
    RELIABLE,
    SENSOR,
    DiagnosticArray,
    Header,
    JointState,
    MarkerArray,
    PoseStamped,
    String,
    Time,
    pose_stamped,
    ros,
)


@dataclass
class MultiArrayDimension(IdlStruct, typename=ros("std_msgs", "MultiArrayDimension")):
    label: str
    size: uint32
    stride: uint32


@dataclass
class MultiArrayLayout(IdlStruct, typename=ros("std_msgs", "MultiArrayLayout")):
    dim: sequence[MultiArrayDimension]
    data_offset: uint32


@dataclass
class Float64MultiArray(IdlStruct, typename=ros("std_msgs", "Float64MultiArray")):
    layout: MultiArrayLayout
    data: sequence[float64]


@dataclass
class InterfaceValue(IdlStruct, typename=ros("control_msgs", "InterfaceValue")):
    interface_names: sequence[str]
    values: sequence[float64]


@dataclass
class DynamicJointState(IdlStruct, typename=ros("control_msgs", "DynamicJointState")):
    header: Header
    joint_names: sequence[str]
    interface_values: sequence[InterfaceValue]


# The robot's truth, in our joints' terms (mm, rad, mm) where a joint is
# named: translation, rotation, insertion. The driver's own units are m
# and rad.
EXIT_ANGLE_DEG = 44.0
# scanner_from_robot: roll, pitch, yaw (degrees) and origin (mm).
ROBOT_RPY_DEG = (4.0, -3.0, 12.0)
ROBOT_ORIGIN_MM = (12.0, -25.0, 40.0)
# The markers on the end-effector, in its frame (mm).
MARKERS_MM = np.array([[32.0, 4.0, 12.0], [-6.0, 30.0, 22.0], [-28.0, -12.0, 6.0], [9.0, -31.0, 17.0]])
# Per joint, in the driver's units: backlash, scale and offset of the
# joint behind its motor.
BACKLASH = {"translation": 0.0002, "rotation": math.radians(0.2), "insertion": 0.00015}
SCALE = {"translation": 1.02, "rotation": 0.985, "insertion": 1.015}
OFFSET = {"translation": 0.0006, "rotation": math.radians(0.4), "insertion": -0.0005}
MOTOR_LAG_S = 0.02
JOINT_LAG_S = 0.03
MARKER_NOISE_MM = 0.1
TIP_NOISE_MM = 0.15


def rotation(rpy_deg):
    r, p, y = (math.radians(a) for a in rpy_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


SCANNER_FROM_ROBOT = np.eye(4)
SCANNER_FROM_ROBOT[:3, :3] = rotation(ROBOT_RPY_DEG)
SCANNER_FROM_ROBOT[:3, 3] = ROBOT_ORIGIN_MM


class Driver:
    """The motors after the commands; the joints behind the motors."""

    def __init__(self, spec):
        self.names = spec["joint_names"]
        self.signs = spec["signs"]
        self.offsets = spec["offsets"]
        self.kinds = spec["joint_kinds"]
        self.command = None
        self.motor = np.zeros(3)
        self.output = np.zeros(3)  # after the backlash
        self.backlash = [BACKLASH[k] for k in self.kinds]
        self.scale = [SCALE[k] for k in self.kinds]
        self.offset = [OFFSET[k] for k in self.kinds]
        self.joint = np.array(self.offset)
        self.commands = 0
        # When each command was taken (monotonic s, this host's clock, as
        # the bridge's), the motors' true speed and place then, the command
        # (ours: mm/s, °/s, mm/s; mm, °, mm), and when it was written: a
        # hold's transit from its writer, the speed it found, the commands
        # it was late to take, and where the motors came to rest.
        self.arrivals = []
        self.last_moved_by_command = None
        self.stalled = None  # a motor that no longer follows its command

    def on_command(self, data, now, written):
        if len(data) == 3 and all(math.isfinite(v) for v in data):
            if self.command is None or np.abs(np.array(data) - self.command).max() > 1e-9:
                self.last_moved_by_command = now
            self.arrivals.append(
                [
                    now,
                    *self.true_motor_speed(),
                    *self.ours(self.motor),
                    *self.ours(np.array(data)),
                    written,
                ]
            )
            self.command = np.array(data)
            self.commands += 1

    def step(self, dt):
        """Advances `dt` s, in steps of at most a millisecond: each first-
        order update follows the value at the step's end, so a long step
        would lead the motion it models by part of itself."""
        n = max(1, math.ceil(dt / 0.001))
        for _ in range(n):
            self.advance(dt / n)

    def advance(self, dt):
        if self.command is not None:
            held = None if self.stalled is None else self.motor[self.stalled]
            self.motor += (self.command - self.motor) * (1 - math.exp(-dt / MOTOR_LAG_S))
            if held is not None:
                self.motor[self.stalled] = held
        for k in range(3):
            half = self.backlash[k] / 2
            if self.motor[k] - self.output[k] > half:
                self.output[k] = self.motor[k] - half
            elif self.output[k] - self.motor[k] > half:
                self.output[k] = self.motor[k] + half
        goal = np.array([self.scale[k] * self.output[k] + self.offset[k] for k in range(3)])
        self.joint += (goal - self.joint) * (1 - math.exp(-dt / JOINT_LAG_S))

    def true_motor_speed(self):
        """The motors' speed now in our joints' terms (mm/s, °/s, mm/s): a
        first-order motor's is its distance to its command over its lag."""
        if self.command is None:
            return [0.0, 0.0, 0.0]
        return [(c - m) / MOTOR_LAG_S for c, m in zip(self.ours(self.command), self.ours(self.motor))]

    def ours(self, driver_values):
        """Driver values (m, rad) in our joints' terms and order
        (mm, °, mm: translation, rotation, insertion)."""
        ours = {}
        for k in range(3):
            si = (driver_values[k] - self.offsets[k]) / self.signs[k]
            kind = self.kinds[k]
            ours[kind] = math.degrees(si) if kind == "rotation" else si * 1e3
        return [ours["translation"], ours["rotation"], ours["insertion"]]

    def true_joints(self):
        """Ours (mm, rad, mm) by kind, from the joints' driver values,
        through the same mapping the configuration gives the loop."""
        ours = {}
        for k in range(3):
            si = (self.joint[k] - self.offsets[k]) / self.signs[k]
            kind = self.kinds[k]
            ours[kind] = si if kind == "rotation" else si * 1e3
        return ours["translation"], ours["rotation"], ours["insertion"]


def marker_frame_home():
    """The markers' three-point frame (the calibration's marker frame: the
    centroid of m1…m3, x along m2 − m1, m3 in the x–y plane) at home, in
    the robot frame, which is the end-effector's at home."""
    m1, m2, m3 = MARKERS_MM[:3]
    x = (m2 - m1) / np.linalg.norm(m2 - m1)
    z = np.cross(x, m3 - m1)
    z /= np.linalg.norm(z)
    frame = np.eye(4)
    frame[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    frame[:3, 3] = (m1 + m2 + m3) / 3.0
    return frame


def transmissions_truth(spec):
    """Each joint's transmission in our terms, as temporal calibration
    measures it: joint = scale · encoder + offset − side · backlash / 2,
    offset and backlash in mm (° for rotation). The driver's joint is
    scale · (motor ∓ backlash / 2) + offset in its own units; ours is
    (driver − mapping offset) / sign."""
    out = {}
    for k, kind in enumerate(spec["joint_kinds"]):
        sign, mapped = spec["signs"][k], spec["offsets"][k]
        scale = SCALE[kind]
        unit = math.degrees(1.0) if kind == "rotation" else 1e3
        out[kind] = {
            "scale": scale,
            "offset": ((scale - 1.0) * mapped + OFFSET[kind]) / sign * unit,
            "backlash": scale * BACKLASH[kind] * unit,
        }
    return out


def end_effector(t_mm, theta):
    c, s = math.cos(theta), math.sin(theta)
    m = np.eye(4)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[2, 3] = t_mm
    return SCANNER_FROM_ROBOT @ m


def tip_scanner(t_mm, theta, insertion_mm):
    a = math.radians(EXIT_ANGLE_DEG)
    radial = insertion_mm * math.sin(a)
    tip = np.array([-radial * math.cos(theta), -radial * math.sin(theta), t_mm + insertion_mm * math.cos(a), 1.0])
    return (SCANNER_FROM_ROBOT @ tip)[:3]


def frame(driver, rng):
    """Each tool's position in scanner coordinates, with noise."""
    t, theta, insertion = driver.true_joints()
    ee = end_effector(t, theta)
    markers = [(ee @ np.append(p, 1.0))[:3] + rng.normal(0, MARKER_NOISE_MM, 3) for p in MARKERS_MM]
    tip = tip_scanner(t, theta, insertion) + rng.normal(0, TIP_NOISE_MM, 3)
    return markers, tip


def send_frame(server, acquired_s, markers, tip):
    tools = [(f"Marker{i + 1}ToTracker", p) for i, p in enumerate(markers)]
    tools.append(("NeedleTipToTracker", tip))
    for i, (name, p) in enumerate(tools):
        m = np.eye(4)
        m[:3, 3] = p
        message = pyigtl.TransformMessage(m, device_name=name, timestamp=acquired_s)
        message.header_version = 2
        message.metadata = {"TransformStatus": "OK"}
        server.send_message(message, wait=False)


def watch_sending(server):
    """How late each frame's last message (the tip) leaves the server after
    its acquisition: (acquired wall s, late s). pyigtl queues a message and
    its communication thread sends it, so the tracker's true latency is the
    queue's too, and a busy machine's moves it. The moment is taken as the
    bytes go to the socket: after `sendall` returns, this thread waits for
    Python's lock behind the robot's loop (up to its 5 ms switch interval,
    longer when busy) with the message already on its way, and a clock
    read then would put the latency late by that wait."""
    late = []
    send = server._send_queued_message_from_socket

    class Stamped:
        """The client's socket, noting when its last `sendall` began."""

        def __init__(self, sock):
            self.sock, self.at = sock, None

        def sendall(self, data):
            self.at = time.time()
            return self.sock.sendall(data)

    def timed(sock):
        with server.lock_outgoing_messages:
            head = server.outgoing_messages[0] if server.outgoing_messages else None
        stamped = Stamped(sock)
        sent = send(stamped)
        if sent and head is not None and head.device_name == "NeedleTipToTracker":
            late.append((head.timestamp, stamped.at - head.timestamp))
        return sent

    server._send_queued_message_from_socket = timed
    return late


class Stop:
    """A target sent over ROS 2, then STOP once the robot moves toward it;
    how far the motors moved before, and in the 3 s after they came to rest
    (the runs after it move the robot again)."""

    WATCHED_S = 3.0

    def __init__(self, spec, position, command):
        self.file = spec.get("stop_file")
        self.joints = spec.get("stop_target_joints")
        self.position, self.command = position, command
        self.state, self.motor0, self.settled = None, None, None
        self.moved_before = 0.0
        self.moved_after_rest = 0.0
        self.last_motor, self.still_since, self.settled_at = None, None, None
        self.file_seen_at = None

    def step(self, now, motor, loop_read_at):
        # Once the file is there, and the loop reads the drives since
        # (`loop_read_at`: when its /diagnostics last counted our joint
        # states; the robot outlives the loop's runs) and its bridge reads
        # both topics (DDS has matched it): sent before, a target or a STOP
        # would reach nobody.
        if self.file_seen_at is None and self.file and os.path.exists(self.file):
            self.file_seen_at = now
        read = loop_read_at is not None and self.file_seen_at is not None and loop_read_at > self.file_seen_at
        heard = self.position.get_matched_subscriptions() and self.command.get_matched_subscriptions()
        if self.state is None and read and heard:
            x, y, z = (float(v) for v in tip_scanner(*self.joints) * 1e-3)
            self.position.write(pose_stamped("scanner", (x, y, z)))
            self.state, self.motor0 = "sent", motor.copy()
        elif self.state == "sent" and np.abs(motor - self.motor0).max() > 0.002:
            self.command.write(String(data="STOP"))
            self.moved_before = float(np.abs(motor - self.motor0).max())
            self.state, self.last_motor, self.still_since = "stopped", motor.copy(), now
        elif self.state == "stopped":
            # At rest: no motion above 1 µm (or µrad) for half a second.
            if np.abs(motor - self.last_motor).max() > 1e-6:
                self.last_motor, self.still_since = motor.copy(), now
            elif now - self.still_since > 0.5:
                self.state, self.settled, self.settled_at = "settled", motor.copy(), now
        elif self.state == "settled" and now - self.settled_at <= self.WATCHED_S:
            self.moved_after_rest = max(self.moved_after_rest, float(np.abs(motor - self.settled).max()))

    def result(self, motor):
        if self.state is None:
            return None
        return {
            "state": self.state,
            "moved_before": self.moved_before,
            "moved_after_rest": None if self.settled is None else self.moved_after_rest,
        }


class Restart:
    """The driver restarted, as a new process does: its joint states from a
    new DDS writer, while the motors stand. Then a target over ROS 2 a
    second later; how many commands came in the 4 s after the restart, and
    how far the motors moved then."""

    WATCHED_S = 4.0

    def __init__(self, spec, position):
        self.file = spec.get("restart_file")
        self.joints = spec.get("stop_target_joints")
        self.position = position
        self.at, self.motor0, self.commands0, self.target_sent = None, None, None, False
        self.moved, self.commands = 0.0, 0

    def due(self):
        return self.at is None and self.file and os.path.exists(self.file)

    def restarted(self, now, driver):
        self.at, self.motor0, self.commands0 = now, driver.motor.copy(), driver.commands

    def step(self, now, driver):
        if self.at is None or now - self.at > self.WATCHED_S:
            return
        self.moved = max(self.moved, float(np.abs(driver.motor - self.motor0).max()))
        self.commands = driver.commands - self.commands0
        if not self.target_sent and now - self.at > 1.0:
            x, y, z = (float(v) for v in tip_scanner(*self.joints) * 1e-3)
            self.position.write(pose_stamped("scanner", (x, y, z)))
            self.target_sent = True

    def result(self, driver):
        if self.at is None:
            return None
        return {
            "target_sent": self.target_sent,
            "commands_after": self.commands,
            "moved_after": self.moved,
        }


class Faults:
    """Drive faults, one at a time, as the test arms them: each time
    `fault_file` holds a new JSON object {"id", "kind", "joint", "lasts_s",
    "after"}, the fault before ends and this one strikes, at once (`after`
    null) or once the joint's motor has moved `after` mm (° for rotation)
    up from the lowest it has been since armed (a motion to a target may
    first draw the needle back), and lasts `lasts_s` s (null: until the
    next; kind `clear` arms none). Kinds, as a drive fails:
    `stall` (the motor no longer follows, and reads where it stands),
    `encoder-freeze` (the motor moves, its reading stays), `encoder-loss`
    (the joint is missing from /joint_states), `limit` (its limit switch
    on, on /dynamic_joint_states), `silent` (the driver publishes no
    joint states at all: stale drives; `joint` only says which joint's
    motion sets it off). Each struck fault is
    recorded with when it struck and ended (monotonic ns, this host's
    clock, as the loop's)."""

    def __init__(self, spec, driver):
        self.file = spec.get("fault_file")
        self.kinds = driver.kinds
        self.armed = None
        self.seen_id = None
        self.active = None  # (fault, joint index, struck_ns, frozen reading)
        self.struck = []

    def step(self, driver):
        now_ns = time.monotonic_ns()
        if self.file and os.path.exists(self.file):
            try:
                fault = json.loads(open(self.file).read())
            except ValueError:
                fault = None  # being written
            if fault is not None and fault.get("id") != self.seen_id:
                # A new fault ends the one before; `clear` arms none.
                self.end(driver, now_ns)
                self.seen_id = fault["id"]
                self.armed = None if fault["kind"] == "clear" else fault
                print(f"fault {fault['id']}: {fault['kind']} armed", file=sys.stderr, flush=True)
        if self.armed is not None and self.active is None:
            k = self.kinds.index(self.armed["joint"])
            after = self.armed.get("after")
            unit = 1e3 if self.kinds[k] != "rotation" else math.degrees(1.0)
            # The lowest the motor has been since armed: a fault strikes on
            # the way up, as the needle goes in, not in a retract first.
            self.armed["from"] = min(self.armed.get("from", math.inf), float(driver.motor[k]))
            if after is None or (driver.motor[k] - self.armed["from"]) * unit >= after:
                self.active = (self.armed, k, now_ns, float(driver.motor[k]))
                print(f"fault {self.armed['id']}: {self.armed['kind']} of the {self.armed['joint']} struck at {driver.motor[k]:.5f} (up from {self.armed['from']:.5f})", file=sys.stderr, flush=True)
                self.armed = None
                self.struck.append({"kind": self.active[0]["kind"], "joint": self.active[0]["joint"], "struck_ns": now_ns})
                if self.active[0]["kind"] == "stall":
                    driver.stalled = k
        if self.active is not None:
            fault, _, struck_ns, _ = self.active
            lasts = fault.get("lasts_s")
            if lasts is not None and now_ns - struck_ns >= lasts * 1e9:
                self.end(driver, now_ns)

    def end(self, driver, now_ns):
        if self.active is not None:
            self.struck[-1]["ended_ns"] = now_ns
            if self.active[0]["kind"] == "stall":
                driver.stalled = None
            self.active = None

    def reading(self, names, motor):
        """The joint states' names and positions, as the faulty drive
        reads them."""
        names, positions = list(names), [float(v) for v in motor]
        if self.active is not None:
            fault, k, _, frozen = self.active
            if fault["kind"] == "encoder-freeze":
                positions[k] = frozen
            elif fault["kind"] == "encoder-loss":
                del names[k], positions[k]
        return names, positions

    def silent(self):
        """Whether the driver publishes no joint states now."""
        return self.active is not None and self.active[0]["kind"] == "silent"

    def limits(self):
        """Each joint's `limit` state interface: 1 at its switch."""
        out = [0.0, 0.0, 0.0]
        if self.active is not None and self.active[0]["kind"] == "limit":
            out[self.active[1]] = 1.0
        return out

    def result(self):
        return self.struck


def write_targets(path, joint_sets):
    """Targets in scanner coordinates where the true robot's tip is at
    these joints (mm, rad, mm)."""
    with open(path, "w") as f:
        f.write("id,x_mm,y_mm,z_mm\n")
        for i, (t, theta, insertion) in enumerate(joint_sets):
            x, y, z = tip_scanner(t, theta, insertion)
            f.write(f"{i + 1},{x:.4f},{y:.4f},{z:.4f}\n")


def main():
    spec = json.load(open(sys.argv[1]))
    if "targets_out" in spec:
        write_targets(spec["targets_out"], spec["target_joints"])
    rng = np.random.default_rng(spec.get("seed", 7))
    driver = Driver(spec)
    dp = DomainParticipant(0)
    commands = DataReader(dp, Topic(dp, "rt" + spec["command_topic"], Float64MultiArray), qos=RELIABLE)
    targets = DataReader(dp, Topic(dp, "rt/needle_bridge/targets", MarkerArray), qos=LATCHED)
    diagnostics = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=RELIABLE)
    # Where the bridge shows the needle: compared with the truth at each end.
    shown = DataReader(dp, Topic(dp, "rt/end_effector_pose", PoseStamped), qos=SENSOR)
    shown_tip = None
    desired_position = DataWriter(dp, Topic(dp, "rt/desired_position", PoseStamped), qos=RELIABLE)
    desired_command = DataWriter(dp, Topic(dp, "rt/desired_command", String), qos=RELIABLE)
    stop = Stop(spec, desired_position, desired_command)
    restart = Restart(spec, desired_position)
    faults = Faults(spec, driver)
    states_topic = Topic(dp, "rt" + spec["joint_states_topic"], JointState)
    states = DataWriter(dp, states_topic, qos=RELIABLE)
    interfaces = DataWriter(dp, Topic(dp, "rt/dynamic_joint_states", DynamicJointState), qos=RELIABLE)
    told_stale = []  # what /diagnostics said of the drives while stale
    loop_read_at = None  # when /diagnostics last counted joint states of ours
    restart_seen_at = None  # when the restart's file was first seen
    if spec.get("bind_all", False):
        # Another host's tracker: on this network's link, not its loopback.
        link = next(name for _, name in socket.if_nameindex() if name != "lo")
        server = pyigtl.OpenIGTLinkServer(port=spec["port"], local_server=False, iface=link.encode())
    else:
        server = pyigtl.OpenIGTLinkServer(port=spec["port"], local_server=True)
    sent_late = watch_sending(server)

    publish_period = 1.0 / spec["publish_hz"]
    tracker_period = 1.0 / spec["tracker_hz"]
    latency = spec["latency_ms"] * 1e-3
    pause_file, pause_s = spec.get("pause_file"), spec.get("pause_s", 0.0)
    paused_from = None
    pauses = 0
    start = last = time.monotonic()
    # Wall time at `start`: a reading and a frame are stamped at their
    # acquisition (the loop's `now`, when the motors were stepped), as a
    # ros2_control broadcaster stamps its cycle's time, not when they are
    # written (the loop's work between has been 22 ms).
    wall_at_start = time.time_ns()

    def wall_ns(monotonic_s):
        return wall_at_start + round((monotonic_s - start) * 1e9)

    next_publish, next_frame = start, start
    queued = []  # (send_at, acquired_wall_s, markers, tip)
    ended = {}
    published = frames = 0
    while not os.path.exists(spec["until_file"]):
        now = time.monotonic()
        # Each command takes effect when it was written (its DDS source
        # stamp, on this host's wall clock: the transit is well under a
        # millisecond), as a drive with a fast cycle of its own takes it,
        # not when this loop gets round to it (up to 20 ms later, two or
        # three together). One that DDS hands over only after the loop
        # has stepped the motors past its write time takes effect where
        # they were stepped to: late, and noted so (its write time too).
        taken = []
        for m in commands.take(64):
            if isinstance(m, Float64MultiArray):
                written = start + (m.sample_info.source_timestamp - wall_at_start) / 1e9
                taken.append((written, list(m.data)))
        for written, data in sorted(taken, key=lambda c: c[0]):
            at = min(max(written, last), now)
            driver.step(at - last)
            last = at
            driver.on_command(data, at, written)
        driver.step(now - last)
        last = now
        # The stall comes while the loop is driving the robot (a command
        # that moved it in the last 100 ms), so a target is in hand.
        driven = driver.last_moved_by_command is not None and now - driver.last_moved_by_command < 0.1
        if paused_from is None and pause_file and driven and os.path.exists(pause_file):
            paused_from = now
            pauses += 1
        paused = paused_from is not None and now - paused_from < pause_s
        if now >= next_publish:
            next_publish += publish_period
            if not paused and not faults.silent():
                wall = wall_ns(now)
                names, positions = faults.reading(driver.names, driver.motor)
                states.write(
                    JointState(
                        header=Header(stamp=Time(sec=wall // 1_000_000_000, nanosec=wall % 1_000_000_000), frame_id=""),
                        name=names,
                        position=positions,
                        velocity=[],
                        effort=[],
                    )
                )
                # As a joint_state_broadcaster: every state interface.
                interfaces.write(
                    DynamicJointState(
                        header=Header(stamp=Time(sec=wall // 1_000_000_000, nanosec=wall % 1_000_000_000), frame_id=""),
                        joint_names=list(driver.names),
                        interface_values=[
                            InterfaceValue(interface_names=["position", "limit"], values=[float(p), limit])
                            for p, limit in zip(driver.motor, faults.limits())
                        ],
                    )
                )
                published += 1
        if now >= next_frame:
            next_frame += tracker_period
            markers, tip = frame(driver, rng)
            queued.append((now + latency, wall_ns(now) / 1e9, markers, tip))
        while queued and queued[0][0] <= now:
            _, acquired, markers, tip = queued.pop(0)
            if server.is_connected():
                send_frame(server, acquired, markers, tip)
                frames += 1
        for pose in shown.take(64):
            if isinstance(pose, PoseStamped):
                p = pose.pose.position
                shown_tip = np.array([p.x, p.y, p.z]) * 1e3
        for array in targets.take(16):
            if not isinstance(array, MarkerArray):
                continue
            for marker in array.markers:
                if marker.ns != "target_labels":
                    continue
                state = marker.text.split(": ", 1)[1] if ": " in marker.text else marker.text
                if marker.id in ended or not (state.startswith("converged") or state.startswith("not converged")):
                    continue
                t, theta, insertion = driver.true_joints()
                tip = tip_scanner(t, theta, insertion)
                goal = next(
                    (np.array([s.pose.position.x, s.pose.position.y, s.pose.position.z]) * 1e3
                     for s in array.markers if s.ns == "targets" and s.id == marker.id),
                    None,
                )
                ended[marker.id] = {
                    "state": state,
                    "true_error_mm": float(np.linalg.norm(tip - goal)) if goal is not None else None,
                    "true_joints": [t, theta, insertion],
                    # /end_effector_pose against the truth, then (mm).
                    "shown_off_mm": float(np.linalg.norm(shown_tip - tip)) if shown_tip is not None else None,
                }
        stop.step(now, driver.motor, loop_read_at)
        # Once the loop reads the drives since the file came (its
        # /diagnostics count our joint states): a restart before would be
        # no restart of a driver it knew.
        if restart_seen_at is None and restart.due():
            restart_seen_at = now
        if restart.due() and loop_read_at is not None and loop_read_at > restart_seen_at:
            # A new process's writer in the old one's place (dropped with
            # its last reference, as a process's goes with it).
            states = DataWriter(dp, states_topic, qos=RELIABLE)
            restart.restarted(now, driver)
        restart.step(now, driver)
        faults.step(driver)
        for array in diagnostics.take(16):
            if isinstance(array, DiagnosticArray):
                told_stale.extend(
                    s.message for s in array.status if s.name == "needle_bridge: drives" and s.level == 3
                )
                # The loop reads the drives: its /diagnostics count joint
                # states of ours it processed.
                if any(
                    v.key == "joint_states processed" and int(v.value) > 0
                    for s in array.status
                    if s.name == "needle_bridge: accounting"
                    for v in s.values
                ):
                    loop_read_at = now
        time.sleep(0.002)
    server.stop()
    print(json.dumps({
        "targets": {str(k): v for k, v in sorted(ended.items())},
        "commands": driver.commands,
        "command_arrivals_s": driver.arrivals,
        "joint_states_published": published,
        "tracker_frames": frames,
        "joint_state_pauses": pauses,
        "drives_told_stale": told_stale,
        "stop": stop.result(driver.motor),
        "restart": restart.result(driver),
        "faults": faults.result(),
        "truth": {
            "exit_angle_deg": EXIT_ANGLE_DEG,
            "scanner_from_robot": SCANNER_FROM_ROBOT.tolist(),
            "robot_from_marker_home": marker_frame_home().tolist(),
            "latency_ms": spec["latency_ms"],
            # What the tracker truly delivered: from each frame's
            # acquisition to its last message's send (pyigtl sends from
            # its own thread, polled every 10 ms).
            "latency_sent_ms": 1e3 * float(np.mean([l for _, l in sent_late])) if sent_late else None,
            # Each frame's (acquired wall s, ms): the latency while a
            # calibration measured it, not the whole run's.
            "latency_sent": [[t, 1e3 * l] for t, l in sent_late],
            "transmissions": transmissions_truth(spec),
        },
    }))


if __name__ == "__main__":
    main()
