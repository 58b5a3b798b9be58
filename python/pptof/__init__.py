"""Depth frames from pptofd, the pseudo-passive time-of-flight daemon, as numpy arrays.

    import numpy as np, pptof
    with pptof.connect() as cam:
        frame = cam.grab(1)[0]
        print(np.nanmedian(frame.depth))
"""
from .camera_info import CameraInfo
from .client import DEFAULT_SOCKET, OUTPUTS, Client, connect
from .errors import DaemonError, DaemonGone, DroppedFrames, PptofError, ProtocolError, Timeout
from .frame import Frame

__version__ = "0.1.0"
__all__ = [
    "CameraInfo",
    "Client",
    "DEFAULT_SOCKET",
    "DaemonError",
    "DaemonGone",
    "DroppedFrames",
    "Frame",
    "OUTPUTS",
    "PptofError",
    "ProtocolError",
    "Timeout",
    "connect",
]
