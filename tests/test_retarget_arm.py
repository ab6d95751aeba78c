"""The per-arm retargeting state machine (cafe/retarget/arm.py): modes, fine mode
(Eq. 4–6), recovery, relative clutch, engagement, hold, speed bounds, bad input."""

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from cafe.retarget import ArmRetargeter, Mode
from cafe.retarget.arm import MAX_STEP_DT
from cafe.retarget.mapping import rotation_angle
from cafe.types import ControllerSide, HandPose, InvalidHandPose

SIDES = ["left", "right"]
RATES_HZ = [30, 50, 90]
ANGLE_TOL = 1e-6  # [rad]
POS_TOL = 1e-9  # [m]
SPEED_SLACK = 1e-9  # numerical slack on a per-step bound


# ----------------------------------------------------------------------------- helpers


def _cfg(cfg, **retarget):
    return cfg.model_copy(update={"retarget": cfg.retarget.model_copy(update=retarget)})


def _hand(p, R=None, t=0.0):
    R = np.eye(3) if R is None else R
    return HandPose(p=np.asarray(p, dtype=float), R=R, t=t)


def _ctrl(fine=False, stick=(0.0, 0.0), engage=False, grip=False):
    return ControllerSide(
        fine_held=fine, stick=np.array(stick, dtype=float), engage_edge=engage, grip_closed=grip
    )


NEUTRAL_P = np.array([0.3, 0.0, -0.25])
"""A comfortable hand position in the shoulder frame [m]; its natural target is inside
both arms' workspace boxes."""
NEUTRAL_R = Rotation.from_euler("xyz", [0.1, -0.2, 0.15]).as_matrix()


def _neutral_hand(side):
    p = NEUTRAL_P.copy()
    p[1] = 0.05 if side == "left" else -0.05
    return _hand(p, NEUTRAL_R)


def _natural_world(side, cfg, derived, hand):
    """Natural-mode world target of a hand sample, via a fresh retargeter."""
    probe = ArmRetargeter(side, cfg, derived)
    probe.reset(pin.SE3.Identity(), 0.0)
    probe.update(0.0, hand=hand)
    return probe.T_world_natural


def _make(side, cfg, derived, **retarget):
    return ArmRetargeter(side, _cfg(cfg, **retarget), derived)


def _start_pose(side):
    """A measured pose inside the workspace box, gripper pointing down."""
    y = 0.25 if side == "left" else -0.25
    return pin.SE3(Rotation.from_euler("x", np.pi).as_matrix(), np.array([0.55, y, 1.0]))


def _engaged_tracking(side, cfg, derived, t=0.0, **retarget):
    """A retargeter reset at the natural pose of the neutral hand and engaged on it, so it
    is tracking (converged) after one update."""
    r = _make(side, cfg, derived, **retarget)
    hand = _neutral_hand(side)
    T_nat = _natural_world(side, cfg, derived, hand)
    box = cfg.robot.arms[side].workspace
    assert np.all(T_nat.translation > box.min) and np.all(T_nat.translation < box.max)
    r.reset(T_nat, t)
    r.update(t, hand=hand, ctrl=_ctrl(engage=True))
    assert r.mode in (Mode.NATURAL, Mode.RELATIVE_IDLE)
    assert not r.converging
    return r, hand


def _step_ok(T_a, T_b, dt, v_max, w_max):
    dist = float(np.linalg.norm(T_b.translation - T_a.translation))
    ang = rotation_angle(T_a.rotation, T_b.rotation)
    dt = min(dt, MAX_STEP_DT)
    return dist <= v_max * dt + SPEED_SLACK and ang <= w_max * dt + SPEED_SLACK, dist, ang


# ----------------------------------------------------------------------------- start


@pytest.mark.parametrize("side", SIDES)
def test_reset_is_bumpless_and_idle_ignores_hand(side, cfg, derived):
    r = _make(side, cfg, derived)
    T0 = _start_pose(side)
    r.reset(T0, 1.0)
    assert r.mode is Mode.IDLE
    assert r.target.isApprox(T0, 1e-12)
    for k in range(30):
        r.update(1.0 + k / 60, hand=_hand([0.5, 0.2, 0.1]), ctrl=_ctrl(fine=True, grip=True))
        assert r.mode is Mode.IDLE
        assert r.target.isApprox(T0, 1e-12)
    assert not r.gripper_closed


