"""The camera's intrinsics in ROS's camera_info form, as the daemon's setup carries them
and ``camera_info.yaml`` stores them."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional

import numpy as np


@dataclass(frozen=True, eq=False)
class CameraInfo:
    """Pinhole intrinsics (ROS sensor_msgs/CameraInfo): pixel coordinates count from the
    centre of the top-left pixel; the optical frame is x right, y down, z forward."""

    width: int
    height: int
    #: K, 3 x 3: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels.
    camera_matrix: np.ndarray
    distortion_model: str
    #: plumb_bob: k1, k2, t1, t2, k3.
    distortion_coefficients: np.ndarray
    rectification_matrix: np.ndarray
    #: P, 3 x 4.
    projection_matrix: np.ndarray

    @classmethod
    def from_json(cls, d: Dict[str, Any]) -> "CameraInfo":
        """From the daemon's ``camera_info`` object (row-major lists)."""
        return cls(
            width=int(d["image_width"]),
            height=int(d["image_height"]),
            camera_matrix=np.asarray(d["camera_matrix"], dtype=np.float64).reshape(3, 3),
            distortion_model=str(d["distortion_model"]),
            distortion_coefficients=np.asarray(d["distortion_coefficients"], dtype=np.float64),
            rectification_matrix=np.asarray(d["rectification_matrix"], dtype=np.float64).reshape(
                3, 3
            ),
            projection_matrix=np.asarray(d["projection_matrix"], dtype=np.float64).reshape(3, 4),
        )

    @classmethod
    def from_yaml(cls, text: str) -> "CameraInfo":
        """From a ``camera_info.yaml`` as pptof (and ROS's camera_calibration_parsers)
        write it: flat ``key: value`` lines and ``data: [...]`` lists under each matrix."""
        fields: Dict[str, Any] = {}
        key: Optional[str] = None
        for line in text.splitlines():
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            if not line.startswith(" "):
                key, _, value = line.partition(":")
                key = key.strip()
                value = value.strip()
                if value:
                    fields[key] = value
            elif key is not None and line.strip().startswith("data:"):
                inner = line.split("[", 1)[1].rsplit("]", 1)[0]
                values: List[float] = [float(v) for v in inner.split(",") if v.strip()]
                fields[key] = values
        return cls.from_json(fields)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraInfo):
            return NotImplemented
        return (
            (self.width, self.height, self.distortion_model)
            == (other.width, other.height, other.distortion_model)
            and all(
                np.array_equal(getattr(self, m), getattr(other, m))
                for m in (
                    "camera_matrix",
                    "distortion_coefficients",
                    "rectification_matrix",
                    "projection_matrix",
                )
            )
        )

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    def points(self, depth: np.ndarray) -> np.ndarray:
        """The finite pixels of a z-depth image (H x W, metres) as N x 3 points (float64,
        metres) in the camera optical frame, row-major order: x = (u - cx) z / fx,
        y = (v - cy) z / fy."""
        depth = np.asarray(depth)
        if depth.shape != (self.height, self.width):
            raise ValueError(f"a {depth.shape} depth image for a {self.width} x {self.height} camera")
        v, u = np.nonzero(np.isfinite(depth))
        z = depth[v, u].astype(np.float64)
        x = (u - self.cx) * z / self.fx
        y = (v - self.cy) * z / self.fy
        return np.stack([x, y, z], axis=1)

    def points_organized(self, depth: np.ndarray) -> np.ndarray:
        """A z-depth image (H x W, metres) as H x W x 3 points (float64, metres) in the
        camera optical frame, NaN where the depth is not finite."""
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != (self.height, self.width):
            raise ValueError(f"a {depth.shape} depth image for a {self.width} x {self.height} camera")
        v, u = np.mgrid[0 : self.height, 0 : self.width]
        z = np.where(np.isfinite(depth), depth, np.nan)
        return np.stack([(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z], axis=2)
