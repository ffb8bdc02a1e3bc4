"""A PlusServer-like OpenIGTLink server for the tests: sends the markers of a
feed CSV as TRANSFORM messages, one per marker per frame (device
Marker<i>ToTracker, translation = the marker, all stamped with the frame's
time), to the client that connects; a marker not seen in the feed is sent
with TransformStatus INVALID, as PLUS does.

usage: plus_server.py PORT FEED.csv RATE_HZ
"""
import csv
import sys
import time

import numpy as np
import pyigtl


def main():
    port, feed, rate = int(sys.argv[1]), sys.argv[2], float(sys.argv[3])
    with open(feed) as f:
        rows = list(csv.DictReader(f))
    count = sum(1 for k in rows[0] if k.endswith("_x") and k.startswith("m"))
    server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    while not server.is_connected():
        time.sleep(0.01)
    for row in rows:
        stamp = int(row["t_ns"]) / 1e9
        for i in range(count):
            x, y, z = (row[f"m{i + 1}_{a}"] for a in "xyz")
            matrix = np.eye(4)
            seen = x != ""
            if seen:
                matrix[:3, 3] = [float(x), float(y), float(z)]
            message = pyigtl.TransformMessage(matrix, device_name=f"Marker{i + 1}ToTracker", timestamp=stamp)
            message.header_version = 2
            message.metadata = {"TransformStatus": "OK" if seen else "INVALID"}
            # pyigtl's queue keeps 100 messages: wait for it at each frame's end.
            server.send_message(message, wait=(i == count - 1))
        time.sleep(1.0 / rate)
    # Let the queue drain before the server goes away.
    time.sleep(1.0)
    server.stop()


if __name__ == "__main__":
    main()