def test_update_before_reset_raises(cfg, derived):
    r = ArmRetargeter("left", cfg, derived)
    with pytest.raises(RuntimeError):
        r.update(0.0, hand=_neutral_hand("left"))


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize("rate", RATES_HZ)
def test_engage_converges_at_engage_speed_then_tracks(side, rate, cfg, derived):
    rc = cfg.retarget
    r = _make(side, cfg, derived)
    hand = _neutral_hand(side)
    T_nat = _natural_world(side, cfg, derived, hand)
    r.reset(_start_pose(side), 0.0)
    r.update(0.0, hand=hand)
    assert r.mode is Mode.IDLE
    r.update(0.0, ctrl=_ctrl(engage=True))
    assert r.mode is Mode.NATURAL and r.converging
    dt = 1.0 / rate
    prev = r.target
    steps = 0
    while r.converging:
        steps += 1
        assert steps < 20 * rate, "did not converge"
        r.update(steps * dt, hand=hand)
        ok, dist, ang = _step_ok(
            prev, r.target, dt, rc.engage_linear_speed, rc.engage_angular_speed
        )
        assert ok, (dist, ang)
        prev = r.target
    # The start is far from the hand pose: convergence takes many steps, not one jump.
    assert steps > 0.5 * rate
    r.update((steps + 1) * dt, hand=hand)
    assert r.target.isApprox(T_nat, 1e-9)


@pytest.mark.parametrize("side", SIDES)
def test_disengage_holds_target(side, cfg, derived):
    r, hand = _engaged_tracking(side, cfg, derived)
    T_hold = r.target
    r.update(0.02, ctrl=_ctrl(engage=True))
    assert r.mode is Mode.IDLE
    for k in range(20):
        r.update(0.04 + k / 60, hand=_hand(NEUTRAL_P + [0.1, 0.0, 0.05]))
        assert r.target.isApprox(T_hold, 1e-12)


# ----------------------------------------------------------------------------- fine mode


def _fine_run(side, cfg, derived, rate, stick, duration):
    """Press the trigger with `stick` at t=0 and update at `rate` for `duration` s."""
    r, hand = _engaged_tracking(side, cfg, derived)
    t0 = 0.0
    r.update(t0, ctrl=_ctrl(fine=True, stick=stick))
    assert r.mode is Mode.FINE
    R0 = r.target.rotation
    n = round(duration * rate)
    for k in range(1, n + 1):
        t = t0 + k / rate
        # Interleave hand and controller samples the way the service would.
        r.update(t, hand=hand, ctrl=_ctrl(fine=True, stick=stick))
    assert r.mode is Mode.FINE
    return r, R0


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize(
    ("stick", "axis"),
    [
        pytest.param((0.8, 0.0), "z", id="u1-inplane-z"),
        pytest.param((-0.5, 0.0), "z", id="u1-negative"),
        pytest.param((0.0, 0.6), "y", id="u2-pitch-y"),
        pytest.param((0.0, -1.0), "y", id="u2-full-down"),
    ],
)
def test_fine_rotates_about_own_axis_independent_of_rate(side, stick, axis, cfg, derived):
    """s·u·T about the gripper's own axis, identical (1e-6 rad) at 30, 50 and 90 Hz."""
    rc = cfg.retarget
    duration = 1.2
    rate_s = rc.s1 * stick[0] if axis == "z" else rc.s2 * stick[1]
    finals = []
    for rate in RATES_HZ:
        r, R0 = _fine_run(side, cfg, derived, rate, stick, duration)
        R_expected = R0 @ Rotation.from_euler(axis, rate_s * duration).as_matrix()
        assert rotation_angle(r.target.rotation, R_expected) < ANGLE_TOL
        # The relative rotation R0ᵀ·R is about the own axis only.
        rotvec = Rotation.from_matrix(R0.T @ r.target.rotation).as_rotvec()
        k = "xyz".index(axis)
        assert rotvec[k] == pytest.approx(rate_s * duration, abs=ANGLE_TOL)
        assert np.linalg.norm(np.delete(rotvec, k)) < ANGLE_TOL
        finals.append(r.target.rotation)
    for R in finals[1:]:
        assert rotation_angle(finals[0], R) < ANGLE_TOL


