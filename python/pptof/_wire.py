"""The framing of pptofd's socket protocol, version 1.

Every message: a 16-byte prelude (magic ``PPTF``, version 1, kind, two reserved bytes
that must be zero, the JSON header's length and the payload's length as little-endian
u32), then the header (one JSON object, UTF-8), then the payload (the arrays the header
lists, back to back, offsets counted from the payload's start).
"""
from __future__ import annotations

import json
import socket
import struct
import time
from typing import Any, Dict, Optional, Tuple

from .errors import DaemonGone, ProtocolError, Timeout

PRELUDE = struct.Struct("<4sBBHII")
MAGIC = b"PPTF"
VERSION = 1
REQUEST, REPLY, DEPTH, EVENT, RAW, SETUP = 1, 2, 3, 4, 5, 6
KINDS = (REQUEST, REPLY, DEPTH, EVENT, RAW, SETUP)
MAX_HEADER = 1 << 20
MAX_PAYLOAD = 256 << 20


def encode_request(header: Dict[str, Any]) -> bytes:
    """A request message (kind 1, no payload)."""
    body = json.dumps(header).encode()
    return PRELUDE.pack(MAGIC, VERSION, REQUEST, 0, len(body), 0) + body


def _recv_exact(sock: socket.socket, n: int, what: str, deadline: Optional[float]) -> bytes:
    """``n`` bytes, all of them by ``deadline`` (time.monotonic(); None: no limit): a peer
    that trickles them a byte at a time cannot hold the caller past it."""
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                if got == 0 and what == "prelude":
                    raise Timeout("no message from pptofd in time")
                raise Timeout(f"pptofd stopped sending in the middle of a message ({what})")
            sock.settimeout(left)
        else:
            sock.settimeout(None)
        try:
            k = sock.recv_into(view[got:], n - got)
        except socket.timeout as e:
            if got == 0 and what == "prelude":
                raise Timeout("no message from pptofd in time") from e
            raise Timeout(f"pptofd stopped sending in the middle of a message ({what})") from e
        except OSError as e:
            raise DaemonGone(f"the connection to pptofd failed: {e}") from e
        if k == 0:
            if got == 0 and what == "prelude":
                raise DaemonGone("pptofd closed the connection")
            raise DaemonGone(f"pptofd closed the connection in the middle of a message ({what})")
        got += k
    return bytes(buf)


def read_message(
    sock: socket.socket, deadline: Optional[float] = None
) -> Tuple[int, Dict[str, Any], bytes]:
    """The next message, whole by ``deadline`` (time.monotonic(); None: no limit):
    (kind, header, payload). Raises DaemonGone, Timeout or ProtocolError, never anything
    else."""
    magic, version, kind, reserved, hlen, plen = PRELUDE.unpack(
        _recv_exact(sock, PRELUDE.size, "prelude", deadline)
    )
    if magic != MAGIC:
        raise ProtocolError(f"not a pptof message: magic {magic!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}; this package speaks {VERSION}")
    if reserved != 0 or hlen > MAX_HEADER or plen > MAX_PAYLOAD or kind not in KINDS:
        raise ProtocolError(
            f"a malformed prelude: kind {kind}, reserved {reserved}, header {hlen} B, "
            f"payload {plen} B"
        )
    raw = _recv_exact(sock, hlen, "header", deadline)
    try:
        header = json.loads(raw)
    except (ValueError, RecursionError) as e:
        raise ProtocolError(f"a header that is not JSON: {e}") from e
    if not isinstance(header, dict):
        raise ProtocolError("a header that is not a JSON object")
    payload = _recv_exact(sock, plen, "payload", deadline) if plen else b""
    return kind, header, payload
