"""A scripted navigation client for the tests: it drives the robot over
OpenIGTLink with the ProstateBRP workflow, as 3D Slicer's ProstateBRP module
does, and checks every reply's type, name, code, order and echoed matrix.
Any mismatch raises, naming the step; the exit status is the verdict.

Built on pyigtl (framing, CRC, the message types); STATUS is the class of
slicer_client.py.

The control port carries the workflow's replies only: any viewer stream on
it fails the step that reads it. The viewers' streams are on VIEWER_PORT.

usage: navigation_client.py PORT VIEWER_PORT PLAN.json DIALECT SCENARIO...
  PLAN.json: {"clb": 4x4, "bad_clb": 4x4, "target": [x,y,z], "target2": [x,y,z],
              "far_target": [x,y,z], "retract_mm": L, "points": [[x,y,z], ...]}
  SCENARIO: workflow | errors | points
"""
import json
import sys
import time

import numpy as np
import pyigtl

from slicer_client import Recorder, StatusMessage, say

# What the bridge streams to viewers, on their own port: never on the
# control connection.
VIEWER = {"MarkerToScanner", "RobotToScanner", "NeedleToScanner", "TargetToScanner", "NeedleBridge"}


def kind(m):
    return m._message_type


def status(m):
    return (m.code, m.error_name, m.status_message)


