"""Pure retargeting math (cafe/retarget/mapping.py), checked against independent
formulas built with scipy's Rotation and plain homogeneous matrices."""

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from cafe.retarget.mapping import (
    _norm3,
    clip_position,
    fine_rotation_step,
    matrix_to_quat_wxyz,
    natural_target,
    quat_wxyz_to_matrix,
    relative_target,
    rotate_toward,
    rotation_angle,
    step_toward,
    step_toward_parts,
)

SIDES = ["left", "right"]
N_RANDOM = 200
ATOL = 1e-12


def _random_hand(rng, n):
    p = rng.uniform([0.1, -0.35, -0.5], [0.6, 0.35, 0.2], size=(n, 3))
    R = Rotation.random(n, random_state=rng).as_matrix()
    return p, R


@pytest.mark.parametrize("side", SIDES)
def test_natural_target_eq2_eq3(side, cfg, derived):
    """T_ab_ee = (T_ab_w·(s∘p), R_ab_w·R_sh_hand·R_hand_ee) for random hand poses."""
    rng = np.random.default_rng(1 if side == "left" else 2)
    fr = derived.arms[side]
    H_ab_w = fr.T_ab_w.homogeneous
    R_hand_ee = Rotation.from_euler("ZYX", cfg.retarget.R_hand_ee.rpy_deg[::-1], degrees=True)
    for p, R in zip(*_random_hand(rng, N_RANDOM), strict=True):
        T = natural_target(p, R, derived.s, fr.T_ab_w, cfg.retarget.R_hand_ee.rotation())
        p_expected = (H_ab_w @ np.append(derived.s * p, 1.0))[:3]
        R_expected = H_ab_w[:3, :3] @ R @ R_hand_ee.as_matrix()
        np.testing.assert_allclose(T.translation, p_expected, atol=ATOL)
        np.testing.assert_allclose(T.rotation, R_expected, atol=ATOL)


def test_natural_target_uses_per_axis_scale(derived):
    """Moving the hand by 1 cm along each shoulder axis moves p_w_ee by s_k cm."""
    fr = derived.arms["left"]
    base = np.array([0.3, 0.0, -0.2])
    R = np.eye(3)
    T0 = natural_target(base, R, derived.s, fr.T_ab_w, R)
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = 0.01
        T1 = natural_target(base + dp, R, derived.s, fr.T_ab_w, R)
        # Back in w (world-aligned): R_w_ab · (p1 - p0).
        d_w = fr.T_ab_w.rotation.T @ (T1.translation - T0.translation)
        expected = np.zeros(3)
        expected[k] = 0.01 * derived.s[k]
        np.testing.assert_allclose(d_w, expected, atol=ATOL)


def test_quaternion_order_is_wxyz():
    rng = np.random.default_rng(3)
    for rot in Rotation.random(50, random_state=rng):
        x, y, z, w = rot.as_quat()
        np.testing.assert_allclose(quat_wxyz_to_matrix([w, x, y, z]), rot.as_matrix(), atol=1e-12)
        q = matrix_to_quat_wxyz(rot.as_matrix())
        assert q[0] >= 0
        np.testing.assert_allclose(quat_wxyz_to_matrix(q), rot.as_matrix(), atol=1e-12)


@pytest.mark.parametrize(
    ("u", "dt"),
    [
        pytest.param([0.7, -0.4], 0.02, id="both-50Hz"),
        pytest.param([-1.0, 1.0], 1 / 30, id="full-30Hz"),
        pytest.param([0.3, 0.9], 0.5, id="large-step"),
    ],
)
def test_fine_step_factor_order_eq5(u, dt):
    """R ← R · ΔR_y(θ2) · ΔR_z(θ1), θ = s·u·dt; the other order gives a different result."""
    rng = np.random.default_rng(4)
    s1, s2 = 1.3, 0.8
    R0 = Rotation.random(random_state=rng).as_matrix()
    th1, th2 = s1 * u[0] * dt, s2 * u[1] * dt
    Ry = Rotation.from_euler("y", th2).as_matrix()
    Rz = Rotation.from_euler("z", th1).as_matrix()
    R1 = fine_rotation_step(R0, np.array(u), dt, s1, s2)
    np.testing.assert_allclose(R1, R0 @ Ry @ Rz, atol=1e-12)
    assert not np.allclose(R1, R0 @ Rz @ Ry, atol=1e-6)


def test_fine_step_matrices_match_eq6():
    """ΔR(θ1) about z and ΔR(θ2) about y exactly as written in Eq. 6."""
    th = 0.37
    c, s = np.cos(th), np.sin(th)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    np.testing.assert_allclose(fine_rotation_step(np.eye(3), [th, 0], 1.0, 1.0, 1.0), Rz)
    np.testing.assert_allclose(fine_rotation_step(np.eye(3), [0, th], 1.0, 1.0, 1.0), Ry)


