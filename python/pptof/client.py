"""A client of pptofd's Unix socket: commands, and depth frames as numpy arrays."""
from __future__ import annotations

import collections
import math
import os
import select
import socket
import time
import warnings
from typing import Any, Deque, Dict, Iterator, List, Optional, Sequence, Tuple

from . import _wire
from .camera_info import CameraInfo
from .errors import DaemonError, DaemonGone, DroppedFrames, ProtocolError, Timeout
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


#: Depth frames a client keeps unread, as the daemon's own ``client_queue`` default.
DEFAULT_QUEUE = 4


def connect(
    socket: Optional[str] = None, timeout: Optional[float] = 30.0, queue: int = DEFAULT_QUEUE
) -> "Client":
    """Connect to pptofd: at ``socket``, else ``$PPTOF_SOCKET``, else
    /run/pptof/pptof.sock. ``timeout`` (s) is the deadline of every wait for the daemon, a
    whole reply or frame included (None: wait as long as it takes); ``queue`` the depth
    frames kept unread while the client waits for a reply (older ones are dropped, counted
    and warned of)."""
    path = socket or os.environ.get("PPTOF_SOCKET") or DEFAULT_SOCKET
    return Client(path, timeout, queue)


def _check_timeout(timeout: Optional[float], what: str = "timeout") -> Optional[float]:
    if timeout is None:
        return None
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not (
        math.isfinite(timeout) and timeout > 0
    ):
        raise ValueError(f"{what}={timeout!r}: a number of seconds above 0, or None (no limit)")
    return float(timeout)


def _deadline(wait: Optional[float]) -> Optional[float]:
    return None if wait is None else time.monotonic() + wait