class Nav:
    """One connection to the robot: it sends, and takes the workflow's
    replies in the order they came."""

    def __init__(self, port, announce_v2, name):
        self.name = name
        self.client = Recorder(host="127.0.0.1", port=port)
        deadline = time.time() + 20
        while not self.client.is_connected():
            if time.time() > deadline:
                raise AssertionError(f"{name}: could not connect to port {port}")
            time.sleep(0.01)
        self.seen = 0
        self.streamed = 0
        self.ids = 0
        if announce_v2:
            # As 3D Slicer does at connect: a version-2 STATUS with no name.
            s = StatusMessage(device_name="")
            s.header_version = 2
            s.code, s.error_name, s.status_message = 1, "", ""
            self.client.send_message(s, wait=True)

    def log(self):
        with self.client.lock_incoming_messages:
            return list(self.client.log)

    def workflow_messages(self):
        ms = [m for _, m in self.log()]
        streamed = [m.device_name for m in ms if m.device_name in VIEWER]
        if streamed:
            raise AssertionError(f"{self.name}: viewer streams on the control connection: {sorted(set(streamed))}")
        return ms

    def take(self, n, what, timeout=15, after_stream=False):
        """The next `n` workflow messages. With `after_stream`, the replies to
        something just sent: positions streamed unasked while the needle
        moves may come before them (never among them: one request's replies
        go out together), and are skipped and counted."""
        deadline = time.time() + timeout
        while True:
            ms = self.workflow_messages()
            while (after_stream and self.seen < len(ms) and kind(ms[self.seen]) == "TRANSFORM"
                   and ms[self.seen].device_name == "CURRENT_POSITION"):
                self.seen += 1
                self.streamed += 1
            # No scenario lets a motion time out: a TIME_OUT among what
            # arrived is the failure to report, not a reply out of shape.
            for m in ms[self.seen:self.seen + n]:
                if kind(m) == "STATUS" and m.code == 7:
                    raise AssertionError(
                        f"{self.name}: {what}: the robot reported {m.device_name} {status(m)} (a motion timed out)")
            if len(ms) - self.seen >= n:
                got = ms[self.seen:self.seen + n]
                self.seen += n
                return got
            if time.time() > deadline:
                new = [(kind(m), m.device_name) for m in ms[self.seen:]]
                raise AssertionError(f"{self.name}: {what}: expected {n} replies, got {new}")
            time.sleep(0.01)

    def quiet(self, seconds, what):
        """Nothing of the workflow arrives unasked for `seconds`."""
        time.sleep(seconds)
        extra = self.workflow_messages()[self.seen:]
        if extra:
            raise AssertionError(f"{self.name}: {what}: unasked {[(kind(m), m.device_name) for m in extra]}")

    def send(self, m):
        self.client.send_message(m, wait=True)

    def next_id(self):
        self.ids += 1
        return f"{self.ids:04d}"

    def cmd(self, phase, now=None, code=1, name_code=True):
        """CMD_<id> `phase`: ACK_<id> with the text, CURRENT_STATUS with the
        phase the robot is now in, then (when `name_code`) STATUS `phase`."""
        qid = self.next_id()
        self.send(pyigtl.StringMessage(phase, device_name=f"CMD_{qid}"))
        n = 3 if name_code else 2
        got = self.take(n, f"CMD_{qid} {phase}", after_stream=True)
        ack, current = got[0], got[1]
        expect(kind(ack) == "STRING" and ack.device_name == f"ACK_{qid}" and ack.string == phase,
               f"{phase}: first reply {kind(ack)} {ack.device_name} {getattr(ack, 'string', '')!r}")
        expect(kind(current) == "STATUS" and current.device_name == "CURRENT_STATUS"
               and current.code == 1 and current.error_name == (now or phase),
               f"{phase}: CURRENT_STATUS {status(current) if kind(current) == 'STATUS' else kind(current)}, expected {now or phase}")
        if name_code:
            s = got[2]
            expect(kind(s) == "STATUS" and s.device_name == phase[:20] and s.code == code,
                   f"{phase}: phase STATUS {kind(s)} {s.device_name} {status(s) if kind(s) == 'STATUS' else ''}, expected code {code}")
            return s
        return None

    def transform(self, prefix, matrix):
        qid = self.next_id()
        m = pyigtl.TransformMessage(np.array(matrix, dtype=float), device_name=f"{prefix}_{qid}")
        self.send(m)
        return qid, m

    def calibrate(self, matrix, code):
        qid, sent = self.transform("CLB", matrix)
        ack, s = self.take(2, f"CLB_{qid}")
        expect(kind(ack) == "TRANSFORM" and ack.device_name == f"ACK_{qid}", f"CLB: {kind(ack)} {ack.device_name}")
        expect(np.allclose(ack.matrix, np.float32(sent.matrix), atol=1e-5), f"CLB: echo {ack.matrix} of {sent.matrix}")
        expect(kind(s) == "STATUS" and s.device_name == "CALIBRATION" and s.code == code,
               f"CLB: STATUS {s.device_name} {status(s)}, expected {code}")
        return s

    def target(self, point, code):
        matrix = np.eye(4)
        matrix[:3, 3] = point
        qid, sent = self.transform("TGT", matrix)
        n = 3 if code == 1 else 2
        got = self.take(n, f"TGT_{qid}", after_stream=True)
        ack, s = got[0], got[1]
        expect(kind(ack) == "TRANSFORM" and ack.device_name == f"ACK_{qid}", f"TGT: {kind(ack)} {ack.device_name}")
        expect(np.allclose(ack.matrix, np.float32(matrix), atol=1e-4), "TGT: echo")
        expect(kind(s) == "STATUS" and s.device_name == "TARGET" and s.code == code,
               f"TGT: STATUS {s.device_name} {status(s)}, expected {code}")
        if code == 1:
            pose = got[2]
            expect(kind(pose) == "TRANSFORM" and pose.device_name == "TARGET", f"TGT: {kind(pose)} {pose.device_name}")
            tip = pose.matrix[:3, 3]
            expect(np.linalg.norm(tip - point) < 1e-3, f"TGT: reachable pose's tip {tip}, target {point}")
            return s, pose.matrix
        return s, None

    def poll(self):
        """STRING CURRENT_POSITION: the pose, IS_IN_TARGETING_POS, HAS_REACHED_TARGET."""
        self.send(pyigtl.StringMessage("", device_name="CURRENT_POSITION"))
        # Its three replies come together; positions streamed while the
        # needle moves may come before them: the reply's pose is the one
        # just before IS_IN_TARGETING_POS.
        deadline = time.time() + 15
        while True:
            ms = self.workflow_messages()
            at = next((i for i in range(self.seen + 1, len(ms) - 1)
                       if ms[i].device_name == "IS_IN_TARGETING_POS"), None)
            if at is not None:
                break
            expect(time.time() < deadline, f"{self.name}: poll: no reply in {[(kind(m), m.device_name) for m in ms[self.seen:]]}")
            time.sleep(0.01)
        for m in ms[self.seen:at - 1]:
            expect(kind(m) == "TRANSFORM" and m.device_name == "CURRENT_POSITION",
                   f"{self.name}: before the poll's replies: {kind(m)} {m.device_name}"
                   f" {status(m) if kind(m) == 'STATUS' else ''}")
            self.streamed += 1
        pose, aligned, reached = ms[at - 1:at + 2]
        self.seen = at + 2
        expect(kind(pose) == "TRANSFORM" and pose.device_name == "CURRENT_POSITION",
               f"poll: {kind(pose)} {pose.device_name} {status(pose) if kind(pose) == 'STATUS' else ''}, then "
               f"{[(kind(m), m.device_name) for m in (aligned, reached)]}")
        expect(kind(aligned) == "STRING" and aligned.device_name == "IS_IN_TARGETING_POS" and aligned.string in ("0", "1"),
               f"poll: {aligned.device_name}")
        expect(kind(reached) == "STRING" and reached.device_name == "HAS_REACHED_TARGET" and reached.string in ("0", "1"),
               f"poll: {reached.device_name}")
        return pose.matrix, aligned.string == "1", reached.string == "1"

    def wait_aligned(self, timeout=30):
        deadline = time.time() + timeout
        while time.time() < deadline:
            pose, aligned, _ = self.poll()
            if aligned:
                return pose
            time.sleep(0.1)
        raise AssertionError(f"{self.name}: not aligned within {timeout} s")

    def settled(self, what, timeout=5.0):
        """Polled until two polls 0.2 s apart agree to 0.02 mm (a brake
        under way ends): the pose then."""
        deadline = time.time() + timeout
        a, _, _ = self.poll()
        while True:
            time.sleep(0.2)
            b, _, _ = self.poll()
            if np.linalg.norm(a[:3, 3] - b[:3, 3]) < 0.02:
                return b
            expect(time.time() < deadline, f"{what}: the needle did not come to rest within {timeout} s")
            a = b

    def still(self, what, seconds=1.0):
        """Polled twice `seconds` apart, the needle has not moved."""
        a, _, _ = self.poll()
        time.sleep(seconds)
        b, _, _ = self.poll()
        moved = np.linalg.norm(a[:3, 3] - b[:3, 3])
        expect(moved < 0.05, f"{what}: the needle moved {moved:.3f} mm while it should hold")

    def close(self):
        self.client.stop()