@pytest.mark.parametrize("side", SIDES)
def test_fine_single_step_factor_order(side, cfg, derived):
    """One update with both stick axes: R · ΔR_y(θ2) · ΔR_z(θ1) (Eq. 5)."""
    rc = cfg.retarget
    r, hand = _engaged_tracking(side, cfg, derived)
    u = (0.7, -0.9)
    r.update(0.0, ctrl=_ctrl(fine=True, stick=u))
    R0 = r.target.rotation
    dt = 0.04
    r.update(dt, hand=hand, ctrl=_ctrl(fine=True, stick=u))
    Ry = Rotation.from_euler("y", rc.s2 * u[1] * dt).as_matrix()
    Rz = Rotation.from_euler("z", rc.s1 * u[0] * dt).as_matrix()
    assert rotation_angle(r.target.rotation, R0 @ Ry @ Rz) < 1e-12
    assert rotation_angle(r.target.rotation, R0 @ Rz @ Ry) > 1e-5


@pytest.mark.parametrize("side", SIDES)
def test_fine_position_follows_hand(side, cfg, derived):
    r, hand = _engaged_tracking(side, cfg, derived)
    r.update(0.0, ctrl=_ctrl(fine=True, stick=(0.5, 0.5)))
    rate = 60
    for k in range(1, 61):
        t = k / rate
        # Slow circle (0.05 m radius, 1 Hz) and a wrist roll that must be ignored.
        p = hand.p + 0.05 * np.array([np.cos(2 * np.pi * t) - 1, np.sin(2 * np.pi * t), 0.0])
        R = NEUTRAL_R @ Rotation.from_euler("x", 0.8 * t).as_matrix()
        h = _hand(p, R)
        r.update(t, hand=h, ctrl=_ctrl(fine=True, stick=(0.5, 0.5)))
        assert r.mode is Mode.FINE
        np.testing.assert_allclose(r.target.translation, r.T_world_natural.translation, atol=1e-9)
        assert rotation_angle(r.target.rotation, r.T_world_natural.rotation) > 0.05 or k < 5


@pytest.mark.parametrize("side", SIDES)
def test_stale_controller_stops_fine_rotation(side, cfg, derived):
    r, hand = _engaged_tracking(side, cfg, derived)
    r.update(0.0, ctrl=_ctrl(fine=True, stick=(1.0, 1.0)))
    R0 = r.target.rotation
    # Only hand samples for 1 s: the stick is ignored once older than input_timeout.
    for k in range(1, 61):
        r.update(k / 60, hand=hand)
    turned = rotation_angle(R0, r.target.rotation)
    assert turned < math.sqrt(2) * (cfg.service.input_timeout + 1 / 60) + 1e-9
    assert r.mode is Mode.FINE


@pytest.mark.parametrize("side", SIDES)
def test_natural_config_ignores_trigger(side, cfg, derived):
    r, hand = _engaged_tracking(side, cfg, derived, mode="natural")
    for k in range(1, 31):
        r.update(k / 30, hand=hand, ctrl=_ctrl(fine=True, stick=(1.0, 1.0)))
        assert r.mode is Mode.NATURAL
        assert r.target.isApprox(r.T_world_natural, 1e-9)


# ----------------------------------------------------------------------------- recovery


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize("rate", [30, 90])
def test_recovery_slerps_at_constant_rate_then_snaps(side, rate, cfg, derived):
    rc = cfg.retarget
    r, _ = _fine_run(side, cfg, derived, rate, (1.0, 0.6), 1.0)
    hand = _neutral_hand(side)
    dt = 1.0 / rate
    t = 1.0
    angle = rotation_angle(r.target.rotation, r.T_world_natural.rotation)
    assert angle > 0.5
    decreases = []
    while True:
        t += dt
        r.update(t, hand=hand, ctrl=_ctrl(fine=False))
        new_angle = rotation_angle(r.target.rotation, r.T_world_natural.rotation)
        if r.mode is Mode.NATURAL:
            break
        assert r.mode is Mode.RECOVERING
        decreases.append(angle - new_angle)
        assert new_angle >= rc.snap_angle
        angle = new_angle
        assert len(decreases) < 10 * rate
    # Per-update decrease is ω_rec·dt; the final step snaps from below-threshold.
    np.testing.assert_allclose(decreases, rc.recovery_rate * dt, atol=1e-9)
    assert angle - rc.recovery_rate * dt < rc.snap_angle
    assert r.target.isApprox(r.T_world_natural, 1e-9)
    # Natural alignment has resumed: the target follows a wrist rotation again.
    R = NEUTRAL_R @ Rotation.from_euler("z", 0.01).as_matrix()
    r.update(t + dt, hand=_hand(hand.p, R))
    assert r.target.isApprox(r.T_world_natural, 1e-9)