class Client:
    """One connection to pptofd. Use as a context manager, or call ``close()``."""

    def __init__(self, path: str, timeout: Optional[float] = 30.0, queue: int = DEFAULT_QUEUE) -> None:
        if isinstance(queue, bool) or not isinstance(queue, int) or queue < 1:
            raise ValueError(f"queue={queue!r}: at least one frame")
        self.path = path
        self.timeout = _check_timeout(timeout)
        #: Depth frames kept unread at most (older ones dropped).
        self.queue = queue
        #: Depth frames this client dropped itself, its queue full, and those skipped by
        #: ``latest()`` (counted apart: they were not lost, they were passed over).
        self.dropped_here = 0
        self.skipped = 0
        #: Depth frames the daemon dropped for this client so far (read too slowly).
        self.dropped = 0
        self._next_id = 1
        self._pending: Deque[Tuple[int, Dict[str, Any], bytes]] = collections.deque()
        self._subscribed: Tuple[str, ...] = ()
        self._dropped_unseen = 0
        self._intrinsics: Optional[CameraInfo] = None
        self._setup: Optional[Dict[str, Any]] = None
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(self.timeout)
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
        deadline = _deadline(self.timeout)
        while True:
            kind, header, payload = self._read(deadline, f"reply to `{cmd}`", self.timeout)
            if kind == _wire.REPLY:
                rid_got = header.get("id")
                if isinstance(rid_got, bool) or not isinstance(rid_got, int):
                    raise ProtocolError(f"a reply to `{cmd}` without an integer id: {rid_got!r}")
                if rid_got not in (rid, 0):
                    continue
                ok = header.get("ok")
                if ok is True:
                    return header.get("result")
                err = header.get("error")
                if ok is not False or not isinstance(err, dict):
                    raise ProtocolError(f"a malformed reply to `{cmd}`: ok {ok!r}, error {err!r}")
                raise DaemonError(cmd, str(err.get("kind", "unknown")), str(err.get("message", "")))
            self._keep(kind, header, payload)

    def _object(self, cmd: str, **fields: Any) -> Dict[str, Any]:
        """A command whose result is a JSON object."""
        r = self.request(cmd, **fields)
        if not isinstance(r, dict):
            raise ProtocolError(f"`{cmd}` answered {type(r).__name__}, not an object")
        return r

    def status(self) -> Dict[str, Any]:
        """The daemon's status: state, sweep, counters, latencies, camera_info, ..."""
        return self._object("status")

    def setup(self) -> Dict[str, Any]:
        """The depth stage's setup (estimator, reference curve, scene, camera_info)."""
        if self._setup is None:
            self._setup = self._object("setup")
        return self._setup

    @property
    def intrinsics(self) -> Optional[CameraInfo]:
        """The camera's intrinsics, None when the daemon has no bench geometry."""
        if self._intrinsics is None:
            info = self.setup().get("camera_info")
            try:
                self._intrinsics = CameraInfo.from_json(info) if info else None
            except (KeyError, TypeError, ValueError, IndexError) as e:
                raise ProtocolError(f"the setup's camera_info is malformed: {e!r}") from e
        return self._intrinsics

    def sweep_load(self, toml: str, file: str = "sweeps.toml") -> List[str]:
        """Load sweeps from a sweeps file's text; returns their names. ``file`` names it in
        the daemon's messages."""
        r = self._object("load_sweep", toml=toml, file=file)
        loaded = r.get("loaded")
        if not isinstance(loaded, list):
            raise ProtocolError(f"`load_sweep` answered {r!r}, without the names loaded")
        return [str(n) for n in loaded]

    def sweep_start(self, name: Optional[str] = None) -> Dict[str, Any]:
        """Start a sweep (by default the one run last); a sweep in progress is cut short."""
        return self._object("start", **({"sweep": name} if name is not None else {}))

    def sweep_stop(self) -> None:
        """Abandon the sweep in progress; the acquisition goes idle."""
        self.request("stop")

    def set_exposure(self, exposure_us: int) -> None:
        """The exposure for the next sweep, microseconds: 1 to 50000, and at most one
        frame period of the camera (the daemon says which when it refuses)."""
        if isinstance(exposure_us, bool) or not isinstance(exposure_us, int) or not (
            1 <= exposure_us <= 50_000
        ):
            raise ValueError(f"set_exposure({exposure_us!r}): an integer of microseconds, 1 to 50000")
        self.request("set_exposure", exposure_us=exposure_us)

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
        wait = self.timeout if timeout is None else _check_timeout(timeout)
        n = 0
        while count is None or n < count:
            header, payload = self._next_frame(wait)
            yield self._frame(header, payload, intrinsics)
            n += 1

    def _frame(self, header: Dict[str, Any], payload: bytes, intrinsics: Optional[CameraInfo]) -> Frame:
        dropped, self._dropped_unseen = self._dropped_unseen, 0
        return Frame(header, payload, intrinsics, dropped)

    def poll(self) -> Optional[Frame]:
        """The oldest depth frame already received, or None at once if there is none: a
        loop that must not block (a GUI's) calls it each turn. Subscribe first (``frames``,
        ``grab`` or ``subscribe``)."""
        self._drain()
        for i, (kind, header, payload) in enumerate(self._pending):
            if kind == _wire.DEPTH:
                del self._pending[i]
                return self._frame(header, payload, self._intrinsics_for_subscription())
        return None

    def latest(self, timeout: Optional[float] = None) -> Frame:
        """The newest depth frame: those already received but older are passed over
        (counted in ``skipped``, not warned of: they were not lost), and if none has come,
        the next one (within ``timeout``, the client's by default). What a viewer wants
        after a pause, where ``frames()`` would go on with the old ones."""
        self._drain()
        depth = [m for m in self._pending if m[0] == _wire.DEPTH]
        if depth:
            self.skipped += len(depth) - 1
            self._pending = collections.deque(m for m in self._pending if m[0] != _wire.DEPTH)
            _, header, payload = depth[-1]
            return self._frame(header, payload, self._intrinsics_for_subscription())
        wait = self.timeout if timeout is None else _check_timeout(timeout)
        header, payload = self._next_frame(wait)
        return self._frame(header, payload, self._intrinsics_for_subscription())

    def _intrinsics_for_subscription(self) -> Optional[CameraInfo]:
        if not self._subscribed:
            raise ValueError("no subscription: subscribe to depth outputs first")
        return self.intrinsics if "depth" in self._subscribed else None

    def _drain(self) -> None:
        """Read every message already waiting on the socket, without blocking for more."""
        while True:
            try:
                ready, _, _ = select.select([self._sock], [], [], 0)
            except (OSError, ValueError) as e:
                raise DaemonGone(f"the connection to pptofd failed: {e}") from e
            if not ready:
                return
            # A message has begun: the rest follows within the client's deadline.
            kind, header, payload = self._read(_deadline(self.timeout), "message", self.timeout)
            self._keep(kind, header, payload)

    def grab(self, n: int = 1, outputs: Sequence[str] = ("depth", "validity", "crlb")) -> List[Frame]:
        """The next ``n`` depth frames."""
        if n < 1:
            raise ValueError(f"grab({n}): at least one frame")
        return list(self.frames(outputs, count=n))

    # Reading.

    def _keep(self, kind: int, header: Dict[str, Any], payload: bytes) -> None:
        """A frame or event that arrived while waiting for a reply: an event is taken at
        once, a frame queued. At most ``queue`` depth
        frames are kept: past it the oldest goes, counted in ``dropped_here`` and the next
        frame's ``dropped_before``, and a DroppedFrames warning says so."""
        if kind == _wire.EVENT:
            # Said at once: a drop is warned of when it happens, a shutdown ends the wait.
            self._event(header)
            return
        if kind != _wire.DEPTH:
            return
        self._pending.append((kind, header, payload))
        depth = [i for i, m in enumerate(self._pending) if m[0] == _wire.DEPTH]
        if len(depth) > self.queue:
            del self._pending[depth[0]]
            self.dropped_here += 1
            self._dropped_unseen += 1
            warnings.warn(
                f"this client dropped a depth frame: {self.queue} were unread while it waited "
                f"for a reply ({self.dropped_here} in all; read frames more often, or raise queue=)",
                DroppedFrames,
                stacklevel=5,
            )

    def _read(
        self, deadline: Optional[float], what: str, allowed: Optional[float]
    ) -> Tuple[int, Dict[str, Any], bytes]:
        if deadline is not None and deadline - time.monotonic() <= 0:
            raise Timeout(f"no {what} from pptofd within {allowed} s")
        try:
            return _wire.read_message(self._sock, deadline)
        except Timeout as e:
            raise Timeout(f"no {what} from pptofd within {allowed} s") from e

    def _next_frame(self, wait: Optional[float]) -> Tuple[Dict[str, Any], bytes]:
        deadline = _deadline(wait)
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
            frames, total = header.get("frames", 0), header.get("total")
            if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
                raise ProtocolError(f"a `dropped` event of {frames!r} frames")
            if total is None:
                total = self.dropped + frames
            if isinstance(total, bool) or not isinstance(total, int) or total < 0:
                raise ProtocolError(f"a `dropped` event of {total!r} frames in all")
            self.dropped = total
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