def expect(ok, what):
    if not ok:
        raise AssertionError(what)


def wait_reached_2021(nav):
    """2021: positions come unasked while the needle moves; the poll's
    HAS_REACHED_TARGET says when it is done. Returns the position once it is
    (the last one sent, or the poll's) and the number sent unasked."""
    unasked, streamed_before = 0, nav.streamed
    deadline = time.time() + 40
    while time.time() < deadline:
        time.sleep(0.2)
        fresh = nav.workflow_messages()[nav.seen:]
        for m in fresh:
            expect(kind(m) == "TRANSFORM" and m.device_name == "CURRENT_POSITION",
                   f"while moving: {kind(m)} {m.device_name}")
        nav.seen += len(fresh)
        unasked += len(fresh)
        pose, _, reached = nav.poll()
        if reached:
            # The last unasked position went out as it stopped, before or
            # just after the poll's replies.
            time.sleep(0.3)
            fresh = nav.workflow_messages()[nav.seen:]
            for m in fresh:
                expect(kind(m) == "TRANSFORM" and m.device_name == "CURRENT_POSITION", "after reaching")
                pose = m.matrix
            nav.seen += len(fresh)
            return pose, unasked + len(fresh) + nav.streamed - streamed_before
    raise AssertionError(f"{nav.name}: HAS_REACHED_TARGET never became 1")


