"""Pinhole intrinsics of the robot's cameras (eye and wrist), from the configuration.

MuJoCo renders a camera with a vertical field of view `fovy` and square pixels, so

    fy = fx = (height / 2) / tan(fovy / 2)        [px]
    cx = (width - 1) / 2,  cy = (height - 1) / 2  [px]

with the pixel-centre convention: pixel (u, v) = (column, row) has its centre at integer
coordinates, (0, 0) is the centre of the top-left pixel. A point `p_eye` in the camera's
optical frame (x right, y down, z forward) [m] projects to u = fx·x/z + cx, v = fy·y/z + cy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cafe.config.models import CafeConfig, CameraConfig, RobotConfig


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole model of a rendered camera (see the module docstring for conventions)."""

    fovy_deg: float
    """Vertical field of view [deg]."""
    width: int
    """Image width [px]."""
    height: int
    """Image height [px]."""

    @classmethod
    def from_config(cls, cam: CameraConfig) -> CameraIntrinsics:
        return cls(fovy_deg=float(cam.fovy_deg), width=int(cam.width), height=int(cam.height))

    @property
    def fy(self) -> float:
        """Vertical focal length [px]."""
        return 0.5 * self.height / math.tan(math.radians(self.fovy_deg) / 2)

    @property
    def fx(self) -> float:
        """Horizontal focal length [px] (square pixels: = fy)."""
        return self.fy

    @property
    def cx(self) -> float:
        """Principal point, column [px]."""
        return (self.width - 1) / 2

    @property
    def cy(self) -> float:
        """Principal point, row [px]."""
        return (self.height - 1) / 2

    @property
    def fovx_deg(self) -> float:
        """Horizontal field of view [deg]."""
        return math.degrees(2 * math.atan(0.5 * self.width / self.fx))

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates [u, v] [px] of points `p_cam` (..., 3) in the optical frame [m]
        (z > 0 in front of the camera)."""
        p = np.asarray(p_cam, dtype=float)
        z = p[..., 2]
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], -1)


@dataclass(frozen=True)
class RobotCameras:
    """Intrinsics of every camera of the robot; names are the MuJoCo camera names."""

    eye: CameraIntrinsics
    """Both stereo eye cameras (`eye_left`, `eye_right`)."""
    wrist: CameraIntrinsics
    """Both wrist cameras (`wrist_left`, `wrist_right`)."""

    @classmethod
    def from_config(cls, cfg: CafeConfig | RobotConfig) -> RobotCameras:
        rc = cfg.robot if isinstance(cfg, CafeConfig) else cfg
        return cls(
            eye=CameraIntrinsics.from_config(rc.neck.eye_camera),
            wrist=CameraIntrinsics.from_config(rc.wrist_camera),
        )

    def by_name(self, name: str) -> CameraIntrinsics:
        """Intrinsics of MuJoCo camera `name` (`eye_left`, `eye_right`, `wrist_left`, ...)."""
        if name.startswith("eye_"):
            return self.eye
        if name.startswith("wrist_"):
            return self.wrist
        raise KeyError(f"unknown camera {name!r}")
