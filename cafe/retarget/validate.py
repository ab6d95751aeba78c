"""Input validation shared by every pose source: nothing non-finite or non-unit gets through."""

from __future__ import annotations

import math

import numpy as np

QUAT_NORM_TOL = 1e-3
"""Quaternions with |‖q‖ − 1| below this are re-normalised; others are rejected."""
MAX_HAND_DISTANCE = 3.0
"""A hand farther than this from its shoulder is a bad sample [m]."""


def validate_pose(p, q) -> tuple[np.ndarray, np.ndarray] | None:
    """Check a hand pose (position [m], quaternion [w, x, y, z]).

    Returns float64 copies (the quaternion re-normalised) or None if the pose must be
    dropped: wrong shape, NaN/inf, a quaternion whose norm is off by ≥ 1e-3, or a position
    farther than `MAX_HAND_DISTANCE` from the shoulder.
    """
    try:
        p_arr = np.asarray(p, dtype=np.float64).reshape(3)
        q_arr = np.asarray(q, dtype=np.float64).reshape(4)
    except (TypeError, ValueError):
        return None
    if not (np.all(np.isfinite(p_arr)) and np.all(np.isfinite(q_arr))):
        return None
    norm = math.sqrt(float(q_arr @ q_arr))
    if abs(norm - 1.0) >= QUAT_NORM_TOL:
        return None
    if float(p_arr @ p_arr) > MAX_HAND_DISTANCE**2:
        return None
    return p_arr, q_arr / norm