def wait_reached_2013(nav):
    """2013: unasked positions, then STATUS MOVE_TO_TARGET 1, then the last one."""
    unasked = 0
    while True:
        (m,) = nav.take(1, "MOVE_TO_TARGET motion", timeout=40)
        if kind(m) == "STATUS":
            expect(m.device_name == "MOVE_TO_TARGET" and m.code == 1, f"2013 motion: STATUS {m.device_name} {status(m)}")
            (last,) = nav.take(1, "the last CURRENT_POSITION")
            expect(kind(last) == "TRANSFORM" and last.device_name == "CURRENT_POSITION", "2013: the last position")
            return last.matrix, unasked
        expect(kind(m) == "TRANSFORM" and m.device_name == "CURRENT_POSITION", f"while moving: {kind(m)} {m.device_name}")
        unasked += 1


def start_calibrated(nav, plan, dialect):
    nav.cmd("START_UP")
    nav.cmd("CALIBRATION", name_code=dialect == "2021")
    nav.calibrate(plan["clb"], 1)
    nav.cmd("TARGETING")


def workflow(port, viewer_port, plan, dialect):
    target = np.array(plan["target"])
    nav = Nav(port, announce_v2=True, name="workflow")
    nav.cmd("START_UP")
    nav.cmd("PLANNING", name_code=dialect == "2021")
    nav.cmd("CALIBRATION", name_code=dialect == "2021")
    s = nav.calibrate(plan["clb"], 1)
    expect("differs from the tracked calibration by" in s.status_message, f"CLB: {s.status_message}")
    nav.cmd("TARGETING")
    _, reachable = nav.target(target, 1)
    if dialect == "2021":
        pose = nav.wait_aligned()
        # Aligned with the needle retracted: the tip sits back along the
        # needle from the target by the insertion still to go.
        tip, z = pose[:3, 3], pose[:3, 2]
        gap = np.linalg.norm(tip + plan["retract_mm"] * z - target)
        expect(gap < 0.5, f"aligned tip + retraction misses the target by {gap:.3f} mm")
        expect(np.allclose(z, reachable[:3, 2], atol=0.01), "aligned along the reachable pose's needle")
    else:
        nav.quiet(0.5, "2013 TARGETING does not move")
        _, aligned, _ = nav.poll()
        expect(not aligned, "2013: not aligned before MOVE_TO_TARGET")
    nav.cmd("MOVE_TO_TARGET", name_code=dialect == "2021")
    if dialect == "2021":
        last, unasked = wait_reached_2021(nav)
    else:
        last, unasked = wait_reached_2013(nav)
    expect(unasked >= 2, f"only {unasked} CURRENT_POSITION while moving")
    miss = np.linalg.norm(last[:3, 3] - target)
    expect(miss <= 0.5, f"CURRENT_POSITION ends {miss:.3f} mm from the target")
    nav.quiet(0.5, "after the target is reached")
    _, aligned, reached = nav.poll()
    expect(aligned and reached, f"after the motion: aligned {aligned}, reached {reached}")
    nav.cmd("MANUAL")
    nav.cmd("STOP")
    nav.cmd("EMERGENCY")
    # Version 1 until the announcement arrived (the greeting may precede
    # it), version 2 for everything after: every reply.
    versions = {m.header_version for m in nav.workflow_messages()}
    expect(versions == {2}, f"a client that announced version 2 got replies in versions {versions}")
    last = [m.header_version for _, m in nav.log()][-10:]
    expect(set(last) == {2}, f"a client that announced version 2 still gets versions {last}")
    nav.close()
    return {"miss_mm": float(miss), "unasked_positions": unasked}