@pytest.mark.parametrize("side", SIDES)
def test_recovery_tracks_moving_hand_and_can_reenter_fine(side, cfg, derived):
    r, _ = _fine_run(side, cfg, derived, 50, (1.0, 0.0), 0.8)
    hand = _neutral_hand(side)
    r.update(0.82, hand=hand, ctrl=_ctrl(fine=False))
    assert r.mode is Mode.RECOVERING
    # Hand moves during recovery: position follows, orientation keeps converging.
    R_hand = NEUTRAL_R @ Rotation.from_euler("y", 0.1).as_matrix()
    h = _hand(hand.p + [0.01, 0.0, 0.0], R_hand)
    r.update(0.84, hand=h)
    np.testing.assert_allclose(r.target.translation, r.T_world_natural.translation, atol=1e-9)
    r.update(0.86, ctrl=_ctrl(fine=True))
    assert r.mode is Mode.FINE
    R_fine0 = r.target.rotation
    r.update(0.88, hand=h, ctrl=_ctrl(fine=True))
    assert rotation_angle(R_fine0, r.target.rotation) < 1e-12


# ----------------------------------------------------------------------------- relative


@pytest.mark.parametrize("side", SIDES)
def test_relative_clutch_moves_by_scaled_displacement_and_stays(side, cfg, derived):
    r = _make(side, cfg, derived, mode="relative")
    T0 = _start_pose(side)
    r.reset(T0, 0.0)
    hand = _neutral_hand(side)
    r.update(0.0, hand=hand, ctrl=_ctrl(engage=True))
    assert r.mode is Mode.RELATIVE_IDLE
    assert r.target.isApprox(T0, 1e-12)  # engagement only arms the clutch
    r.update(0.02, ctrl=_ctrl(fine=True))
    assert r.mode is Mode.RELATIVE_ENGAGED
    dp = np.array([0.06, -0.04, 0.05])
    dR = Rotation.from_euler("xyz", [0.2, -0.1, 0.3]).as_matrix()
    n = 60
    for k in range(1, n + 1):
        a = k / n
        R_k = Rotation.from_rotvec(a * Rotation.from_matrix(dR).as_rotvec()).as_matrix()
        r.update(0.02 + k / 60, hand=_hand(hand.p + a * dp, R_k @ NEUTRAL_R), ctrl=_ctrl(fine=True))
    np.testing.assert_allclose(r.target.translation, T0.translation + derived.s * dp, atol=1e-9)
    assert rotation_angle(r.target.rotation, dR @ T0.rotation) < ANGLE_TOL
    T_release = r.target
    r.update(1.1, ctrl=_ctrl(fine=False))
    assert r.mode is Mode.RELATIVE_IDLE
    for k in range(30):
        r.update(1.2 + k / 60, hand=_hand(hand.p - dp, NEUTRAL_R))
        assert r.target.isApprox(T_release, 1e-12)
    # Clutch again: the hand is now elsewhere, yet the target does not jump.
    r.update(2.0, hand=_hand(hand.p - dp, NEUTRAL_R), ctrl=_ctrl(fine=True))
    assert r.mode is Mode.RELATIVE_ENGAGED
    assert r.target.isApprox(T_release, 1e-12)


