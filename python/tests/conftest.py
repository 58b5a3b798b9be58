"""A simulated pptofd for the package's tests: the small LiFiMAX bench the Rust tests run
(80 x 30 pixels of the Boehler scene at 25 cm, the same field of view), started as a
process from the workspace's release build ($PPTOFD, else target/release/pptofd)."""
import json
import os
import pathlib
import signal
import socket
import struct
import subprocess
import threading
import time

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
PPTOFD = os.environ.get("PPTOFD", str(REPO / "target" / "release" / "pptofd"))
PPTOF = os.environ.get("PPTOF", str(REPO / "target" / "release" / "pptof"))

SWEEPS = """
[[sweep]]
name = "small-16"
scheme = "uniform"
count = 16
start_ns = 17.5
width_ns = 9.0

[[sweep]]
name = "small-8"
scheme = "uniform"
count = 8
start_ns = 18.0
width_ns = 8.0
"""


def small_scene() -> str:
    text = (REPO / "config" / "scenes" / "lifimax-25cm.toml").read_text()
    for old, new in [
        ("width = 640", "width = 80"),
        ("height = 240", "height = 30"),
        ("pixel_pitch_m = [10e-6, 10e-6]", "pixel_pitch_m = [80e-6, 80e-6]"),
        ("transmit_power_w = 0.015", "transmit_power_w = 2.5e-4"),
    ]:
        assert old in text, old
        text = text.replace(old, new)
    return text


class Daemon:
    """pptofd on the small simulated bench in ``dir``."""

    def __init__(self, dir: pathlib.Path, extra: str = "") -> None:
        if not os.access(PPTOFD, os.X_OK):
            raise RuntimeError(f"{PPTOFD} is missing: `cargo build --release --bins` first")
        self.dir = dir
        self.socket = str(dir / "pptof.sock")
        (dir / "scene.toml").write_text(small_scene())
        (dir / "sweeps.toml").write_text(SWEEPS)
        (dir / "pptofd.toml").write_text(
            f"""
[daemon]
socket = "{self.socket}"
socket_group = ""
client_queue = 2

[camera]
backend = "sim"
frame_timeout_ms = 1000

[scene]
file = "scene.toml"

[sweeps]
file = "sweeps.toml"
start = "small-16"

# The bench is the paper's dark box, nothing beyond 1 m (as config/sim.toml says): its
# 9 ns sweeps cannot tell a target from a farther wall's side lobe otherwise.
[depth]
surfaces_m = [0.1, 1.0]
{extra}
"""
        )
        self.log = open(dir / "pptofd.log", "wb")
        self.proc = subprocess.Popen(
            [PPTOFD, "--config", str(dir / "pptofd.toml")], stdout=self.log, stderr=self.log
        )
        t0 = time.monotonic()
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"pptofd exited: {(dir / 'pptofd.log').read_text()}")
            try:
                with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                    s.connect(self.socket)
                break
            except OSError:
                if time.monotonic() - t0 > 30:
                    raise RuntimeError("pptofd made no socket in 30 s")
                time.sleep(0.05)

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    d = Daemon(tmp_path_factory.mktemp("pptofd"))
    yield d
    d.stop()


@pytest.fixture
def own_daemon(tmp_path):
    """A daemon of the test's own, for tests that stop or kill it."""
    d = Daemon(tmp_path)
    yield d
    d.stop()


# Fake peers: pptof messages, and a server that answers requests from a script.

PRELUDE = struct.Struct("<4sBBHII")


def message(kind, header, payload=b"", magic=b"PPTF", version=1, reserved=0):
    body = header if isinstance(header, bytes) else json.dumps(header).encode()
    return PRELUDE.pack(magic, version, kind, reserved, len(body), len(payload)) + body + payload


def reply(rid, result=None, ok=True, **extra):
    return message(2, {"id": rid, "ok": ok, "result": result, **extra})


class Peer:
    """A fake pptofd on ``path``: it answers the n-th request with ``script[n]`` (bytes, or
    a callable of the request's id returning bytes) and keeps the connection open until
    the client closes it."""

    def __init__(self, path, script, process=False):
        self.server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.server.bind(path)
        self.server.listen(1)
        self.script = list(script)
        # In a process of its own, the peer's memory is not the client's (tracemalloc).
        if process:
            import multiprocessing

            self.thread = multiprocessing.get_context("fork").Process(target=self.serve, daemon=True)
        else:
            self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def requests(self, conn):
        buf = b""
        while True:
            while len(buf) < 16:
                chunk = conn.recv(65536)
                if not chunk:
                    return
                buf += chunk
            hlen = struct.unpack_from("<I", buf, 8)[0]
            while len(buf) < 16 + hlen:
                chunk = conn.recv(65536)
                if not chunk:
                    return
                buf += chunk
            yield json.loads(buf[16 : 16 + hlen])
            buf = buf[16 + hlen :]

    def serve(self):
        conn, _ = self.server.accept()
        try:
            for n, req in enumerate(self.requests(conn)):
                step = self.script[n] if n < len(self.script) else reply(req["id"])
                data = step(req["id"]) if callable(step) else step
                conn.sendall(data)
        except OSError:
            pass
        finally:
            conn.close()

    def close(self):
        self.server.close()
        if hasattr(self.thread, "terminate"):
            self.thread.terminate()
        self.thread.join(5)