def errors(port, viewer_port, plan, dialect):
    # Two targets far apart, so that each motion between them lasts long
    # enough to be stopped in the middle.
    target = np.array(plan["target"])
    other_target = np.array(plan["target2"])
    far = np.array(plan["far_target"])
    # A client of a version-1 library: it never sends version 2.
    nav = Nav(port, announce_v2=False, name="errors")
    # A new session starts in UNDEFINED: nothing but START_UP.
    nav.cmd("TARGETING", now="UNDEFINED", code=5)
    nav.cmd("START_UP")
    # TARGETING before a calibration.
    nav.cmd("TARGETING", code=5 if dialect == "2021" else 13)
    nav.target(target, 13)
    # A calibration that is not rigid, refused and not used.
    nav.cmd("CALIBRATION", name_code=dialect == "2021")
    s = nav.calibrate(plan["bad_clb"], 10)
    expect("not orthonormal" in s.status_message, s.status_message)
    nav.cmd("TARGETING", code=5 if dialect == "2021" else 13)
    nav.cmd("CALIBRATION", name_code=dialect == "2021")
    nav.calibrate(plan["clb"], 1)
    nav.cmd("TARGETING")
    # MOVE_TO_TARGET without a target.
    nav.cmd("MOVE_TO_TARGET", code=13)
    nav.still("MOVE_TO_TARGET without a target")
    nav.cmd("TARGETING")
    # An out-of-range target: the joint and amount in the text.
    s, _ = nav.target(far, 10)
    expect(s.subcode == 3 and "insertion" in s.status_message and "above its limit" in s.status_message,
           f"far target: {status(s)} subcode {s.subcode}")
    # STOP mid-motion, then back only where it was stopped.
    nav.target(other_target, 1)
    if dialect == "2021":
        nav.wait_aligned()
    nav.cmd("MOVE_TO_TARGET", name_code=dialect == "2021")
    nav.take(1, "a position while moving")
    nav.cmd("STOP")
    (last,) = nav.take(1, "the last position as it stops")
    expect(kind(last) == "TRANSFORM" and last.device_name == "CURRENT_POSITION", "STOP: last position")
    nav.quiet(0.3, "after STOP")
    nav.still("after STOP")
    nav.cmd("PLANNING", now="STOP", code=5)
    nav.cmd("TARGETING", now="STOP", code=5)
    # Back in MOVE_TO_TARGET the motion resumes, to the target.
    nav.cmd("MOVE_TO_TARGET", name_code=dialect == "2021")
    last, _ = wait_reached_2021(nav) if dialect == "2021" else wait_reached_2013(nav)
    miss = np.linalg.norm(last[:3, 3] - other_target)
    expect(miss <= 0.5, f"resumed after STOP: CURRENT_POSITION ends {miss:.3f} mm from the target")
    # EMERGENCY mid-motion.
    nav.cmd("TARGETING")
    nav.target(target, 1)
    if dialect == "2021":
        nav.wait_aligned()
    nav.cmd("MOVE_TO_TARGET", name_code=dialect == "2021")
    nav.take(1, "a position while moving")
    nav.cmd("EMERGENCY")
    nav.take(1, "the last position as it stops")
    nav.quiet(0.3, "after EMERGENCY")
    nav.still("after EMERGENCY")
    nav.cmd("TARGETING", now="EMERGENCY", code=5)
    # MOVE_TO_TARGET in MANUAL: nothing moves.
    start_calibrated(nav, plan, dialect)
    nav.target(target, 1)
    if dialect == "2021":
        nav.wait_aligned()
    nav.cmd("MANUAL")
    nav.cmd("MOVE_TO_TARGET", code=13)
    nav.quiet(0.5, "MOVE_TO_TARGET in MANUAL")
    nav.still("MOVE_TO_TARGET in MANUAL")
    # An unknown STRING and an unknown phase.
    nav.send(pyigtl.StringMessage("x", device_name="HELLO"))
    (s,) = nav.take(1, "unknown STRING")
    expect(kind(s) == "STATUS" and s.device_name == "ACK_HELLO" and s.code == 0, f"unknown STRING: {s.device_name}")
    nav.cmd("DANCE", now="MOVE_TO_TARGET", code=5)
    # A second client: refused, while it still watches.
    other = Nav(port, announce_v2=True, name="second client")
    other.send(pyigtl.StringMessage("START_UP", device_name="CMD_9999"))
    (s,) = other.take(1, "second client's command")
    expect(kind(s) == "STATUS" and s.device_name == "CMD_9999" and s.code == 5, f"second client: {s.device_name} {status(s)}")
    other.send(pyigtl.StringMessage("", device_name="CURRENT_STATUS"))
    (s,) = other.take(1, "second client's poll")
    expect(s.error_name == "MOVE_TO_TARGET", f"second client's poll: {status(s)}")
    # The viewers' streams are on their own port, for anyone who watches.
    viewer = Nav(viewer_port, announce_v2=True, name="viewer")
    deadline = time.time() + 10
    while not any(m.device_name == "NeedleToScanner" or m.device_name == "MarkerToScanner" for _, m in viewer.log()):
        expect(time.time() < deadline, "the viewer receives no stream on the viewers' port")
        time.sleep(0.05)
    viewer.send(pyigtl.StringMessage("START_UP", device_name="CMD_9998"))
    deadline = time.time() + 10
    while not any(m.device_name == "CMD_9998" for _, m in viewer.log()):
        expect(time.time() < deadline, "the viewer's command is not refused")
        time.sleep(0.05)
    (refusal,) = [m for _, m in viewer.log() if m.device_name == "CMD_9998"]
    expect(kind(refusal) == "STATUS" and refusal.code == 5, f"viewer's command: {status(refusal)}")
    viewer.close()
    # A disconnect mid-motion holds.
    nav.cmd("TARGETING")
    nav.target(other_target, 1)
    if dialect == "2021":
        nav.wait_aligned()
    nav.cmd("MOVE_TO_TARGET", name_code=dialect == "2021")
    nav.take(1, "a position while moving")
    versions = {m.header_version for _, m in nav.log()}
    expect(versions == {1}, f"a version-1 client got versions {versions}")
    nav.close()
    # The second client may now take control: a new session, in UNDEFINED.
    other.send(pyigtl.StringMessage("", device_name="CURRENT_STATUS"))
    (s,) = other.take(1, "poll after the disconnect")
    expect(s.error_name == "UNDEFINED", f"a new session starts in UNDEFINED, not {s.error_name}")
    # It brakes to rest short of the target (on a busy machine the brake
    # may still be under way at the first poll), then holds.
    rest = other.settled("after the controlling client went away")
    short = np.linalg.norm(rest[:3, 3] - other_target)
    expect(short > 1.0, f"after the controlling client went away: at rest {short:.3f} mm from the target, driven on")
    other.still("after the controlling client went away")
    other.cmd("START_UP")
    other.close()
    return {}


