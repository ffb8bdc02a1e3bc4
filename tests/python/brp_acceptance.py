"""The ProstateBRP acceptance suite (CommunicationTest's NavigationTestSimulator,
June 2013 protocol as its last revision reads), ported for the tests: its
checks, written anew, not its code.

Like the suite it reads the control connection strictly, message after
message: any message it does not expect, in type, name, code, error name or
text, fails the test it is in. Where the suite has defects the port keeps
the intent instead:
- tests 6 and 7 leave their receive loop once the STOP (EMERGENCY) is
  confirmed (the suite's loop never ends);
- a matrix is compared with what was sent (the suite compares the received
  matrix with itself): ACK_ echoes to float32, TARGET's translation at the
  target, the final CURRENT_POSITION within `--on-target-mm` of it (the
  suite's TODO);
- STRING encodings must be 3 (US-ASCII), as the suite checks.
Each test connects anew, as the suite's program does once per test.

The suite's timeouts (500, 1000 and 5000 ms) are multiplied by --slow (10 by
default): the tests run on busy machines; --slow 1 reads as the suite does.

usage: brp_acceptance.py PORT TEST... [--slow K] [--on-target-mm MM]
  TEST: 1 … 9 (2 expects drives that are not ready)
"""
import argparse
import struct
import sys
import time

import numpy as np
import pyigtl
from pyigtl import messages

from slicer_client import Recorder, StatusMessage, say


class EncodedString(pyigtl.StringMessage):
    """A STRING that keeps its encoding (pyigtl drops it)."""

    def _unpack_content(self, content):
        self.encoding = struct.unpack("> H", content[:2])[0]
        super()._unpack_content(content)


messages.message_type_to_class_constructor["STRING"] = EncodedString

SHORT, MEDIUM, LONG = 500, 1000, 5000
IDENTITY = np.eye(4)
# Tests 6 and 7's target: 20 mm R-L, 40 mm A-P, 50 mm S-I.
STOP_TARGET = np.eye(4)
STOP_TARGET[:3, 3] = [20, 40, 50]


class Failed(Exception):
    def __init__(self, test, step, what):
        super().__init__(f"test {test}: Error({step[0]},{step[1]}): {what}")