def test_rotate_toward_is_constant_speed_geodesic():
    rng = np.random.default_rng(5)
    for _ in range(N_RANDOM):
        Ra, Rb = Rotation.random(2, random_state=rng).as_matrix()
        total = rotation_angle(Ra, Rb)
        step = rng.uniform(0.0, 0.5)
        R = rotate_toward(Ra, Rb, step)
        moved = rotation_angle(Ra, R)
        if total <= step:
            np.testing.assert_allclose(R, Rb, atol=1e-12)
        else:
            assert moved == pytest.approx(step, abs=1e-9)
            # On the geodesic: the remaining angle is exactly total - step.
            assert rotation_angle(R, Rb) == pytest.approx(total - step, abs=1e-9)


def test_step_toward_bounds_each_part():
    rng = np.random.default_rng(6)
    for _ in range(N_RANDOM):
        Ra, Rb = Rotation.random(2, random_state=rng).as_matrix()
        pa, pb = rng.uniform(-1, 1, size=(2, 3))
        v, w = rng.uniform(0.0, 0.3, size=2)
        T = step_toward(pin.SE3(Ra, pa), pin.SE3(Rb, pb), v, w)
        d = np.linalg.norm(T.translation - pa)
        assert d <= v + 1e-12
        assert rotation_angle(Ra, T.rotation) <= w + 1e-9
        # The translation lies on the segment pa → pb.
        frac = d / np.linalg.norm(pb - pa)
        np.testing.assert_allclose(T.translation, pa + frac * (pb - pa), atol=1e-12)


def test_step_toward_reaches_close_target():
    Ta = pin.SE3(np.eye(3), np.zeros(3))
    Tb = pin.SE3(Rotation.from_euler("x", 0.01).as_matrix(), np.array([0.001, 0, 0]))
    T = step_toward(Ta, Tb, 0.01, 0.1)
    assert T.isApprox(Tb, 1e-12)


@pytest.mark.parametrize(
    ("p", "expected"),
    [
        pytest.param([0.5, 0.0, 1.0], [0.5, 0.0, 1.0], id="inside"),
        pytest.param([2.0, 0.0, 1.0], [1.0, 0.0, 1.0], id="beyond-x"),
        pytest.param([-1.0, 5.0, 0.0], [0.2, 0.7, 0.7], id="corner"),
        pytest.param([0.5, -0.4, 9.0], [0.5, -0.3, 1.55], id="above"),
    ],
)
def test_clip_position(p, expected):
    lo, hi = np.array([0.2, -0.3, 0.7]), np.array([1.0, 0.7, 1.55])
    np.testing.assert_allclose(clip_position(np.array(p), lo, hi), expected)


def test_relative_target_applies_scaled_displacement_and_world_rotation():
    rng = np.random.default_rng(7)
    scale = np.array([1.4, 1.8, 1.4])
    for _ in range(N_RANDOM):
        R_c, R_h0, R_h1 = Rotation.random(3, random_state=rng).as_matrix()
        T_clutch = pin.SE3(R_c, rng.uniform(-1, 1, 3))
        p0, p1 = rng.uniform(-0.5, 0.5, size=(2, 3))
        T = relative_target(T_clutch, p0, R_h0, p1, R_h1, scale, np.eye(3))
        np.testing.assert_allclose(
            T.translation, T_clutch.translation + scale * (p1 - p0), atol=1e-12
        )
        np.testing.assert_allclose(T.rotation, R_h1 @ R_h0.T @ R_c, atol=1e-12)
        # No hand motion → the clutch pose.
        T0 = relative_target(T_clutch, p0, R_h0, p0, R_h0, scale, np.eye(3))
        assert T0.isApprox(T_clutch, 1e-12)


def test_norm3_is_numpys_norm_bit_for_bit():
    """`_norm3` (the retargeter's per-tick ‖w‖) returns exactly `np.linalg.norm`'s value,
    so the faster form changes no target: seeded vectors over many magnitudes."""
    rng = np.random.default_rng(12)
    for v in rng.standard_normal((2000, 3)) * 10.0 ** rng.uniform(-9, 3, (2000, 1)):
        assert _norm3(v) == float(np.linalg.norm(v))


def test_step_toward_parts_leave_the_inputs_alone():
    """The parts form returns new arrays even when nothing is clipped: the caller passes
    views into `pin.SE3` objects it keeps (the retargeter's current and goal pose)."""
    Ta, Tb = pin.SE3.Random(), pin.SE3.Random()
    Tb0 = Tb.copy()
    R, p = step_toward_parts(Ta.rotation, Ta.translation, Tb.rotation, Tb.translation, 1e3, 1e3)
    np.testing.assert_array_equal(R, Tb0.rotation)  # within both bounds: the goal itself
    np.testing.assert_array_equal(p, Tb0.translation)
    R[0, 0] += 1.0
    p[0] += 1.0
    np.testing.assert_array_equal(Tb.rotation, Tb0.rotation)
    np.testing.assert_array_equal(Tb.translation, Tb0.translation)
