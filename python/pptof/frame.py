"""A depth frame from pptofd: its arrays (numpy) and what its header says."""
from __future__ import annotations

from typing import Any, Dict, List, Optional

import numpy as np

from .camera_info import CameraInfo
from .errors import ProtocolError

#: Validity codes (the daemon's docs/depth.md).
VALID, NO_SIGNAL, OUTSIDE_WINDOW, NOT_CONVERGED, SATURATED, NAN_INPUT = 0, 1, 2, 3, 4, 5
DEGENERATE_GEOMETRY, NO_LIGHT, MIXED, NOT_NEEDED, AMBIGUOUS = 6, 7, 8, 9, 10

_DTYPES = {"<f4": np.float32, "|u1": np.uint8}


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
        for a in header.get("arrays", []):
            name, dtype = a.get("name"), _DTYPES.get(a.get("dtype"))
            if dtype is None:
                raise ProtocolError(f"array {name!r} of unknown dtype {a.get('dtype')!r}")
            start, size = int(a["offset"]), int(a["bytes"])
            if start < 0 or start + size > len(payload):
                raise ProtocolError(f"array {name!r} lies outside the payload")
            arr = np.frombuffer(payload, dtype=dtype, count=size // np.dtype(dtype).itemsize, offset=start)
            arr = arr.reshape([int(n) for n in a["shape"]])
            if name in ("depth", "path", "amplitude", "crlb", "validity"):
                setattr(self, name, arr)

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
    def width(self) -> int:
        return int(self.header["width"])

    @property
    def height(self) -> int:
        return int(self.header["height"])

    def points(self) -> np.ndarray:
        """The valid pixels as N x 3 points in the camera optical frame (x right, y down,
        z forward, metres, float64), row-major order."""
        if self.depth is None:
            raise ValueError("the frame has no `depth`: subscribe to it (outputs=('depth', ...))")
        if self.intrinsics is None:
            raise ValueError("the daemon has no bench geometry ([scene] file): no intrinsics")
        depth = self.depth
        if self.validity is not None:
            depth = np.where(self.validity == VALID, depth, np.nan)
        return self.intrinsics.points(depth)

    def __repr__(self) -> str:
        return (
            f"Frame(sequence={self.header.get('sequence')}, sweep={self.header.get('sweep')!r}, "
            f"{self.header.get('width')}x{self.header.get('height')})"
        )
