"""Small value types passed between intake, retargeting and the service."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(slots=True)
class HandPose:
    """An operator hand pose in that side's shoulder frame `sh_i` (x fwd, y left, z up)."""

    p: np.ndarray
    """Position of the hand in sh_i [m], shape (3,)."""
    q: np.ndarray
    """Orientation R_sh_hand as a unit quaternion [w, x, y, z], shape (4,)."""
    t: float = 0.0
    """Arrival (monotonic) time [s]."""


@dataclass(slots=True)
class ControllerSide:
    """One VR controller after the configured mapping (hysteresis, dead-zone, edges)."""

    fine_held: bool = False
    """L2/R2: trigger held (hysteresis applied)."""
    stick: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """L3/R3 after the dead-zone: [u1 horizontal (right +), u2 vertical (up +)] in [-1, 1]."""
    engage_edge: bool = False
    """Rising edge of the engagement button in this sample."""
    view_edge: bool = False
    """Rising edge of the wrist-view button (L4/R4) in this sample."""
    grip_closed: bool = False
    """Gripper closes while the grip value is above the threshold."""
    t: float = 0.0
    """Arrival (monotonic) time [s]."""
