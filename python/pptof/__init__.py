"""Depth frames from pptofd, the pseudo-passive time-of-flight daemon, as numpy arrays.

    import numpy as np, pptof
    with pptof.connect() as cam:
        frame = cam.grab(1)[0]
        print(np.nanmedian(frame.depth))
"""
from .camera_info import CameraInfo
from .client import DEFAULT_QUEUE, DEFAULT_SOCKET, OUTPUTS, Client, connect
from .errors import DaemonError, DaemonGone, DroppedFrames, PptofError, ProtocolError, Timeout
from .frame import (
    AMBIGUOUS,
    DEGENERATE_GEOMETRY,
    MIXED,
    NAN_INPUT,
    NO_LIGHT,
    NO_SIGNAL,
    NOT_CONVERGED,
    NOT_NEEDED,
    OUTSIDE_WINDOW,
    SATURATED,
    VALID,
    Frame,
    Validity,
)

__version__ = "0.1.0"
__all__ = [
    "CameraInfo",
    "Client",
    "DEFAULT_QUEUE",
    "DEFAULT_SOCKET",
    "DaemonError",
    "DaemonGone",
    "DroppedFrames",
    "Frame",
    "OUTPUTS",
    "PptofError",
    "ProtocolError",
    "Timeout",
    "Validity",
    "connect",
    "VALID",
    "NO_SIGNAL",
    "OUTSIDE_WINDOW",
    "NOT_CONVERGED",
    "SATURATED",
    "NAN_INPUT",
    "DEGENERATE_GEOMETRY",
    "NO_LIGHT",
    "MIXED",
    "NOT_NEEDED",
    "AMBIGUOUS",
]