class Suite:
    """One test's connection: sends, and reads the replies one by one."""

    def __init__(self, port, test, slow):
        self.test, self.slow = test, slow
        self.client = Recorder(host="127.0.0.1", port=port)
        deadline = time.time() + 20
        while not self.client.is_connected():
            if time.time() > deadline:
                raise Failed(test, (0, 0), f"cannot connect to port {port}")
            time.sleep(0.01)
        self.read = 0

    def close(self):
        self.client.stop()

    def send_string(self, name, text):
        self.client.send_message(pyigtl.StringMessage(text, device_name=name), wait=True)

    def send_transform(self, name, matrix):
        self.client.send_message(pyigtl.TransformMessage(np.array(matrix, dtype=float), device_name=name), wait=True)

    def next(self, timeout_ms, step):
        """The next message, waiting at most the suite's timeout (scaled)."""
        deadline = time.time() + timeout_ms * self.slow / 1000
        while True:
            with self.client.lock_incoming_messages:
                if len(self.client.log) > self.read:
                    m = self.client.log[self.read][1]
                    self.read += 1
                    return m
            if time.time() > deadline:
                raise Failed(self.test, step, f"timeout after {timeout_ms * self.slow} ms")
            time.sleep(0.002)

    @staticmethod
    def kind(m):
        return m._message_type

    def check_string(self, m, name, text, step):
        if self.kind(m) != "STRING":
            raise Failed(self.test, step, f"wrong message type: {self.kind(m)} {m.device_name}, expected STRING {name}")
        if m.device_name != name:
            raise Failed(self.test, step, f"wrong message name: {m.device_name}, expected {name}")
        if m.encoding != 3 or m.string != text:
            raise Failed(self.test, step, f"invalid string: encoding {m.encoding}, {m.string!r}, expected {text!r}")

    def check_status(self, m, name, code, step, error_name=None):
        if self.kind(m) != "STATUS":
            raise Failed(self.test, step, f"wrong message type: {self.kind(m)} {m.device_name}, expected STATUS {name}")
        if m.device_name != name:
            raise Failed(self.test, step, f"wrong message name: {m.device_name}, expected {name}")
        if m.code != code:
            raise Failed(self.test, step, f"invalid code: {m.code} ({m.error_name}: {m.status_message}), expected {code}")
        if error_name is not None and m.error_name != error_name:
            raise Failed(self.test, step, f"invalid error name: {m.error_name}, expected {error_name}")
        return m

    def check_transform(self, m, name, step, expected=None, tolerance=1e-4):
        if self.kind(m) != "TRANSFORM":
            raise Failed(self.test, step, f"wrong message type: {self.kind(m)} {m.device_name}, expected TRANSFORM {name}")
        if m.device_name != name:
            raise Failed(self.test, step, f"wrong message name: {m.device_name}, expected {name}")
        # A TRANSFORM carries the top three rows; the fourth is 0 0 0 1.
        if expected is not None and np.abs(np.array(m.matrix)[:3] - np.array(expected)[:3]).max() > tolerance:
            raise Failed(self.test, step, f"matrix does not match: {m.matrix.tolist()}, expected {np.array(expected).tolist()}")
        return m

    # The steps every test shares.

    def command(self, qid, phase, step, then_code=1, then=True):
        """CMD_<qid> phase: ACK, CURRENT_STATUS naming the phase, then (if
        `then`) STATUS phase `then_code`; how long the answer took goes to
        stderr (`answered CMD_<qid> <phase> in <s> s`)."""
        sent = time.monotonic()
        self.send_string(f"CMD_{qid}", phase)
        self.check_string(self.next(MEDIUM, (step, 1)), f"ACK_{qid}", phase, (step, 1))
        self.check_status(self.next(LONG, (step, 2)), "CURRENT_STATUS", 1, (step, 2), error_name=phase)
        if then:
            self.check_status(self.next(LONG, (step, 3)), phase, then_code, (step, 3))
        say(f"answered CMD_{qid} {phase} in {time.monotonic() - sent:.3f} s")

    def calibrate(self, qid, matrix, code, step):
        self.send_transform(f"CLB_{qid}", matrix)
        self.check_transform(self.next(MEDIUM, (step, 3)), f"ACK_{qid}", (step, 3), expected=matrix)
        self.check_status(self.next(LONG, (step, 5)), "CALIBRATION", code, (step, 5))

    def target(self, qid, matrix, step, code=1):
        self.send_transform(f"TGT_{qid}", matrix)
        self.check_transform(self.next(MEDIUM, (step, 4)), f"ACK_{qid}", (step, 4), expected=matrix)
        self.check_status(self.next(LONG, (step, 6)), "TARGET", code, (step, 6))
        if code == 1:
            m = self.check_transform(self.next(MEDIUM, (step, 7)), "TARGET", (step, 7))
            position = np.array(m.matrix)[:3, 3]
            if np.linalg.norm(position - np.array(matrix)[:3, 3]) > 1e-3:
                raise Failed(self.test, (step, 7), f"TARGET at {position.tolist()}, not at the target")

    def up_to_targeting(self, calibration=IDENTITY):
        self.command("0001", "START_UP", 1)
        self.command("0002", "PLANNING", 2, then=False)
        self.command("0003", "CALIBRATION", 3, then=False)
        self.calibrate("0004", calibration, 1, 3)
        self.command("0005", "TARGETING", 4)

    def positions_until(self, step, on_position=None):
        """CURRENT_POSITION transforms while the needle moves; the first
        other message is returned, as the suite's loop breaks on it."""
        count = 0
        while True:
            m = self.next(LONG, step)
            if self.kind(m) != "TRANSFORM":
                return m, count
            self.check_transform(m, "CURRENT_POSITION", step)
            count += 1
            if on_position:
                on_position(count)


def to_the_target(s):
    """Up to TARGETING, the suite's target, MOVE_TO_TARGET: its positions,
    STATUS MOVE_TO_TARGET 1, and the last position, returned."""
    s.up_to_targeting()
    s.target("0006", IDENTITY, 4)
    s.command("0007", "MOVE_TO_TARGET", 5, then=False)
    m, _ = s.positions_until((5, 3))
    s.check_status(m, "MOVE_TO_TARGET", 1, (5, 4))
    return s.check_transform(s.next(MEDIUM, (5, 5)), "CURRENT_POSITION", (5, 5))


def test_1(s, on_target_mm):
    """Normal operation."""
    last = to_the_target(s)
    off = np.linalg.norm(np.array(last.matrix)[:3, 3] - IDENTITY[:3, 3])
    if off > on_target_mm:
        raise Failed(s.test, (5, 5), f"the needle ended {off:.3f} mm from the target")
    s.command("0008", "MANUAL", 6)
    s.command("0009", "STOP", 9)
    s.command("0010", "EMERGENCY", 10)