def test_relative_scale_override(cfg, derived):
    r = _make("left", cfg, derived, mode="relative", relative_scale=0.5)
    T0 = _start_pose("left")
    r.reset(T0, 0.0)
    hand = _neutral_hand("left")
    r.update(0.0, hand=hand, ctrl=_ctrl(engage=True))
    r.update(0.01, ctrl=_ctrl(fine=True))
    dp = np.array([0.02, 0.01, -0.02])
    r.update(0.1, hand=_hand(hand.p + dp, NEUTRAL_R))
    np.testing.assert_allclose(r.target.translation, T0.translation + 0.5 * dp, atol=1e-9)


# ----------------------------------------------------------------------------- hold


@pytest.mark.parametrize("side", SIDES)
def test_hold_freezes_at_measured_and_reengages_without_jump(side, cfg, derived):
    rc = cfg.retarget
    r, hand = _engaged_tracking(side, cfg, derived)
    T_meas = _start_pose(side)  # the robot was pushed away meanwhile
    r.hold(T_meas, 0.5)
    assert r.mode is Mode.HOLD
    assert r.target.isApprox(T_meas, 1e-12)
    for k in range(10):  # controller-only samples keep holding
        r.update(0.5 + k / 50, ctrl=_ctrl(fine=False))
        assert r.mode is Mode.HOLD
        assert r.target.isApprox(T_meas, 1e-12)
    prev, t, dt = r.target, 0.5 + 9 / 50 + 1 / 60, 1 / 60
    r.update(t, hand=hand)
    assert r.mode is Mode.NATURAL and r.converging
    steps = 0
    while r.converging:
        ok, dist, ang = _step_ok(
            prev, r.target, dt, rc.engage_linear_speed, rc.engage_angular_speed
        )
        assert ok, (dist, ang)
        prev = r.target
        t += dt
        steps += 1
        assert steps < 1200
        r.update(t, hand=hand)
    assert steps > 10
    assert r.target.isApprox(r.T_world_natural, 1e-9) or r.mode is Mode.NATURAL


def test_hold_while_idle_returns_to_idle(cfg, derived):
    r = _make("left", cfg, derived)
    r.reset(_start_pose("left"), 0.0)
    r.hold(_start_pose("left"), 0.1)
    assert r.mode is Mode.HOLD
    r.update(0.2, hand=_neutral_hand("left"))
    assert r.mode is Mode.IDLE
    assert r.target.isApprox(_start_pose("left"), 1e-12)


def test_hold_in_relative_mode_reclutches_without_jump(cfg, derived):
    r, hand = _engaged_tracking("right", cfg, derived, mode="relative")
    r.update(0.02, ctrl=_ctrl(fine=True))
    assert r.mode is Mode.RELATIVE_ENGAGED
    T_meas = _start_pose("right")
    r.hold(T_meas, 0.1)
    r.update(0.3, hand=_hand(hand.p + [0.1, 0, 0], NEUTRAL_R))  # the clutch is still held
    assert r.mode is Mode.RELATIVE_ENGAGED
    assert r.target.isApprox(T_meas, 1e-12)


# ----------------------------------------------------------------------------- speed bounds


def _assert_bounded(r, T_prev, dt, cfg, where):
    rc = cfg.retarget
    v, w = (
        (rc.engage_linear_speed, rc.engage_angular_speed)
        if r.converging
        else (rc.max_linear_speed, rc.max_angular_speed)
    )
    ok, dist, ang = _step_ok(T_prev, r.target, dt, v, w)
    assert ok, f"{where}: step {dist:.4f} m / {ang:.4f} rad over {dt:.4f} s"


def _scenario_engage(r, side, t):
    r.update(t, hand=_hand([0.55, 0.0, 0.1], Rotation.from_euler("x", 2.0).as_matrix()))
    r.update(t, ctrl=_ctrl(engage=True))


def _scenario_fine_release(r, side, t):
    r.update(t, ctrl=_ctrl(fine=False))


def _scenario_fine_press(r, side, t):
    # The hand jumps while the trigger is pressed: position must still be bounded.
    r.update(t, hand=_hand([0.55, 0.1, 0.1], NEUTRAL_R), ctrl=_ctrl(fine=True, stick=(1, -1)))


def _scenario_hand_jump(r, side, t):
    r.update(t, hand=_hand([0.5, -0.2, 0.15], Rotation.from_euler("y", 2.5).as_matrix()))


