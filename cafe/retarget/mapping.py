"""Pure retargeting math (SPEC.md §3, paper Eq. 2–6).

Every function is side-effect free and frame-explicit: `T_a_b` is the pose of frame b in
frame a, `R_a_b` its rotation, `p_a_x` the point x in frame a (SPEC.md §2). Units: metres,
radians, seconds. Rotations are 3×3 numpy arrays; transforms are `pin.SE3`. Geodesic
interpolation uses pinocchio's `exp3`/`log3` (SO(3) exponential map = SLERP at constant
angular speed), never hand-written quaternion algebra.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

_E_Y = np.array([0.0, 1.0, 0.0])
_E_Z = np.array([0.0, 0.0, 1.0])


def quat_wxyz_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion given as [w, x, y, z] (the wire order)."""
    return pin.Quaternion(
        float(q_wxyz[0]), float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3])
    ).toRotationMatrix()


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """[w, x, y, z] of a rotation matrix (w ≥ 0)."""
    q = pin.Quaternion(R)
    wxyz = np.array([q.w, q.x, q.y, q.z])
    return -wxyz if wxyz[0] < 0 else wxyz


def natural_target(
    p_sh_hand: np.ndarray,
    R_sh_hand: np.ndarray,
    s: np.ndarray,
    T_ab_w: pin.SE3,
    R_hand_ee: np.ndarray,
) -> pin.SE3:
    """Natural-mode target `T_ab_ee` in the arm-base frame (paper Eq. 2–3).

    p_w_ee = s ∘ p_sh_hand (the shoulder frame sh and the origin w are both world-aligned,
    so the scaled hand position is read directly in w); p_ab_ee = T_ab_w · p_w_ee;
    R_ab_ee = R_ab_w · R_sh_hand · R_hand_ee.

    Args:
        p_sh_hand: hand position in the shoulder frame [m], shape (3,).
        R_sh_hand: hand orientation in the shoulder frame, shape (3, 3).
        s: per-axis scale (Eq. 1), shape (3,).
        T_ab_w: retargeting origin w in the arm base frame.
        R_hand_ee: constant hand → gripper alignment, shape (3, 3).
    """
    p_w_ee = s * p_sh_hand
    p_ab_ee = T_ab_w.act(p_w_ee)
    R_ab_ee = T_ab_w.rotation @ R_sh_hand @ R_hand_ee
    return pin.SE3(R_ab_ee, p_ab_ee)


def fine_rotation_step(
    R_ab_ee: np.ndarray, u: np.ndarray, dt: float, s1: float, s2: float
) -> np.ndarray:
    """One joystick-assisted update (paper Eq. 4–6): R · ΔR_y(θ2) · ΔR_z(θ1).

    θ1 = s1·u1·dt is the in-plane rotation about the gripper's own z (approach) axis,
    θ2 = s2·u2·dt the pitch about its own y axis; s1, s2 are rates [rad/s] at full stick
    deflection, so the result does not depend on the update rate. Right multiplication
    means the rotation is about the gripper's own axes, in any base frame (ab or world).

    Args:
        R_ab_ee: current target orientation, shape (3, 3).
        u: stick deflection [u1 horizontal, u2 vertical] in [-1, 1], shape (2,).
        dt: time since the previous update [s].
        s1, s2: rotation rates at full deflection [rad/s].
    """
    theta1 = s1 * float(u[0]) * dt
    theta2 = s2 * float(u[1]) * dt
    return R_ab_ee @ pin.exp3(theta2 * _E_Y) @ pin.exp3(theta1 * _E_Z)


def _norm3(w: np.ndarray) -> float:
    """‖w‖ of a 3-vector: the same value as `np.linalg.norm` (√(w·w), the same dot),
    without its ~3 µs of dispatch per call (each arm's target step runs this every tick)."""
    return math.sqrt(float(w @ w))


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic distance between two rotations [rad], in [0, π]."""
    return _norm3(pin.log3(R_a.T @ R_b))


def rotate_toward(R_from: np.ndarray, R_to: np.ndarray, max_angle: float) -> np.ndarray:
    """SLERP from `R_from` toward `R_to` by at most `max_angle` [rad] along the geodesic.

    Returns `R_to` itself when it is within `max_angle`.
    """
    w = pin.log3(R_from.T @ R_to)
    angle = _norm3(w)
    if angle <= max_angle:
        return R_to.copy()
    return R_from @ pin.exp3(w * (max_angle / angle))


def step_toward(T_from: pin.SE3, T_to: pin.SE3, max_distance: float, max_angle: float) -> pin.SE3:
    """Move a pose toward another by at most `max_distance` [m] and `max_angle` [rad].

    Translation moves on the straight line, rotation on the SO(3) geodesic; the two are
    bounded independently (each saturates on its own). Both poses in the same frame.
    """
    R, p = step_toward_parts(
        T_from.rotation, T_from.translation, T_to.rotation, T_to.translation,
        max_distance, max_angle,
    )  # fmt: skip
    return pin.SE3(R, p)


def step_toward_parts(
    R_from: np.ndarray,
    p_from: np.ndarray,
    R_to: np.ndarray,
    p_to: np.ndarray,
    max_distance: float,
    max_angle: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`step_toward` on rotations and positions: (R, p), new arrays (the inputs may be
    views into a `pin.SE3`). The retargeter's tick calls this form: it saves building
    the goal as an SE3 first (~3 µs per arm on the 2-core AMD VM)."""
    d = p_to - p_from
    dist = _norm3(d)
    if dist <= max_distance:
        p = p_to.copy()
    else:
        p = p_from + d * (max_distance / dist)
    return rotate_toward(R_from, R_to, max_angle), p


def clip_position(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Clip a position to an axis-aligned box [lo, hi] (same frame) [m]."""
    return np.minimum(np.maximum(p, lo), hi)


def relative_target(
    T_world_ee_clutch: pin.SE3,
    p_sh_hand_clutch: np.ndarray,
    R_sh_hand_clutch: np.ndarray,
    p_sh_hand: np.ndarray,
    R_sh_hand: np.ndarray,
    scale: np.ndarray,
    R_world_w: np.ndarray,
) -> pin.SE3:
    """Relative-mode (clutch) target `T_world_ee` (the R-TeleVision baseline).

    The hand motion since the clutch closed, measured in the (world-aligned) shoulder
    frame, is applied to the target pose at the clutch in the world frame, the way natural
    mode would move the gripper for the same hand motion:

        p_world_ee = p_world_ee_clutch + R_world_w · (scale ∘ (p_sh_hand − p_sh_hand_clutch))
        R_world_ee = (R_world_w · ΔR_sh · R_world_wᵀ) · R_world_ee_clutch,
        ΔR_sh = R_sh_hand · R_sh_hand_clutchᵀ

    so translating the hand along world x moves the gripper along world x, and turning the
    hand about a world axis turns the gripper about the same world axis (through the
    gripper's own origin).

    Args:
        T_world_ee_clutch: the target when the clutch closed.
        p_sh_hand_clutch, R_sh_hand_clutch: the hand pose when the clutch closed.
        p_sh_hand, R_sh_hand: the current hand pose (shoulder frame) [m].
        scale: per-axis displacement scale, shape (3,).
        R_world_w: orientation of w in the world (identity by construction).
    """
    dp_world = R_world_w @ (scale * (p_sh_hand - p_sh_hand_clutch))
    dR_world = R_world_w @ (R_sh_hand @ R_sh_hand_clutch.T) @ R_world_w.T
    return pin.SE3(dR_world @ T_world_ee_clutch.rotation, T_world_ee_clutch.translation + dp_world)
