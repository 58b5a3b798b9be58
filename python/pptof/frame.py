"""A depth frame from pptofd: its arrays (numpy) and what its header says."""
from __future__ import annotations

import enum
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from .camera_info import CameraInfo
from .errors import ProtocolError


class Validity(enum.IntEnum):
    """A pixel's validity code (``Frame.validity``; the daemon's docs/depth.md)."""

    VALID = 0
    NO_SIGNAL = 1
    OUTSIDE_WINDOW = 2
    NOT_CONVERGED = 3
    SATURATED = 4
    NAN_INPUT = 5
    DEGENERATE_GEOMETRY = 6
    NO_LIGHT = 7
    MIXED = 8
    NOT_NEEDED = 9
    AMBIGUOUS = 10


#: The codes as plain names too (``pptof.VALID`` is ``Validity.VALID``).
VALID, NO_SIGNAL, OUTSIDE_WINDOW, NOT_CONVERGED, SATURATED, NAN_INPUT = (
    Validity.VALID,
    Validity.NO_SIGNAL,
    Validity.OUTSIDE_WINDOW,
    Validity.NOT_CONVERGED,
    Validity.SATURATED,
    Validity.NAN_INPUT,
)
DEGENERATE_GEOMETRY, NO_LIGHT, MIXED, NOT_NEEDED, AMBIGUOUS = (
    Validity.DEGENERATE_GEOMETRY,
    Validity.NO_LIGHT,
    Validity.MIXED,
    Validity.NOT_NEEDED,
    Validity.AMBIGUOUS,
)

_DTYPES = {"<f4": np.float32, "|u1": np.uint8}
_NAMES = ("depth", "path", "amplitude", "crlb", "validity")


