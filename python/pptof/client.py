"""A client of pptofd's Unix socket: commands, and depth frames as numpy arrays."""
from __future__ import annotations

import collections
import os
import socket
import time
import warnings
from typing import Any, Deque, Dict, Iterator, List, Optional, Sequence, Tuple

from . import _wire
from .camera_info import CameraInfo
from .errors import DaemonError, DaemonGone, DroppedFrames, Timeout
from .frame import Frame

#: Where pptofd listens when neither ``socket`` nor ``$PPTOF_SOCKET`` says otherwise.
DEFAULT_SOCKET = "/run/pptof/pptof.sock"
OUTPUTS = ("depth", "path", "amplitude", "validity", "crlb")

_HINTS = {
    FileNotFoundError: "Is pptofd running? (`systemctl status pptofd`; or start it with "
    "`pptofd --config config/sim.toml --socket PATH` and pass that path)",
    PermissionError: "The socket belongs to group pptof: `sudo usermod -aG pptof $USER`, "
    "then log in again (`pptof doctor` checks this)",
    ConnectionRefusedError: "Nobody listens on it: the daemon stopped without removing its socket",
}


def connect(socket: Optional[str] = None, timeout: float = 30.0) -> "Client":
    """Connect to pptofd: at ``socket``, else ``$PPTOF_SOCKET``, else
    /run/pptof/pptof.sock. ``timeout`` (s) bounds every wait for the daemon."""
    path = socket or os.environ.get("PPTOF_SOCKET") or DEFAULT_SOCKET
    return Client(path, timeout)


