"""Strangers at a TLS OpenIGTLink port: each connects as itself, tries to
send a TARGETING command as the navigation would, and reports what came of
it. None should get a byte of OpenIGTLink back.

usage: tls_strangers.py HOST PORT CA_PEM CASE=CERT:KEY ... [plaintext] [no_certificate]

A CASE with a certificate presents it; `no_certificate` presents none;
`plaintext` speaks OpenIGTLink without TLS. Prints one JSON object: each
case's outcome ("refused: …", or "answered" if the port served it).
"""

import json
import socket
import ssl
import struct
import sys


def command():
    """STRING CMD_0001 TARGETING, header version 1, its CRC left 0: no
    stranger's bytes are to be decoded at all."""
    text = b"TARGETING"
    body = struct.pack(">HH", 3, len(text)) + text
    header = struct.pack(">H12s20sQQQ", 1, b"STRING", b"CMD_0001", 0, len(body), 0)
    return header + body


def attempt(host, port, wrap):
    s = socket.create_connection((host, port), timeout=10)
    try:
        s = wrap(s)
        s.sendall(command())
        # TLS 1.3: the client's handshake ends before the server has judged
        # its certificate; the refusal comes as an alert on the next read.
        got = s.recv(4096)
        if not got:
            return "refused: closed"
        # To plaintext, the server's last word is a TLS alert record
        # (content type 21), not OpenIGTLink.
        if got[0] == 21:
            return f"refused: a TLS alert ({got.hex()})"
        return "answered"
    except (ssl.SSLError, ConnectionError, OSError) as e:
        return f"refused: {e}"
    finally:
        s.close()


def main():
    host, port, ca = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    out = {}
    for case in sys.argv[4:]:
        if case == "plaintext":
            out[case] = attempt(host, port, lambda s: s)
            continue
        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        ctx.minimum_version = ssl.TLSVersion.TLSv1_3
        ctx.load_verify_locations(ca)
        name = case
        if "=" in case:
            name, files = case.split("=", 1)
            cert, key = files.split(":", 1)
            ctx.load_cert_chain(cert, key)
        out[name] = attempt(host, port, lambda s: ctx.wrap_socket(s, server_hostname=host))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