def points(port, viewer_port, plan, dialect):
    """Outside a BRP session a POINT list is the target queue."""
    nav = Nav(port, announce_v2=True, name="points")
    ps = plan["points"]
    names = [f"P{i}" for i in range(len(ps))]
    m = pyigtl.PointMessage(positions=ps, names=names, rgba_colors=[[255, 0, 0, 255]] * len(ps),
                            diameters=[1.0] * len(ps), groups=["GROUP_0"] * len(ps), owners=[""] * len(ps),
                            device_name="F")
    nav.send(m)
    (s,) = nav.take(1, "POINT")
    expect(kind(s) == "STATUS" and s.device_name == "ACK_F" and s.code == 1, f"POINT: {s.device_name} {status(s)}")
    nav.close()
    return {}


def needle(port, viewer_port, plan, dialect):
    """A needle that bends in tissue (`[needle]`, 2021): MOVE_TO_TARGET's
    insert goes to the controller's needle strategy, which may insert more
    than once; the client sees positions only while it moves, HAS_REACHED
    once the last insertion ends, and CURRENT_POSITION (the observed tip)
    near the target, which the tissue has pushed. The viewers' STATUS texts
    are returned, for the test to find each insertion named in them."""
    target = np.array(plan["target"])
    viewer = Nav(viewer_port, announce_v2=True, name="needle viewer")
    nav = Nav(port, announce_v2=True, name="needle")
    nav.cmd("START_UP")
    nav.cmd("PLANNING", name_code=True)
    nav.cmd("CALIBRATION", name_code=True)
    nav.calibrate(plan["clb"], 1)
    nav.cmd("TARGETING")
    nav.target(target, 1)
    pose = nav.wait_aligned()
    # Aligned with the tip out of tissue, the needle at the standoff; the
    # observed tip carries the tip readings' noise.
    tip, z = pose[:3, 3], pose[:3, 2]
    gap = np.linalg.norm(tip + plan["needle_retract_mm"] * z - target)
    expect(gap < plan["needle_align_mm"], f"aligned observed tip + retraction misses the target by {gap:.3f} mm")
    nav.cmd("MOVE_TO_TARGET", name_code=True)
    last, unasked = wait_reached_2021(nav)
    expect(unasked >= 2, f"only {unasked} CURRENT_POSITION while inserting")
    miss = float(np.linalg.norm(last[:3, 3] - target))
    expect(miss <= plan["needle_miss_mm"], f"CURRENT_POSITION ends {miss:.3f} mm from the target")
    _, aligned, reached = nav.poll()
    expect(reached, "HAS_REACHED_TARGET after the last insertion")
    # RETRACT_NEEDLE (the navigation's Retract Needle button): answered at
    # once, then the needle goes back along itself, out of tissue.
    def converged():
        return sum(1 for _, m in viewer.log() if kind(m) == "STATUS" and "converged" in m.status_message)

    converged_before = converged()
    nav.send(pyigtl.StringMessage("RETRACT_NEEDLE", device_name="RETRACT_NEEDLE"))
    (s,) = nav.take(1, "RETRACT_NEEDLE", after_stream=True)
    expect(kind(s) == "STATUS" and s.device_name == "RETRACT_NEEDLE" and s.code == 1,
           f"RETRACT_NEEDLE: {kind(s)} {s.device_name} {status(s) if kind(s) == 'STATUS' else ''}")
    back = 0.0
    deadline = time.time() + 30
    while back < plan["needle_retract_mm"] - 1.0:
        expect(time.time() < deadline, f"RETRACT_NEEDLE: the needle came back {back:.1f} mm")
        time.sleep(0.2)
        pose, _, reached = nav.poll()
        back = float(np.dot(last[:3, 3] - pose[:3, 3], last[:3, 2]))
    expect(not reached, "HAS_REACHED_TARGET after RETRACT_NEEDLE")
    # The withdraw is a motion of its own: the client stays until the
    # viewers hear it converged (leaving first would STOP it), however
    # slow a busy machine makes its last millimetre.
    while converged() <= converged_before:
        expect(time.time() < deadline, "RETRACT_NEEDLE: the withdraw never converged")
        time.sleep(0.05)
    texts = [m.status_message for _, m in viewer.log() if kind(m) == "STATUS"]
    viewer.close()
    nav.close()
    return {"miss_mm": miss, "viewer_statuses": texts}


def main():
    port, viewer_port = int(sys.argv[1]), int(sys.argv[2])
    plan, dialect = json.load(open(sys.argv[3])), sys.argv[4]
    results = {}
    for scenario in sys.argv[5:]:
        t = time.time()
        run = {"workflow": workflow, "errors": errors, "points": points, "needle": needle}[scenario]
        results[scenario] = {"scenario": run(port, viewer_port, plan, dialect)}
        results[scenario]["seconds"] = time.time() - t
        say(f"{scenario}: ok ({time.time() - t:.1f} s)")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