def _count(value: Any, what: str) -> int:
    """A JSON integer >= 0 (not a bool, float or string), else a ProtocolError."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ProtocolError(f"{what}: {value!r} is not a count")
    return value


class Frame:
    """One depth frame. The arrays the client subscribed to are attributes (``None``
    otherwise): ``depth`` (z in the camera frame), ``path`` (total path c tau), ``crlb``
    (the Cramer-Rao bound of the path) in metres and ``amplitude`` (DN), float32 H x W with
    NaN where invalid; ``validity`` uint8 H x W (0 valid)."""

    depth: Optional[np.ndarray]
    path: Optional[np.ndarray]
    amplitude: Optional[np.ndarray]
    crlb: Optional[np.ndarray]
    validity: Optional[np.ndarray]

    def __init__(
        self,
        header: Dict[str, Any],
        payload: bytes,
        intrinsics: Optional[CameraInfo],
        dropped_before: int = 0,
    ) -> None:
        #: The frame's header as the daemon sent it.
        self.header = header
        #: The camera's intrinsics (None when the daemon has no bench geometry).
        self.intrinsics = intrinsics
        #: Depth frames this client lost (read too slowly) just before this one.
        self.dropped_before = dropped_before
        self.depth = self.path = self.amplitude = self.crlb = self.validity = None
        _count(header.get("sequence"), "the frame's sequence")
        width = _count(header.get("width"), "the frame's width")
        height = _count(header.get("height"), "the frame's height")
        if not isinstance(header.get("sweep"), str):
            raise ProtocolError(f"the frame's sweep: {header.get('sweep')!r} is not a name")
        arrays = header.get("arrays", [])
        if not isinstance(arrays, list):
            raise ProtocolError("the frame's `arrays` is not a list")
        for a in arrays:
            if not isinstance(a, dict):
                raise ProtocolError(f"an array description {a!r} is not an object")
            name, dtype = a.get("name"), _DTYPES.get(a.get("dtype"))  # type: ignore[arg-type]
            if dtype is None:
                raise ProtocolError(f"array {name!r} of unknown dtype {a.get('dtype')!r}")
            start = _count(a.get("offset"), f"array {name!r}'s offset")
            size = _count(a.get("bytes"), f"array {name!r}'s bytes")
            shape = a.get("shape")
            if not isinstance(shape, list):
                raise ProtocolError(f"array {name!r}'s shape {shape!r} is not a list")
            dims = [_count(n, f"array {name!r}'s shape") for n in shape]
            if name in _NAMES and dims != [height, width]:
                raise ProtocolError(f"array {name!r} of shape {dims}, the frame is {height} x {width}")
            item = np.dtype(dtype).itemsize
            if size != int(np.prod(dims)) * item:
                raise ProtocolError(f"array {name!r}: {size} bytes for shape {dims}")
            if start + size > len(payload):
                raise ProtocolError(f"array {name!r} lies outside the payload")
            arr = np.frombuffer(payload, dtype=dtype, count=size // item, offset=start)
            if name in _NAMES:
                setattr(self, name, arr.reshape(dims))

    @property
    def sequence(self) -> int:
        """The daemon's count of depth frames, from 0."""
        return int(self.header["sequence"])

    @property
    def timestamp_ns(self) -> int:
        """When the daemon made the frame, ns since the Unix epoch."""
        return int(self.header["timestamp_ns"])

    @property
    def sweep(self) -> str:
        return str(self.header["sweep"])

    @property
    def delays_ps(self) -> List[int]:
        """The delays the delayer acknowledged for this frame's sweep, ps."""
        return [int(d) for d in self.header.get("delays_ps", [])]

    @property
    def bench_seconds(self) -> float:
        """The sweep's time on the board's clock: first exposure start to last exposure end."""
        return float(self.header.get("bench_seconds", 0.0))

    @property
    def latency_ms(self) -> float:
        """From the sweep's last raw frame to this frame's encoding for this client."""
        return float(self.header.get("latency_ms", 0.0))

    @property
    def drops(self) -> Dict[str, int]:
        """Raw frames lost by the board, sweeps the depth stage could not take (both since
        the daemon started), and depth frames this client lost (``client``)."""
        return dict(self.header.get("drops", {}))

    @property
    def exposure_us(self) -> Optional[int]:
        """The exposure of the sweep's raw frames, microseconds (None from a daemon that
        did not say)."""
        v = self.header.get("exposure_us")
        return int(v) if isinstance(v, int) and not isinstance(v, bool) else None

    @property
    def raw_completed_ns(self) -> Optional[int]:
        """When the sweep's last raw frame reached the daemon, ns since the Unix epoch
        (None where the daemon did not say): the exposure's end is this less the
        transfer."""
        v = self.header.get("raw_completed_ns")
        return int(v) if isinstance(v, int) and not isinstance(v, bool) and v > 0 else None

    @property
    def exposure_board_us(self) -> Optional[Tuple[int, int]]:
        """The raw frames' exposure window on the board's clock, microseconds: the first
        frame's exposure start and the last one's end (None where the board did not say).
        Unlike `timestamp_ns` (the daemon's clock when it made the depth frame), this is
        when the light was collected."""
        v = self.header.get("exposure_board_us")
        if (
            isinstance(v, list)
            and len(v) == 2
            and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in v)
            and v[1] > 0
        ):
            return (int(v[0]), int(v[1]))
        return None

    @property
    def board_sequences(self) -> List[int]:
        """The board's sequence numbers of the first and last raw frame the sweep used."""
        v = self.header.get("board_sequences", [])
        return [int(x) for x in v] if isinstance(v, list) else []

    @property
    def width(self) -> int:
        return int(self.header["width"])

    @property
    def height(self) -> int:
        return int(self.header["height"])

    def points(self, organized: bool = False) -> np.ndarray:
        """The valid pixels as N x 3 points in the camera optical frame (x right, y down,
        z forward, metres, float64), row-major order; ``organized=True``: H x W x 3, one
        point per pixel, NaN where the pixel is not valid (the pixel mapping kept, as
        pyrealsense2's and Open3D's organised clouds)."""
        if self.depth is None:
            raise ValueError("the frame has no `depth`: subscribe to it (outputs=('depth', ...))")
        if self.intrinsics is None:
            raise ValueError("the daemon has no bench geometry ([scene] file): no intrinsics")
        depth = self.depth
        if self.validity is not None:
            depth = np.where(self.validity == VALID, depth, np.nan)
        if organized:
            return self.intrinsics.points_organized(depth)
        return self.intrinsics.points(depth)

    def __repr__(self) -> str:
        return (
            f"Frame(sequence={self.header.get('sequence')}, sweep={self.header.get('sweep')!r}, "
            f"{self.header.get('width')}x{self.header.get('height')})"
        )