def test_2(s, _):
    """START_UP with the hardware removed: NOT_READY."""
    s.command("0001", "START_UP", 1, then_code=13)


def test_3(s, _):
    """A calibration that is not a rigid transform: CONFIG_ERROR."""
    s.command("0001", "START_UP", 1)
    s.command("0002", "PLANNING", 2, then=False)
    s.command("0003", "CALIBRATION", 3, then=False)
    s.calibrate("0004", np.ones((4, 4)), 10, 3)


def test_4(s, _):
    """TARGETING before a calibration: NOT_READY."""
    s.command("0001", "START_UP", 1)
    s.command("0002", "PLANNING", 2, then=False)
    s.command("0003", "CALIBRATION", 3, then=False)
    s.command("0005", "TARGETING", 4, then_code=13)


def test_5(s, _):
    """A target out of range: CONFIG_ERROR."""
    s.up_to_targeting()
    far = IDENTITY.copy()
    far[2, 3] = 5000
    s.target("0006", far, 4, code=10)


def stop_while_moving(s, phase):
    """Tests 6 and 7: after more than five positions, `phase`; its ACK,
    CURRENT_STATUS and STATUS arrive (positions may come before them)."""
    s.up_to_targeting()
    s.target("0006", STOP_TARGET, 4)
    s.command("0007", "MOVE_TO_TARGET", 5, then=False)
    sent = []

    def stop_after_five(count):
        if count > 5 and not sent:
            s.send_string("CMD_0008", phase)
            sent.append(True)

    acknowledged = transitioned = False
    while True:
        m, _ = s.positions_until((5, 3), stop_after_five)
        if not sent:
            raise Failed(s.test, (6, 1), f"{s.kind(m)} {m.device_name} before {phase} was sent: the motion ended after too few positions")
        if s.kind(m) == "STRING":
            s.check_string(m, "ACK_0008", phase, (6, 1))
            acknowledged = True
        elif s.kind(m) == "STATUS":
            if not acknowledged:
                raise Failed(s.test, (6, 1), f"STATUS {m.device_name} before ACK_0008")
            if m.device_name == "CURRENT_STATUS":
                s.check_status(m, "CURRENT_STATUS", 1, (6, 2), error_name=phase)
                transitioned = True
            else:
                s.check_status(m, phase, 1, (6, 3))
                if not transitioned:
                    raise Failed(s.test, (6, 2), f"STATUS {phase} before CURRENT_STATUS")
                return
        else:
            raise Failed(s.test, (6, 1), f"unexpected {s.kind(m)} {m.device_name}")


def test_6(s, _):
    """STOP while the robot moves."""
    stop_while_moving(s, "STOP")


def test_7(s, _):
    """EMERGENCY while the robot moves."""
    stop_while_moving(s, "EMERGENCY")


def test_8(s, _):
    """MOVE_TO_TARGET without a target: NOT_READY."""
    s.up_to_targeting()
    s.command("0007", "MOVE_TO_TARGET", 5, then_code=13)


def test_9(s, _):
    """An accidental MOVE_TO_TARGET in MANUAL: NOT_READY, and nothing moves."""
    before = to_the_target(s)
    s.command("0008", "MANUAL", 6)
    s.command("0009", "MOVE_TO_TARGET", 7, then_code=13)
    # The suite asks the operator to confirm the robot did not move; here
    # the robot says where it is, and nothing else arrives meanwhile.
    time.sleep(1.0)
    s.send_string("CURRENT_POSITION", "")
    after = s.check_transform(s.next(MEDIUM, (7, 4)), "CURRENT_POSITION", (7, 4))
    moved = np.linalg.norm(np.array(after.matrix)[:3, 3] - np.array(before.matrix)[:3, 3])
    if moved > 0.05:
        raise Failed(s.test, (7, 4), f"the robot moved {moved:.3f} mm after the refused command")
    # MANUAL: the operator may have moved it, so neither is known to hold.
    s.check_string(s.next(MEDIUM, (7, 4)), "IS_IN_TARGETING_POS", "0", (7, 4))
    s.check_string(s.next(MEDIUM, (7, 4)), "HAS_REACHED_TARGET", "0", (7, 4))


