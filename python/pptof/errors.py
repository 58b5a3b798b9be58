"""The exceptions and the warning of the pptof package."""
from __future__ import annotations


class PptofError(Exception):
    """Anything that went wrong talking to pptofd."""


class DaemonError(PptofError):
    """The daemon refused a request; ``kind`` and ``message`` are the daemon's own (for
    example ``unknown_sweep``, ``invalid_sweep``, ``busy``, ``cannot_plan``, ``uncalibrated``)."""

    def __init__(self, command: str, kind: str, message: str) -> None:
        super().__init__(f"pptofd refused `{command}` ({kind}): {message}")
        self.command = command
        self.kind = kind
        self.message = message


class DaemonGone(PptofError, ConnectionError):
    """The daemon closed the connection, is shutting down, or cannot be reached."""


class Timeout(PptofError, TimeoutError):
    """Nothing arrived from the daemon in the time allowed."""


class ProtocolError(PptofError):
    """The daemon sent something this package cannot read (another protocol version, a
    malformed message)."""


class DroppedFrames(UserWarning):
    """The daemon dropped depth frames because this client read too slowly."""
