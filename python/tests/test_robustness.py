"""The package against peers that misbehave, with fake servers on a Unix socket: every
malformed reply, frame or event is a PptofError (never another exception), a peer that
trickles a reply cannot hold the client past its deadline, and a subscriber that reads
slowly while frames pour in keeps a bounded queue."""
import socket
import threading
import time
import tracemalloc
import warnings

import pytest

import pptof
from conftest import PRELUDE, Peer, message, reply


def depth_frame(seq, w, h, name="validity", dtype="|u1", **over):
    item = 4 if dtype == "<f4" else 1
    size = w * h * item
    header = {
        "sequence": seq,
        "timestamp_ns": 1,
        "sweep": "s",
        "width": w,
        "height": h,
        "arrays": [{"name": name, "dtype": dtype, "shape": [h, w], "offset": 0, "bytes": size}],
    }
    header.update(over)
    return message(3, header, b"\0" * size)


# Replies to `status` that no daemon sends.
BAD_REPLIES = [
    ("bad magic", message(2, {"id": 1, "ok": True}, magic=b"HTTP")),
    ("another version", message(2, {"id": 1, "ok": True}, version=2)),
    ("an unknown kind", message(99, {"id": 1, "ok": True})),
    ("reserved bytes set", message(2, {"id": 1, "ok": True}, reserved=7)),
    ("a header over 1 MiB", PRELUDE.pack(b"PPTF", 1, 2, 0, (1 << 20) + 1, 0)),
    ("a payload over 256 MiB", PRELUDE.pack(b"PPTF", 1, 2, 0, 2, (256 << 20) + 1) + b"{}"),
    ("a cut prelude", b"PPTF\x01"),
    ("a cut header", PRELUDE.pack(b"PPTF", 1, 2, 0, 40, 0) + b'{"id": 1'),
    ("a cut payload", PRELUDE.pack(b"PPTF", 1, 2, 0, 2, 100) + b"{}" + b"\0" * 10),
    ("a header that is not JSON", message(2, b"not json")),
    ("JSON nested past the recursion limit", message(2, b"[" * 100_000 + b"]" * 100_000)),
    ("a JSON array", message(2, b"[1, 2]")),
    ("a JSON string", message(2, b'"ok"')),
    ("bytes that are not UTF-8", message(2, b'{"id": 1, "ok": true, "x": "\xff\xfe"}')),
    ("truncated JSON", message(2, b'{"id": 1, "ok": ')),
    ("no id", message(2, {"ok": True, "result": {}})),
    ("an id that is a string", message(2, {"id": "1", "ok": True, "result": {}})),
    ("an id that is a float", message(2, {"id": 1.5, "ok": True, "result": {}})),
    ("an id that is a bool", message(2, {"id": True, "ok": True, "result": {}})),
    ("no ok", message(2, {"id": 1, "result": {}})),
    ("ok a string", message(2, {"id": 1, "ok": "yes", "result": {}})),
    ("a refusal without an error", message(2, {"id": 1, "ok": False, "error": None})),
    ("an error that is a string", message(2, {"id": 1, "ok": False, "error": "no"})),
    ("an error that is a list", message(2, {"id": 1, "ok": False, "error": ["busy"]})),
    ("a status that is a list", reply(1, [1, 2])),
    ("a status that is a string", reply(1, "running")),
    ("a status that is null", reply(1, None)),
    ("a dropped event of a string of frames",
     message(4, {"event": "dropped", "frames": "x"}) + reply(1, {})),
    ("a dropped event of -1 frames", message(4, {"event": "dropped", "frames": -1}) + reply(1, {})),
]