def fault_mid_motion(s, kind, joint, start_up_code, lasts_s, target=IDENTITY):
    """A drive fault injected mid-motion (the plant's --fault
    KIND:JOINT@0+LASTS strikes as the joint first moves, and lasts LASTS s):
    STATUS MOVE_TO_TARGET 18 naming the joint and kind, no position after
    it, motion refused, and a START_UP answered `start_up_code` (1: the
    drives answer; 13: they still say not ready, at a limit, or a joint does
    not answer). After 13, once the fault has passed, START_UP is 1. The
    motion is to `target` (the suite's, by default)."""
    s.up_to_targeting()
    s.target("0006", target, 4)
    s.command("0007", "MOVE_TO_TARGET", 5, then=False)
    m, _ = s.positions_until((5, 3))
    s.check_status(m, "MOVE_TO_TARGET", 18, (5, 4), error_name="HARDWARE_FAULT")
    if f"{joint}: {kind}" not in m.status_message:
        raise Failed(s.test, (5, 4), f"the fault's text {m.status_message!r} does not name {joint}: {kind}")
    # The motion ended: no position comes any more.
    time.sleep(1.0)
    with s.client.lock_incoming_messages:
        late = [(x._message_type, x.device_name) for _, x in s.client.log[s.read:]]
    if late:
        raise Failed(s.test, (5, 5), f"after the fault: {late}")
    # Motion is refused until START_UP.
    s.command("0008", "MOVE_TO_TARGET", 6, then_code=18)
    s.command("0009", "START_UP", 7, then_code=start_up_code)
    if start_up_code != 1:
        # Refused while the fault lasts; once it has passed, the drives answer.
        time.sleep(lasts_s)
        s.command("0010", "START_UP", 8, then_code=1)
    # Cleared: motion is taken again (in 2013, TARGETING is ready).
    s.command("0011", "TARGETING", 9)
    say(f"fault: {m.status_message}")


def stale_mid_motion(s, target=IDENTITY):
    """The drives' readings stop mid-motion for a while (the plant's
    --fault encoder-loss@0+LASTS, of every joint; a driver that stops
    publishing): STATUS MOVE_TO_TARGET 7 DRIVES_STALE while the motion
    holds; once they read again the motion goes on, to STATUS
    MOVE_TO_TARGET 1 and its last position. The motion is to `target`."""
    s.up_to_targeting()
    s.target("0006", target, 4)
    s.command("0007", "MOVE_TO_TARGET", 5, then=False)
    m, _ = s.positions_until((5, 3))
    s.check_status(m, "MOVE_TO_TARGET", 7, (5, 3), error_name="DRIVES_STALE")
    told = m.status_message
    m, _ = s.positions_until((5, 4))
    s.check_status(m, "MOVE_TO_TARGET", 1, (5, 4))
    s.check_transform(s.next(MEDIUM, (5, 5)), "CURRENT_POSITION", (5, 5))
    say(f"stale: {told}")


def start_up_answer(s, code, text):
    """START_UP on drives whose self-test finds one not following: STATUS
    START_UP `code`, its text naming `text` (JOINT: KIND)."""
    s.send_string("CMD_0001", "START_UP")
    s.check_string(s.next(MEDIUM, (1, 1)), "ACK_0001", "START_UP", (1, 1))
    s.check_status(s.next(LONG, (1, 2)), "CURRENT_STATUS", 1, (1, 2), error_name="START_UP")
    m = s.next(LONG, (1, 3))
    s.check_status(m, "START_UP", code, (1, 3))
    if text not in m.status_message:
        raise Failed(s.test, (1, 3), f"START_UP's text {m.status_message!r} does not name {text}")
    say(f"start_up: {m.status_message}")


