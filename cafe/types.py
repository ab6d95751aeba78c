"""Small value types passed between intake, retargeting and the service."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from cafe.errors import CafeError

QUAT_NORM_TOL = 1e-3
"""Wire quaternions with |‖q‖ − 1| below this are re-normalised; others are rejected."""
MAX_HAND_DISTANCE = 3.0
"""A hand farther than this from its shoulder is a bad sample [m]."""
ROTATION_TOL = 1e-6
"""Largest accepted |RᵀR − I| entry and |det R − 1| of a hand rotation matrix."""


class InvalidHandPose(CafeError, ValueError):
    """A hand pose that must not reach the retargeter (non-finite, non-unit, too far)."""


@dataclass(slots=True, frozen=True)
class HandPose:
    """An operator hand pose in that side's shoulder frame `sh_i` (x fwd, y left, z up).

    Valid by construction: building one checks it (finite, |p| ≤ `MAX_HAND_DISTANCE`,
    `R` orthonormal with det +1) and raises `InvalidHandPose` otherwise, so a pose is
    validated exactly once, where it is decoded, and every consumer can trust it. The
    orientation is kept as the rotation matrix the retargeter uses (no quaternion round
    trip); `from_quat` converts a wire quaternion once.
    """

    p: np.ndarray
    """Position of the hand p_sh_hand [m], shape (3,), float64."""
    R: np.ndarray
    """Orientation R_sh_hand, shape (3, 3), float64, orthonormal."""
    t: float = 0.0
    """Arrival (monotonic) time [s]."""

    def __post_init__(self) -> None:
        try:
            p = np.array(self.p, dtype=np.float64).reshape(3)
            R = np.array(self.R, dtype=np.float64).reshape(3, 3)
        except (TypeError, ValueError) as exc:
            raise InvalidHandPose(f"hand pose has the wrong shape: {exc}") from None
        # Plain floats, not numpy calls (~1-4 µs each on the 2-core AMD VM): this runs for
        # every pose datagram on the control thread. A sum is finite iff every entry is
        # (entries so large that they overflow it are out of range anyway).
        x, y, z = p.tolist()
        (a, b, c), (d, e, f), (g, h, i) = R.tolist()
        if not math.isfinite(x + y + z + a + b + c + d + e + f + g + h + i):
            raise InvalidHandPose("hand pose is not finite")
        if x * x + y * y + z * z > MAX_HAND_DISTANCE**2:
            raise InvalidHandPose(f"hand farther than {MAX_HAND_DISTANCE} m from the shoulder")
        # RᵀR − I (symmetric: its 6 distinct entries, products of R's columns) and det R.
        off = (
            abs(a * a + d * d + g * g - 1.0),
            abs(b * b + e * e + h * h - 1.0),
            abs(c * c + f * f + i * i - 1.0),
            abs(a * b + d * e + g * h),
            abs(a * c + d * f + g * i),
            abs(b * c + e * f + h * i),
        )
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        if max(off) > ROTATION_TOL or abs(det - 1.0) > ROTATION_TOL:
            raise InvalidHandPose("hand orientation is not a rotation matrix")
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "R", R)

    @classmethod
    def from_quat(cls, p, q_wxyz, t: float = 0.0) -> HandPose:
        """A pose from a wire quaternion [w, x, y, z]: re-normalised if its norm is within
        `QUAT_NORM_TOL` of 1, else `InvalidHandPose`."""
        try:
            q = np.asarray(q_wxyz, dtype=np.float64).reshape(4)
        except (TypeError, ValueError) as exc:
            raise InvalidHandPose(f"hand quaternion has the wrong shape: {exc}") from None
        norm = math.sqrt(float(q @ q))
        if not math.isfinite(norm) or abs(norm - 1.0) >= QUAT_NORM_TOL:
            raise InvalidHandPose("hand quaternion is not of unit norm")
        w, x, y, z = (float(c) / norm for c in q)
        # Four floats, never a 3x3 array: pin.Quaternion(ndarray 3x3) leaks (pinocchio 4.1).
        return cls(p, pin.Quaternion(w, x, y, z).toRotationMatrix(), t)

    def quat_wxyz(self) -> np.ndarray:
        """The orientation as a unit quaternion [w, x, y, z] with w ≥ 0 (for encoders)."""
        from scipy.spatial.transform import Rotation

        x, y, z, w = Rotation.from_matrix(self.R).as_quat()
        q = np.array([w, x, y, z])
        return -q if w < 0 else q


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
    click_edge: bool = False
    """Rising edge of the thumbstick click (L3/R3 pressed) in this sample; the left one
    starts/saves a recorded episode (issue #15)."""
    grip_closed: bool = False
    """Gripper closes while the grip value is above the threshold."""
    t: float = 0.0
    """Arrival (monotonic) time [s]."""
