"""Reads a ROS 2 bag (MCAP) with rosbags, a reader that is not ours: per
topic its type, message count and the first and last header stamps of the
deserialized messages. Prints one JSON object."""

import json
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader


def stamp_ns(msg):
    header = getattr(msg, "header", None)
    if header is None and getattr(msg, "transforms", None):
        header = msg.transforms[0].header
    if header is None:
        return None
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def main():
    topics = {}
    with AnyReader([Path(sys.argv[1])]) as reader:
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            t = topics.setdefault(
                connection.topic, {"type": connection.msgtype, "count": 0, "first_ns": None, "last_ns": None}
            )
            t["count"] += 1
            ns = stamp_ns(msg)
            if ns is not None:
                if t["first_ns"] is None:
                    t["first_ns"] = ns
                t["last_ns"] = ns
            if connection.topic == "/needle_bridge/markers" and "poses" not in t:
                t["poses"] = len(msg.poses)
            if connection.topic == "/robot_description":
                t["has_robot"] = "<robot" in msg.data
    print(json.dumps(topics))


if __name__ == "__main__":
    main()