# Depth frames (the reply to `subscribe` first) that no daemon sends.
W, H = 8, 4
BAD_FRAMES = [
    ("no sequence", depth_frame(0, W, H, sequence=None)),
    ("a negative sequence", depth_frame(-1, W, H)),
    ("a sequence that is a string", depth_frame("x", W, H)),
    ("no width", depth_frame(0, W, H, width=None)),
    ("a sweep that is a number", depth_frame(0, W, H, sweep=3)),
    ("arrays that are an object", depth_frame(0, W, H, arrays={"name": "validity"})),
    ("an array that is a string", depth_frame(0, W, H, arrays=["validity"])),
    ("an unknown dtype", depth_frame(0, W, H, dtype="<f8")),
    ("no offset", depth_frame(0, W, H, arrays=[{"name": "validity", "dtype": "|u1", "shape": [H, W], "bytes": W * H}])),
    ("a negative offset", depth_frame(0, W, H, arrays=[{"name": "validity", "dtype": "|u1", "shape": [H, W], "offset": -1, "bytes": W * H}])),
    ("negative bytes", depth_frame(0, W, H, arrays=[{"name": "validity", "dtype": "|u1", "shape": [H, W], "offset": 0, "bytes": -4}])),
    ("bytes that do not fit the shape", depth_frame(0, W, H, arrays=[{"name": "validity", "dtype": "|u1", "shape": [H, W], "offset": 0, "bytes": 5}])),
    ("a shape that is a number", depth_frame(0, W, H, arrays=[{"name": "validity", "dtype": "|u1", "shape": 32, "offset": 0, "bytes": W * H}])),
    ("a shape of strings", depth_frame(0, W, H, arrays=[{"name": "validity", "dtype": "|u1", "shape": ["4", "8"], "offset": 0, "bytes": W * H}])),
    ("a shape not the frame's", depth_frame(0, W, H, arrays=[{"name": "validity", "dtype": "|u1", "shape": [W, H], "offset": 0, "bytes": W * H}])),
    ("an array past the payload", depth_frame(0, W, H, arrays=[{"name": "validity", "dtype": "|u1", "shape": [H, W], "offset": 8, "bytes": W * H}])),
    ("a dropped event of a string total",
     message(4, {"event": "dropped", "frames": 1, "total": "y"}) + depth_frame(0, W, H)),
]


@pytest.mark.parametrize("what,data", BAD_REPLIES, ids=[c[0] for c in BAD_REPLIES])
def test_a_malformed_reply_is_a_pptof_error(tmp_path, what, data):
    path = str(tmp_path / "fake.sock")
    peer = Peer(path, [data])
    t0 = time.monotonic()
    with pptof.connect(path, timeout=2.0) as cam:
        with pytest.raises(pptof.PptofError):
            cam.status()
    assert time.monotonic() - t0 < 3.0, what
    peer.close()


@pytest.mark.parametrize("what,data", BAD_FRAMES, ids=[c[0] for c in BAD_FRAMES])
def test_a_malformed_frame_is_a_pptof_error(tmp_path, what, data):
    path = str(tmp_path / "fake.sock")
    peer = Peer(path, [lambda rid: reply(rid, {"outputs": ["validity"]}) + data])
    with pptof.connect(path, timeout=2.0) as cam:
        with pytest.raises(pptof.PptofError):
            next(cam.frames(outputs=("validity",)))
    peer.close()


def test_there_are_at_least_45_malformed_cases():
    assert len(BAD_REPLIES) + len(BAD_FRAMES) >= 45


def test_a_trickling_peer_is_a_timeout_within_one_and_a_half_timeouts(tmp_path):
    """A peer that sends a whole reply, one byte every 0.2 s: the client's 1 s deadline is
    the whole reply's, not each byte's."""
    path = str(tmp_path / "trickle.sock")
    whole = reply(1, {"state": "running"})

    def trickle(conn):
        for b in whole:
            try:
                conn.sendall(bytes([b]))
            except OSError:
                return
            time.sleep(0.2)

    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(path)
    server.listen(1)

    def serve():
        conn, _ = server.accept()
        conn.recv(4096)
        trickle(conn)
        conn.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    with pptof.connect(path, timeout=1.0) as cam:
        t0 = time.monotonic()
        with pytest.raises(pptof.Timeout) as e:
            cam.status()
        took = time.monotonic() - t0
    assert took < 1.5, f"{took:.2f} s"
    assert "status" in str(e.value)
    server.close()
    t.join(10)