def _scenario_reengage_after_hold(r, side, t):
    r.hold(_start_pose(side), t)
    r.update(t, hand=_hand([0.55, 0.0, 0.1], Rotation.from_euler("z", 2.5).as_matrix()))


SCENARIOS = {
    "engage": ("coarse_to_fine", _scenario_engage),
    "fine-to-natural": ("coarse_to_fine", _scenario_fine_release),
    "natural-to-fine": ("coarse_to_fine", _scenario_fine_press),
    "natural-hand-jump": ("natural", _scenario_hand_jump),
    "clutch-hand-jump": ("relative", _scenario_hand_jump),
    "reengage-after-hold": ("coarse_to_fine", _scenario_reengage_after_hold),
}


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize("name", list(SCENARIOS))
def test_transition_is_speed_bounded(name, side, cfg, derived):
    """Each named transition, provoked with a far-away hand, never steps past the bound."""
    family, scenario = SCENARIOS[name]
    if name == "engage":
        r = _make(side, cfg, derived, mode=family)
        r.reset(_start_pose(side), 0.0)
    else:
        r, hand = _engaged_tracking(side, cfg, derived, mode=family)
        if name == "fine-to-natural":
            r.update(0.0, ctrl=_ctrl(fine=True, stick=(1.0, 1.0)))
            for k in range(1, 61):
                r.update(k / 60, hand=hand, ctrl=_ctrl(fine=True, stick=(1.0, 1.0)))
        if family == "relative":
            r.update(1.0, ctrl=_ctrl(fine=True))
            assert r.mode is Mode.RELATIVE_ENGAGED
    t, dt = 2.0, 1 / 60
    r.update(t - dt)  # the clock stands one period before the transition
    T_prev = r.target
    scenario(r, side, t)
    if name == "reengage-after-hold":
        T_prev = _start_pose(side)  # hold() places the target on the measured pose
    _assert_bounded(r, T_prev, dt, cfg, name)
    moved = 0.0
    for _ in range(240):
        T_prev = r.target
        t += dt
        r.update(t)
        _assert_bounded(r, T_prev, dt, cfg, name)
        moved += np.linalg.norm(r.target.translation - T_prev.translation)
        moved += rotation_angle(T_prev.rotation, r.target.rotation)
    assert moved > 0.05, "the scenario must actually move the target"


@pytest.mark.parametrize("family", ["coarse_to_fine", "natural", "relative"])
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_random_inputs_never_exceed_speed_limits(family, seed, cfg, derived):
    """Random hand walks with jumps, random engage/trigger/stick/hold events and update
    intervals: every step of the target obeys the bound of its mode; nothing non-finite."""
    rng = np.random.default_rng(seed)
    side = SIDES[seed % 2]
    r = _make(side, cfg, derived, mode=family)
    r.reset(_start_pose(side), 0.0)
    t = 0.0
    p = NEUTRAL_P.copy()
    rot = Rotation.from_matrix(NEUTRAL_R)
    fine = False
    stick = np.zeros(2)
    modes_seen = set()
    for _ in range(1500):
        dt = rng.uniform(1 / 120, 1 / 25)
        t += dt
        T_prev = r.target
        event = rng.random()
        if event < 0.01:
            T_meas = pin.SE3(
                T_prev.rotation @ Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix(),
                T_prev.translation + rng.normal(0, 0.01, 3),
            )
            r.hold(T_meas, t)
            assert r.mode is Mode.HOLD and r.target.isApprox(T_meas, 1e-12)
            modes_seen.add(r.mode)
            continue
        if rng.random() < 0.03:  # a hand jump
            p = rng.uniform([0.1, -0.3, -0.5], [0.6, 0.3, 0.2])
            rot = Rotation.random(random_state=rng)
        else:  # a walk
            p = p + rng.normal(0, 0.01, 3)
            rot = Rotation.from_rotvec(rng.normal(0, 0.05, 3)) * rot
        p = np.clip(p, [0.0, -0.5, -0.6], [0.7, 0.5, 0.3])
        if rng.random() < 0.05:
            fine = not fine
        if rng.random() < 0.1:
            stick = rng.uniform(-1, 1, 2)
        engage = rng.random() < (0.2 if r.mode is Mode.IDLE else 0.01)
        hand = HandPose(p=p, R=rot.as_matrix())
        which = rng.integers(3)
        r.update(
            t,
            hand=hand if which != 1 else None,
            ctrl=_ctrl(fine=fine, stick=stick, engage=engage) if which != 0 else None,
        )
        modes_seen.add(r.mode)
        assert np.all(np.isfinite(r.target.homogeneous))
        _assert_bounded(r, T_prev, dt, cfg, f"{family} {r.mode}")
    expected = {
        "coarse_to_fine": {Mode.IDLE, Mode.NATURAL, Mode.FINE, Mode.RECOVERING, Mode.HOLD},
        "natural": {Mode.IDLE, Mode.NATURAL, Mode.HOLD},
        "relative": {Mode.IDLE, Mode.RELATIVE_IDLE, Mode.RELATIVE_ENGAGED, Mode.HOLD},
    }[family]
    assert expected <= modes_seen