class Client:
    """One connection to pptofd. Use as a context manager, or call ``close()``."""

    def __init__(self, path: str, timeout: float = 30.0) -> None:
        self.path = path
        self.timeout = timeout
        #: Depth frames the daemon dropped for this client so far (read too slowly).
        self.dropped = 0
        self._next_id = 1
        self._pending: Deque[Tuple[int, Dict[str, Any], bytes]] = collections.deque()
        self._subscribed: Tuple[str, ...] = ()
        self._dropped_unseen = 0
        self._intrinsics: Optional[CameraInfo] = None
        self._setup: Optional[Dict[str, Any]] = None
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout)
        try:
            self._sock.connect(path)
        except OSError as e:
            self._sock.close()
            hint = next((h for t, h in _HINTS.items() if isinstance(e, t)), "")
            raise DaemonGone(f"cannot connect to {path}: {e.strerror or e}. {hint}".strip()) from e

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection (the daemon forgets the subscription)."""
        self._sock.close()

    # Commands.

    def request(self, cmd: str, **fields: Any) -> Any:
        """Send a command and return its reply's result; raises DaemonError with the
        daemon's own kind and message when it refuses."""
        rid = self._next_id
        self._next_id += 1
        try:
            self._sock.sendall(_wire.encode_request({"id": rid, "cmd": cmd, **fields}))
        except OSError as e:
            raise DaemonGone(f"cannot send `{cmd}` to pptofd: {e}") from e
        deadline = time.monotonic() + self.timeout
        while True:
            kind, header, payload = self._read(deadline, f"reply to `{cmd}`", self.timeout)
            if kind == _wire.REPLY:
                if header.get("id") not in (rid, 0):
                    continue
                if header.get("ok"):
                    return header.get("result")
                err = header.get("error") or {}
                raise DaemonError(cmd, str(err.get("kind", "unknown")), str(err.get("message", "")))
            self._keep(kind, header, payload)

    def status(self) -> Dict[str, Any]:
        """The daemon's status: state, sweep, counters, latencies, camera_info, ..."""
        return self.request("status")

    def setup(self) -> Dict[str, Any]:
        """The depth stage's setup (estimator, reference curve, scene, camera_info)."""
        if self._setup is None:
            self._setup = self.request("setup")
        return self._setup

    @property
    def intrinsics(self) -> Optional[CameraInfo]:
        """The camera's intrinsics, None when the daemon has no bench geometry."""
        if self._intrinsics is None:
            info = self.setup().get("camera_info")
            self._intrinsics = CameraInfo.from_json(info) if info else None
        return self._intrinsics

    def sweep_load(self, toml: str, file: str = "sweeps.toml") -> List[str]:
        """Load sweeps from a sweeps file's text; returns their names. ``file`` names it in
        the daemon's messages."""
        return list(self.request("load_sweep", toml=toml, file=file)["loaded"])

    def sweep_start(self, name: Optional[str] = None) -> Dict[str, Any]:
        """Start a sweep (by default the one run last); a sweep in progress is cut short."""
        return self.request("start", **({"sweep": name} if name is not None else {}))

    def sweep_stop(self) -> None:
        """Abandon the sweep in progress; the acquisition goes idle."""
        self.request("stop")

    def set_exposure(self, exposure_us: int) -> None:
        """The exposure for the next sweep, microseconds."""
        self.request("set_exposure", exposure_us=int(exposure_us))

    def subscribe(self, outputs: Sequence[str]) -> None:
        """Replace this client's subscription (any of depth, path, amplitude, validity,
        crlb)."""
        unknown = [o for o in outputs if o not in OUTPUTS]
        if unknown:
            raise ValueError(f"unknown outputs {unknown}; allowed: {', '.join(OUTPUTS)}")
        self.request("subscribe", outputs=list(outputs))
        self._subscribed = tuple(outputs)
        # Frames of an earlier subscription still queued are not what was asked for.
        self._pending = collections.deque(m for m in self._pending if m[0] != _wire.DEPTH)

    def unsubscribe(self) -> None:
        self.request("unsubscribe")
        self._subscribed = ()
        self._pending = collections.deque(m for m in self._pending if m[0] != _wire.DEPTH)

    # Frames.

    def frames(
        self,
        outputs: Sequence[str] = ("depth", "validity", "crlb"),
        count: Optional[int] = None,
        timeout: Optional[float] = None,
    ) -> Iterator[Frame]:
        """Depth frames as they come: ``count`` of them (forever if None). Raises Timeout
        when none arrives within ``timeout`` s (the client's), DaemonGone when the daemon
        goes away. Frames the daemon dropped for this client are reported by a
        DroppedFrames warning and the next frame's ``dropped_before``."""
        if tuple(outputs) != self._subscribed:
            self.subscribe(outputs)
        intrinsics = self.intrinsics if "depth" in outputs else None
        wait = self.timeout if timeout is None else timeout
        n = 0
        while count is None or n < count:
            header, payload = self._next_frame(wait)
            dropped, self._dropped_unseen = self._dropped_unseen, 0
            yield Frame(header, payload, intrinsics, dropped)
            n += 1

    def grab(self, n: int = 1, outputs: Sequence[str] = ("depth", "validity", "crlb")) -> List[Frame]:
        """The next ``n`` depth frames."""
        if n < 1:
            raise ValueError(f"grab({n}): at least one frame")
        return list(self.frames(outputs, count=n))

    # Reading.

    def _keep(self, kind: int, header: Dict[str, Any], payload: bytes) -> None:
        """A frame or event that arrived while waiting for a reply."""
        if kind in (_wire.DEPTH, _wire.EVENT):
            self._pending.append((kind, header, payload))

    def _read(
        self, deadline: float, what: str, allowed: float
    ) -> Tuple[int, Dict[str, Any], bytes]:
        left = deadline - time.monotonic()
        if left <= 0:
            raise Timeout(f"no {what} from pptofd within {allowed} s")
        self._sock.settimeout(left)
        try:
            return _wire.read_message(self._sock)
        except Timeout as e:
            raise Timeout(f"no {what} from pptofd within {allowed} s") from e

    def _next_frame(self, wait: float) -> Tuple[Dict[str, Any], bytes]:
        deadline = time.monotonic() + wait
        while True:
            if self._pending:
                kind, header, payload = self._pending.popleft()
            else:
                kind, header, payload = self._read(deadline, "depth frame", wait)
            if kind == _wire.DEPTH:
                return header, payload
            if kind == _wire.EVENT:
                self._event(header)

    def _event(self, header: Dict[str, Any]) -> None:
        event = header.get("event")
        if event == "dropped":
            frames = int(header.get("frames", 0))
            self.dropped = int(header.get("total", self.dropped + frames))
            self._dropped_unseen += frames
            warnings.warn(
                f"pptofd dropped {frames} depth frames this client read too slowly "
                f"({self.dropped} in all)",
                DroppedFrames,
                stacklevel=4,
            )
        elif event == "shutting_down":
            raise DaemonGone("pptofd is shutting down")
        # Events of later daemons are ignored.

