#!/usr/bin/env python3
"""Read one depth frame from pptofd with the standard library alone (and numpy for the
arrays, optionally): the socket protocol spelled out. docs/examples/read_depth.py does the
same with the pptof package (`pip install ./python`).

    python3 docs/examples/read_depth_raw.py /run/pptof/pptof.sock

The framing is docs/socket-protocol.md: a 16-byte prelude ("PPTF", version 1, kind,
2 reserved bytes, header length and payload length as little-endian u32), a JSON header,
then the payload holding the arrays the header lists. With --no-numpy the arrays are
decoded with the `array` module instead (no third-party package at all).
"""
import array
import json
import socket
import struct
import sys

PRELUDE = struct.Struct("<4sBBHII")  # magic, version, kind, reserved, header, payload
REQUEST, REPLY, DEPTH, EVENT = 1, 2, 3, 4


def send(sock, obj):
    header = json.dumps(obj).encode()
    sock.sendall(PRELUDE.pack(b"PPTF", 1, REQUEST, 0, len(header), 0) + header)


def recv_exact(sock, n):
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("pptofd closed the connection")
        buf += chunk
    return bytes(buf)


def recv(sock):
    magic, version, kind, _, hlen, plen = PRELUDE.unpack(recv_exact(sock, PRELUDE.size))
    if magic != b"PPTF" or version != 1:
        raise ValueError(f"not a pptof v1 message: {magic!r} v{version}")
    header = json.loads(recv_exact(sock, hlen))
    return kind, header, recv_exact(sock, plen)


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else "/run/pptof/pptof.sock"
    use_numpy = "--no-numpy" not in sys.argv
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.connect(path)
        send(s, {"id": 1, "cmd": "subscribe", "outputs": ["depth", "validity"]})
        while True:
            kind, header, payload = recv(s)
            if kind == REPLY and not header["ok"]:
                raise RuntimeError(header["error"]["message"])
            if kind == DEPTH:
                break
    arrays = {}
    for a in header["arrays"]:
        raw = payload[a["offset"]:a["offset"] + a["bytes"]]
        if use_numpy:
            import numpy as np
            arrays[a["name"]] = np.frombuffer(raw, dtype=a["dtype"]).reshape(a["shape"])
        else:
            arrays[a["name"]] = array.array("f" if a["dtype"] == "<f4" else "B", raw)
    depth, validity = arrays["depth"], arrays["validity"]
    valid = [z for z, v in zip(depth if not use_numpy else depth.ravel(),
                               validity if not use_numpy else validity.ravel()) if v == 0]
    valid.sort()
    print(json.dumps({
        "sequence": header["sequence"],
        "sweep": header["sweep"],
        "shape": [header["height"], header["width"]],
        "valid": len(valid),
        "median_depth_m": float(valid[len(valid) // 2]) if valid else None,
    }))


if __name__ == "__main__":
    main()