# ----------------------------------------------------------------------------- bad input

BAD_SAMPLES = {
    "nan-position": ([np.nan, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
    "inf-position": ([0.3, np.inf, 0.0], [1.0, 0.0, 0.0, 0.0]),
    "nan-quaternion": ([0.3, 0.0, -0.2], [np.nan, 0.0, 0.0, 0.0]),
    "inf-quaternion": ([0.3, 0.0, -0.2], [1.0, np.inf, 0.0, 0.0]),
    "long-quaternion": ([0.3, 0.0, -0.2], [1.1, 0.0, 0.0, 0.0]),
    "short-quaternion": ([0.3, 0.0, -0.2], [0.5, 0.5, 0.0, 0.0]),
    "zero-quaternion": ([0.3, 0.0, -0.2], [0.0, 0.0, 0.0, 0.0]),
    "wrong-shape": ([0.3, 0.0], [1.0, 0.0, 0.0, 0.0]),
    "too-far": ([3.5, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
}


@pytest.mark.parametrize("name", list(BAD_SAMPLES))
def test_bad_hand_sample_cannot_be_built(name):
    """A HandPose validates itself, so a bad sample never exists to reach a retargeter."""
    p, q = BAD_SAMPLES[name]
    with pytest.raises(InvalidHandPose):
        HandPose.from_quat(np.array(p), np.array(q))


BAD_ROTATIONS = {
    "scaled": 1.01 * np.eye(3),
    "reflection": np.diag([1.0, 1.0, -1.0]),
    "sheared": np.array([[1.0, 1e-3, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
    "nan": np.full((3, 3), np.nan),
    "infinities_that_cancel": np.array([[np.inf, 0.0, 0.0], [0.0, -np.inf, 0.0], [0, 0, 1.0]]),
}


@pytest.mark.parametrize("name", list(BAD_ROTATIONS))
def test_bad_hand_rotation_cannot_be_built(name):
    with pytest.raises(InvalidHandPose):
        HandPose(np.array([0.3, 0.0, -0.2]), BAD_ROTATIONS[name])


@pytest.mark.parametrize("seed", range(4))
def test_hand_rotation_check_agrees_with_the_matrix_definition(seed):
    """Rotations perturbed around the tolerance: `HandPose` accepts exactly those with
    max|RᵀR − I| ≤ 1e-6 and |det R − 1| ≤ 1e-6 (numpy's reference)."""
    from scipy.spatial.transform import Rotation

    from cafe.types import ROTATION_TOL

    rng = np.random.default_rng(seed)
    accepted = 0
    for k in range(200):
        R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        R = R + rng.standard_normal((3, 3)) * 10.0 ** rng.uniform(-8, -5)
        ok = (
            np.abs(R.T @ R - np.eye(3)).max() <= ROTATION_TOL
            and abs(np.linalg.det(R) - 1.0) <= ROTATION_TOL
        )
        try:
            HandPose(np.array([0.3, 0.0, -0.2]), R)
            got = True
        except InvalidHandPose:
            got = False
        assert got == ok, (k, np.abs(R.T @ R - np.eye(3)).max(), np.linalg.det(R))
        accepted += got
    assert 0 < accepted < 200  # both sides of the tolerance were tried


def test_nearly_unit_quaternion_is_renormalised(cfg, derived):
    r, hand = _engaged_tracking("left", cfg, derived)
    q = hand.quat_wxyz() * (1.0 + 5e-4)
    r.update(0.02, hand=HandPose.from_quat(hand.p, q))
    assert r.target.isApprox(r.T_world_natural, 1e-9)
    np.testing.assert_allclose(np.linalg.det(r.target.rotation), 1.0, atol=1e-12)


def test_non_finite_stick_and_time_are_harmless(cfg, derived):
    r, hand = _engaged_tracking("left", cfg, derived)
    r.update(0.0, ctrl=_ctrl(fine=True))
    T0 = r.target
    r.update(0.1, hand=hand, ctrl=_ctrl(fine=True, stick=(np.nan, np.inf)))
    r.update(float("nan"), hand=hand, ctrl=_ctrl(fine=True, stick=(1.0, 1.0)))
    r.update(0.05, hand=hand, ctrl=_ctrl(fine=True, stick=(1.0, 1.0)))  # back in time
    assert r.target.isApprox(T0, 1e-12)


def test_reset_rejects_non_finite_pose(cfg, derived):
    r = ArmRetargeter("left", cfg, derived)
    bad = pin.SE3(np.eye(3), np.array([np.nan, 0, 0]))
    with pytest.raises(ValueError):
        r.reset(bad, 0.0)
    r.reset(_start_pose("left"), 0.0)
    r.hold(bad, 0.1)  # a bad measurement keeps the current target
    assert r.target.isApprox(_start_pose("left"), 1e-12)


# ----------------------------------------------------------------------------- workspace


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize(
    ("p_sh", "axis", "bound"),
    [
        pytest.param([1.5, 0.0, -0.2], 0, "max", id="too-far-forward"),
        pytest.param([-0.6, 0.0, -0.2], 0, "min", id="behind"),
        pytest.param([0.3, 0.0, -1.2], 2, "min", id="below-table"),
        pytest.param([0.3, 0.0, 0.9], 2, "max", id="above"),
    ],
)
def test_workspace_clipping(side, p_sh, axis, bound, cfg, derived):
    box = cfg.robot.arms[side].workspace
    lo, hi = np.array(box.min), np.array(box.max)
    r, _ = _engaged_tracking(side, cfg, derived)
    far = _hand(p_sh, NEUTRAL_R)
    t = 0.0
    for _ in range(600):
        t += 1 / 60
        r.update(t, hand=far)
        p = r.target.translation
        assert np.all(p >= lo - 1e-12) and np.all(p <= hi + 1e-12)
    # Unclipped, the natural target would be outside the box on this axis.
    p_nat = r.T_world_natural.translation
    assert (p_nat[axis] > hi[axis]) if bound == "max" else (p_nat[axis] < lo[axis])
    expected = hi[axis] if bound == "max" else lo[axis]
    assert r.target.translation[axis] == pytest.approx(expected, abs=1e-9)
    # Orientation still tracks.
    assert rotation_angle(r.target.rotation, r.T_world_natural.rotation) < 1e-9


# ----------------------------------------------------------------------------- gripper


@pytest.mark.parametrize("family", ["coarse_to_fine", "natural", "relative"])
def test_gripper_follows_grip_only_while_engaged(family, cfg, derived):
    r, hand = _engaged_tracking("right", cfg, derived, mode=family)
    r.update(0.1, ctrl=_ctrl(grip=True))
    assert r.gripper_closed
    r.update(0.2, ctrl=_ctrl(grip=False))
    assert not r.gripper_closed
    r.update(0.3, ctrl=_ctrl(grip=True))
    r.update(0.4, ctrl=_ctrl(engage=True, grip=True))  # disengage, still closed
    assert r.mode is Mode.IDLE
    r.update(0.5, ctrl=_ctrl(grip=False))
    assert r.gripper_closed  # idle keeps the last command (never drops an object)
    r.hold(r.target, 0.6)
    r.update(0.7, ctrl=_ctrl(grip=False))
    assert r.gripper_closed


def test_mode_values_are_wire_strings():
    assert {m.value for m in Mode} == {
        "idle",
        "natural",
        "fine",
        "recovering",
        "relative_engaged",
        "relative_idle",
        "hold",
    }