def stops_at_speed(s, count, other_target, gap_mm=8.0):
    """`count` STOPs at speed: each time a motion toward one of two targets
    far apart is seen moving fast (two positions, 100 ms apart, `gap_mm`
    or more apart: the plant's present speed, a 5 ms mean, would lag one
    still speeding up), STOP; then MOVE_TO_TARGET resumes it to the end, and
    the next goes the other way."""
    s.up_to_targeting()
    targets = [IDENTITY, other_target]
    qid = 6
    # First to one of them from home, unstopped: the positions of a first
    # motion start from where tracking saw the robot, and their first gap
    # tells no speed.
    s.target(f"{qid:04d}", other_target, 4)
    qid += 1
    s.command(f"{qid:04d}", "MOVE_TO_TARGET", 5, then=False)
    qid += 1
    m, _ = s.positions_until((9, 0))
    s.check_status(m, "MOVE_TO_TARGET", 1, (9, 0))
    s.check_transform(s.next(MEDIUM, (9, 0)), "CURRENT_POSITION", (9, 0))
    s.command(f"{qid:04d}", "TARGETING", 4)
    qid += 1
    for i in range(count):
        step = (10 + i, 0)
        s.target(f"{qid:04d}", targets[i % 2], 4)
        qid += 1
        s.command(f"{qid:04d}", "MOVE_TO_TARGET", 5, then=False)
        qid += 1
        last = None
        while True:
            m = s.next(LONG, step)
            s.check_transform(m, "CURRENT_POSITION", step)
            here = np.array(m.matrix)[:3, 3]
            if last is not None and np.linalg.norm(here - last) >= gap_mm:
                break
            last = here
        s.send_string(f"CMD_{qid:04d}", "STOP")
        m, _ = s.positions_until(step)
        s.check_string(m, f"ACK_{qid:04d}", "STOP", step)
        s.check_status(s.next(LONG, step), "CURRENT_STATUS", 1, step, error_name="STOP")
        s.check_status(s.next(LONG, step), "STOP", 1, step)
        # The needle's last position, once the motion has ended.
        s.check_transform(s.next(MEDIUM, step), "CURRENT_POSITION", step)
        qid += 1
        # As an operator looks before resuming: the replies come at once,
        # and the motors come to rest meanwhile, so that the drives' stop
        # record sees the whole braking, not the first readings of it.
        time.sleep(0.5)
        # Resumed: to the end of the motion, then TARGETING for the next.
        s.command(f"{qid:04d}", "MOVE_TO_TARGET", 5, then=False)
        qid += 1
        m, _ = s.positions_until(step)
        s.check_status(m, "MOVE_TO_TARGET", 1, step)
        s.check_transform(s.next(MEDIUM, step), "CURRENT_POSITION", step)
        s.command(f"{qid:04d}", "TARGETING", 4)
        qid += 1


TESTS = {1: test_1, 2: test_2, 3: test_3, 4: test_4, 5: test_5, 6: test_6, 7: test_7, 8: test_8, 9: test_9}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("port", type=int)
    p.add_argument("tests", nargs="+", help="1 … 9, fault:KIND:JOINT:START_UP_CODE:LASTS[:X:Y:Z], start_up:CODE:TEXT, stale[:X:Y:Z], or stops:N:X:Y:Z[:GAP_MM]")
    p.add_argument("--slow", type=float, default=10.0)
    p.add_argument("--on-target-mm", type=float, default=0.5)
    a = p.parse_args()
    for t in a.tests:
        s = Suite(a.port, t, a.slow)
        start = time.time()
        try:
            if t.startswith("stops:"):
                _, n, x, y, z, *gap = t.split(":")
                other = IDENTITY.copy()
                other[:3, 3] = [float(x), float(y), float(z)]
                stops_at_speed(s, int(n), other, *(float(g) for g in gap))
            elif t.startswith("stale"):
                _, *at = t.split(":")
                target = IDENTITY.copy()
                if at:
                    target[:3, 3] = [float(v) for v in at]
                stale_mid_motion(s, target)
            elif t.startswith("start_up:"):
                _, code, text = t.split(":", 2)
                start_up_answer(s, int(code), text)
            elif t.startswith("fault:"):
                _, kind, joint, code, lasts, *at = t.split(":")
                target = IDENTITY.copy()
                if at:
                    target[:3, 3] = [float(v) for v in at]
                fault_mid_motion(s, kind, joint, int(code), float(lasts), target)
            else:
                TESTS[int(t)](s, a.on_target_mm)
            # Nothing the test did not expect is left unread.
            time.sleep(0.3)
            with s.client.lock_incoming_messages:
                extra = [(m._message_type, m.device_name) for _, m in s.client.log[s.read:]
                         if not (m._message_type == "TRANSFORM" and m.device_name == "CURRENT_POSITION")]
            if extra:
                raise Failed(t, (0, 0), f"unexpected messages after the test: {extra}")
        finally:
            s.close()
        say(f"test {t}: SUCCESS ({time.time() - start:.1f} s)")
        # The bridge sees the client go before the next one connects.
        time.sleep(0.3)


if __name__ == "__main__":
    try:
        main()
    except Failed as e:
        say(f"FAILED: {e}")
        sys.exit(1)
