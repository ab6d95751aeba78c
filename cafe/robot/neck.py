"""Neck and stereo-eye geometry shared by the MuJoCo model and the visualization math.

Neck: base `nb` (constant `T_world_nb`), pan about nb-z, then tilt about the panned y axis
(positive tilt looks down), giving the neck end `ne` (x forward, y left, z up at zero).
Eyes: optical frames `eye_j` (x right, y down, z forward) at `eye_offset ± baseline/2`
along ne-y (left eye on +y).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

# Columns are the eye optical axes expressed in ne: x_eye = -y_ne, y_eye = -z_ne, z_eye = x_ne.
R_NE_EYE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
# MuJoCo cameras look along their -z with y up: optical = mujoco_cam · diag(1, -1, -1).
R_MJCAM_OPTICAL = np.diag([1.0, -1.0, -1.0])

EYE_SIGN = {"left": 1.0, "right": -1.0}


def T_nb_ne(pan: float, tilt: float) -> pin.SE3:
    """Neck end in the neck base for pan/tilt angles [rad]."""
    R = pin.rpy.rpyToMatrix(0.0, 0.0, pan) @ pin.rpy.rpyToMatrix(0.0, tilt, 0.0)
    return pin.SE3(R, np.zeros(3))


def T_ne_eye(eye: str, eye_offset: np.ndarray, baseline: float) -> pin.SE3:
    """Optical frame of eye `eye` ('left'/'right') in the neck end frame."""
    p = np.asarray(eye_offset, dtype=float) + np.array([0.0, EYE_SIGN[eye] * baseline / 2, 0.0])
    return pin.SE3(R_NE_EYE, p)


def T_world_eye(
    T_world_nb: pin.SE3, pan: float, tilt: float, eye: str, eye_offset: np.ndarray, baseline: float
) -> pin.SE3:
    """Eye optical frame in the world for the given neck angles."""
    return T_world_nb * T_nb_ne(pan, tilt) * T_ne_eye(eye, eye_offset, baseline)
