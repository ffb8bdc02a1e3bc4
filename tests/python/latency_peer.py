"""Receipt latency of a bridge's messages, as a peer sees them: the
system clock at receipt minus the message's own stamp (both ROS time and
OpenIGTLink timestamps are the system clock, converted by the bridges from
the loop's monotonic stamps).

    latency_peer.py ros STOP_FILE OUT.json     /joint_states, /end_effector_pose (Cyclone DDS)
    latency_peer.py igtl PORT STOP_FILE OUT.json   every transform (a raw OpenIGTLink socket)

Each writes {stream: [latency_ns, ...]} once STOP_FILE exists. The ROS
side takes each sample in Cyclone's listener, on its own thread, as it
arrives; the OpenIGTLink side reads the socket in a blocking loop.
"""

import json
import os
import socket
import struct
import sys
import threading
import time


def ros(stop_file, out):
    from cyclonedds.core import Listener, Policy, Qos
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from ros2_peer import JointState, PoseStamped

    latencies = {"/joint_states": [], "/end_effector_pose": []}
    lock = threading.Lock()

    class Taken(Listener):
        def __init__(self, topic):
            super().__init__()
            self.topic = topic

        def on_data_available(self, reader):
            now = time.time_ns()
            for m in reader.take(64):
                stamp = getattr(m, "header", None)
                if stamp is None:
                    continue
                ns = stamp.stamp.sec * 1_000_000_000 + stamp.stamp.nanosec
                with lock:
                    latencies[self.topic].append(now - ns)

    dp = DomainParticipant(0)
    qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(100))
    readers = [
        DataReader(dp, Topic(dp, "rt" + t, kind), qos=qos, listener=Taken(t))
        for t, kind in [("/joint_states", JointState), ("/end_effector_pose", PoseStamped)]
    ]
    while not os.path.exists(stop_file):
        time.sleep(0.05)
    with lock:
        with open(out, "w") as f:
            json.dump(latencies, f)
    del readers


HEADER = struct.Struct("> H 12s 20s I I Q Q")


def igtl(port, stop_file, out):
    s = socket.create_connection(("127.0.0.1", port))
    s.settimeout(0.2)
    latencies = {}
    buf = b""
    while not os.path.exists(stop_file):
        try:
            chunk = s.recv(65536)
        except socket.timeout:
            continue
        now = time.time_ns()
        if not chunk:
            break
        buf += chunk
        while len(buf) >= HEADER.size:
            _, kind, device, sec, frac, size, _ = HEADER.unpack_from(buf)
            if len(buf) < HEADER.size + size:
                break
            buf = buf[HEADER.size + size:]
            if kind.rstrip(b"\0") != b"TRANSFORM":
                continue
            stamp = sec * 1_000_000_000 + (frac * 1_000_000_000 >> 32)
            latencies.setdefault(device.rstrip(b"\0").decode(), []).append(now - stamp)
    with open(out, "w") as f:
        json.dump(latencies, f)


def main():
    if sys.argv[1] == "ros":
        ros(sys.argv[2], sys.argv[3])
    else:
        igtl(int(sys.argv[2]), sys.argv[3], sys.argv[4])


if __name__ == "__main__":
    main()