def test_a_slow_subscriber_keeps_a_bounded_queue_and_hears_of_its_drops(tmp_path):
    """Frames of 3 MB pour in while the subscriber asks for the status after each frame
    and sleeps 1 s, for 60 s (the case that held 274 MB of stale frames before the queue
    was bounded): the peer sends ten frames before each status reply, so a client that
    kept every frame would hold 9 more (27 MB) each time, over 1.5 GB in the minute. The
    queue of 4 keeps the client's memory under 50 MB, drops are warned of and counted,
    and the frames it reads stay recent."""
    path = str(tmp_path / "flood.sock")
    w, h = 1024, 768
    seq = iter(range(1 << 30))

    def frames_then_reply(rid):
        return b"".join(depth_frame(next(seq), w, h, name="depth", dtype="<f4") for _ in range(10)) + reply(
            rid, {"state": "running"}
        )

    script = [lambda rid: reply(rid, {"outputs": ["depth"]}), lambda rid: reply(rid, {})]
    script += [frames_then_reply] * 1000
    peer = Peer(path, script, process=True)
    tracemalloc.start()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pptof.connect(path, timeout=5.0) as cam:
            cam.subscribe(["depth"])
            cam.setup()
            t0 = time.monotonic()
            got = []
            while time.monotonic() - t0 < 60.0:
                cam.status()
                f = cam.poll()
                assert f is not None
                got.append(f.sequence)
                del f
                time.sleep(1.0)
            _, peak = tracemalloc.get_traced_memory()
            dropped_here = cam.dropped_here
    tracemalloc.stop()
    peer.close()
    print(f"slow subscriber: peak {peak / 1e6:.1f} MB, {dropped_here} frames dropped here, {len(got)} read")
    assert peak < 50e6, f"peak {peak / 1e6:.0f} MB"
    assert dropped_here > 0
    assert any(issubclass(w.category, pptof.DroppedFrames) for w in caught)
    # Each status brought ten frames: the queue kept the newest of them.
    assert got[-1] - got[0] > 5 * (len(got) - 1), got[:5]


def test_latest_passes_over_old_frames_and_poll_never_blocks(tmp_path):
    """Three frames wait: ``latest()`` returns the third and counts two skipped; ``poll()``
    on an empty queue returns None at once."""
    path = str(tmp_path / "latest.sock")
    frames = b"".join(depth_frame(k, W, H) for k in range(3))
    peer = Peer(path, [lambda rid: reply(rid, {"outputs": ["validity"]}) + frames])
    with pptof.connect(path, timeout=2.0) as cam:
        cam.subscribe(["validity"])
        time.sleep(0.2)
        f = cam.latest()
        assert f.sequence == 2 and cam.skipped == 2
        assert f.validity.shape == (H, W)
        assert pptof.Validity(int(f.validity[0, 0])) is pptof.Validity.VALID
        t0 = time.monotonic()
        assert cam.poll() is None
        assert time.monotonic() - t0 < 0.1
    peer.close()


def test_bad_arguments_are_said_before_anything_is_sent(tmp_path):
    for bad in (0, -1.0, float("nan"), "1", True):
        with pytest.raises(ValueError) as e:
            pptof.connect(str(tmp_path / "none.sock"), timeout=bad)
        assert "timeout" in str(e.value)
    with pytest.raises(ValueError):
        pptof.connect(str(tmp_path / "none.sock"), queue=0)
    # None is no limit, and the socket's absence is said as usual.
    with pytest.raises(pptof.DaemonGone):
        pptof.connect(str(tmp_path / "none.sock"), timeout=None)
