"""A 3D Slicer-like OpenIGTLink client for the tests: connects to the bridge
and writes every message it receives as one JSON line, until the stop file
appears (or the time limit passes). Each STATUS is also said on stderr as it
comes (`status ERROR_NAME CODE`).

pyigtl has no STATUS message class; the one below follows the standard
(code u16, subcode i64, error name char[20], null-terminated message) and is
registered with pyigtl's message factory, which frames, CRC-checks and
dispatches it like any other type.

As 3D Slicer does, it announces header version 2 when it connects, with a
version-2 STATUS whose device name is empty; with `v1` last it does not (a
client of a library without version 2).

usage: slicer_client.py PORT OUT.jsonl STOP_FILE MAX_SECONDS [v1]
"""
import json
import os
import struct
import sys
import threading
import time

import pyigtl
from pyigtl import messages



_SAYING = threading.Lock()


def say(line):
    """Writes one whole line on stderr at once. The STATUS lines come from
    pyigtl's thread and the rest from the main one: two print() calls, each
    its text and then its newline, once ran into one line, and a test that
    read the lines found neither."""
    with _SAYING:
        sys.stderr.write(line + "\n")
        sys.stderr.flush()


class StatusMessage(messages.MessageBase):
    def __init__(self, timestamp=None, device_name=None):
        messages.MessageBase.__init__(self, timestamp=timestamp, device_name=device_name)
        self._message_type = "STATUS"
        self.code, self.subcode, self.error_name, self.status_message = 0, 0, "", ""
        self._valid_message = True

    def _unpack_content(self, content):
        self.code, self.subcode, name = struct.unpack("> H q 20s", content[:30])
        self.error_name = name.rstrip(b"\0").decode()
        self.status_message = content[30:].split(b"\0", 1)[0].decode()

    def _pack_content(self):
        return (
            struct.pack("> H q 20s", self.code, self.subcode, self.error_name.encode())
            + self.status_message.encode()
            + b"\0"
        )


messages.message_type_to_class_constructor["STATUS"] = StatusMessage


class Recorder(pyigtl.OpenIGTLinkClient):
    """Keeps every message, not only the latest per device."""

    def __init__(self, *args, **kwargs):
        self.log = []
        super().__init__(*args, **kwargs)

    def _receive_message_from_socket(self, ssocket):
        # Runs on pyigtl's communication thread, which alone appends to the
        # log; the main thread reads it only after stop() joined that thread.
        ok = super()._receive_message_from_socket(ssocket)
        with self.lock_incoming_messages:
            now = time.time()
            new = list(self.incoming_messages.values())
            hundreds = len(self.log) // 100
            self.log.extend((now, m) for m in new)
            self.incoming_messages = {}
        # Every hundredth message said, for a test to wait on a stream's
        # length rather than on a time.
        if len(self.log) // 100 > hundreds:
            say(f"received {len(self.log) // 100 * 100} messages")
        # Each STATUS said at once, for a test to wait for what it asserts.
        for m in new:
            if isinstance(m, StatusMessage):
                say(f"status {m.error_name} {m.code}")
        return ok


def describe(received, m):
    entry = {
        "type": m._message_type,
        "device": m.device_name,
        "timestamp": m.timestamp,
        "header_version": m.header_version,
        "metadata": dict(m.metadata),
        "received": received,
    }
    if isinstance(m, pyigtl.TransformMessage):
        entry["matrix"] = [[float(v) for v in row] for row in m.matrix]
    if isinstance(m, StatusMessage):
        entry.update(code=m.code, subcode=m.subcode, error_name=m.error_name, message=m.status_message)
    return entry


def main():
    port, out, stop_file, limit = int(sys.argv[1]), sys.argv[2], sys.argv[3], float(sys.argv[4])
    client = Recorder(host="127.0.0.1", port=port)
    start = time.time()
    while not client.is_connected() and time.time() - start < limit:
        time.sleep(0.005)
    # On the clock of the messages' `received`.
    say(f"connected at {time.time():.6f}")
    if sys.argv[5:] != ["v1"]:
        announce = StatusMessage(device_name="")
        announce.header_version = 2
        announce.code = 1
        client.send_message(announce, wait=True)
    while not os.path.exists(stop_file) and time.time() - start < limit:
        time.sleep(0.02)
    client.stop()
    with open(out, "w") as f:
        for received, m in client.log:
            f.write(json.dumps(describe(received, m)) + "\n")


if __name__ == "__main__":
    main()
