"""The teleoperation core alone — no sockets, no asyncio, no wall clock — driven by a
scripted operator against the MuJoCo backend in lock-step (`cafe.teleop.lockstep`).

The script: start (idle) → engage (converge at the engage speed, then natural) → fine
(stick twists the right gripper) → release (recovering, then natural) → wrist view on →
silence (watchdog hold at the measured pose) → resume with the hand elsewhere (converges
again, no jump) → a 0.5 s process stall. After every tick the snapshot is checked: modes,
the target's step (never above the speed limit times one control period, whatever the gap
between samples), targets against the predicted natural pose, and the anchors.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cafe import ARMS
from cafe.retarget.mapping import natural_target
from cafe.retarget.modes import Mode
from cafe.teleop.core import run_tick
from cafe.teleop.lockstep import LockStep, control_cfg
from cafe.types import ControllerSide, HandPose

REST = {
    "left": (np.array([0.33, -0.08, -0.24]), np.eye(3)),
    "right": (np.array([0.33, 0.08, -0.24]), np.eye(3)),
}
POSE_EVERY = 8
"""A pose sample every 8 ticks (62.5 Hz at 500 Hz), like an MVN stream."""
CTRL_EVERY = 10
"""A controller sample every 10 ticks (50 Hz)."""
EPS = 1e-9


def angle(R_a, R_b) -> float:
    return float(np.linalg.norm(pin.log3(R_a.T @ R_b)))


class ScriptedOperator:
    """Feeds `core.on_hands` / `core.on_controller` at fixed tick intervals and checks every
    tick's snapshot against the speed limits."""

    def __init__(self, sim: LockStep) -> None:
        self.sim = sim
        self.core = sim.core
        self.rc = sim.cfg.retarget
        self.period = sim.dt
        self.k = 0
        self.offset = 0.0
        """Added to the simulation time to give the core's clock (a stall advances it)."""
        self.snap = self.core.snapshot()
        self.hands = REST
        self.ctrl = {s: ControllerSide() for s in ARMS}

    def predicted(self, side: str) -> pin.SE3:
        """Natural-mode target of the current hand (Eq. 2-3), clipped to the workspace."""
        core, (p, R) = self.core, self.hands[side]
        fr = core.derived.arms[side]
        T = fr.T_world_ab * natural_target(
            p, R, core.derived.s, fr.T_ab_w, self.rc.R_hand_ee.rotation()
        )
        box = self.sim.cfg.robot.arms[side].workspace
        return pin.SE3(T.rotation, np.clip(T.translation, box.min, box.max))

    def send_controller(self, **per_side: ControllerSide) -> None:
        self.core.on_controller(per_side, self.sim.now + self.offset)

    def tick(self, poses: bool = True, force_pose: bool = False):
        core, sim = self.core, self.sim
        t = sim.now + self.offset
        if force_pose or (poses and self.k % POSE_EVERY == 0):
            core.on_hands({s: HandPose(p, R) for s, (p, R) in self.hands.items()}, t)
        if self.k % CTRL_EVERY == 0:
            core.on_controller(self.ctrl, t)
        before = self.snap
        run_tick(core, sim.robot, t)
        self.k += 1
        snap = self.snap = core.snapshot()
        for side in ARMS:
            a, b = snap.arms[side], before.arms[side]
            if a.mode is Mode.HOLD and b.mode is not Mode.HOLD:
                # The one allowed discontinuity: the target is put on the measured pose.
                assert a.T_world_target.isApprox(a.T_world_ee, 1e-12), side
                continue
            step = np.linalg.norm(a.T_world_target.translation - b.T_world_target.translation)
            turn = angle(a.T_world_target.rotation, b.T_world_target.rotation)
            slow = a.converging or b.converging
            v = self.rc.engage_linear_speed if slow else self.rc.max_linear_speed
            w = self.rc.engage_angular_speed if slow else self.rc.max_angular_speed
            assert step <= v * self.period + EPS, (side, self.k, step)
            assert turn <= w * self.period + EPS, (side, self.k, turn)
        return snap

    def run(self, seconds: float, **kw):
        for _ in range(round(seconds / self.period)):
            self.tick(**kw)
        return self.snap

    def run_until(self, pred, seconds: float, what: str, **kw):
        for _ in range(round(seconds / self.period)):
            if pred(self.tick(**kw)):
                return self.snap
        raise AssertionError(f"not {what} within {seconds} s of simulated time")


def modes(snap) -> dict[str, str]:
    return {s: snap.arms[s].mode.value for s in ARMS}


def test_scripted_operator_through_every_mode(robot, cfg):
    sim = LockStep(robot, None, control_cfg(cfg), direct=False)
    op = ScriptedOperator(sim)
    core = sim.core
    rc = sim.cfg.retarget

    # ---- start: idle, targets on the measured poses, views hidden.
    snap = core.snapshot()
    assert modes(snap) == {"left": "idle", "right": "idle"}
    for s in ARMS:
        assert snap.arms[s].T_world_target.isApprox(snap.arms[s].T_world_ee, 1e-12)
        assert snap.arms[s].input_age == np.inf
    anchors = core.anchors_message(0)
    assert [anchors["wrist"][s]["reason"] for s in ARMS] == ["hidden", "hidden"]
    snap = op.run(0.1)  # hands stream in, but nobody engaged: nothing moves
    assert modes(snap) == {"left": "idle", "right": "idle"}
    for s in ARMS:
        assert (
            np.linalg.norm(snap.arms[s].T_world_target.translation - sim.home[s].translation)
            < 1e-12
        )

    # ---- engage: converge at the engage speed, then track the natural pose.
    op.send_controller(**{s: ControllerSide(engage_edge=True) for s in ARMS})
    snap = op.tick()
    assert modes(snap) == {"left": "natural", "right": "natural"}
    assert all(snap.arms[s].converging and snap.arms[s].engaged for s in ARMS)
    snap = op.run_until(lambda m: not any(m.arms[s].converging for s in ARMS), 3.0, "converged")
    snap = op.run(1.0)
    for s in ARMS:
        a = snap.arms[s]
        assert a.mode is Mode.NATURAL
        assert a.T_world_target.isApprox(op.predicted(s), 1e-9)
        assert a.tracking_error < 0.02  # the measured gripper follows (real MuJoCo, OSQP)
        assert a.input_age < (POSE_EVERY + 1) * op.period
    natural_R = snap.arms["right"].T_world_target.rotation.copy()
    natural_p = snap.arms["right"].T_world_target.translation.copy()

    # ---- fine: the right trigger held, stick right: the gripper turns about its own z.
    op.ctrl = {
        "left": ControllerSide(),
        "right": ControllerSide(fine_held=True, stick=np.array([1.0, 0.0])),
    }
    snap = op.run(0.6)
    assert modes(snap) == {"left": "natural", "right": "fine"}
    R_rel = natural_R.T @ snap.arms["right"].T_world_target.rotation
    assert np.linalg.norm(pin.log3(R_rel)) > 0.3
    np.testing.assert_allclose(R_rel[:, 2], [0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(snap.arms["right"].T_world_target.translation, natural_p, atol=1e-9)

    # ---- release: recovering, then natural alignment again.
    op.ctrl = {s: ControllerSide() for s in ARMS}
    snap = op.run_until(lambda m: m.arms["right"].mode is Mode.RECOVERING, 0.1, "recovering")
    snap = op.run_until(lambda m: m.arms["right"].mode is Mode.NATURAL, 3.0, "natural")
    snap = op.run(0.2)
    assert angle(snap.arms["right"].T_world_target.rotation, natural_R) < 1e-6

    # ---- wrist view: the right one toggled on, published in the anchors.
    op.send_controller(right=ControllerSide(view_edge=True))
    snap = op.tick()
    assert snap.arms["right"].view_shown and not snap.arms["left"].view_shown
    anchors = core.anchors_message(1)
    assert anchors["wrist"]["right"]["visible"] is True
    assert anchors["wrist"]["left"]["reason"] == "hidden"

    # ---- silence: after input_timeout, both arms hold at their measured poses.
    timeout = sim.cfg.service.input_timeout
    t_last = max(snap.now - snap.arms[s].input_age for s in ARMS)
    snap = op.run_until(
        lambda m: modes(m) == {"left": "hold", "right": "hold"}, 2 * timeout, "hold", poses=False
    )
    assert snap.now - t_last > timeout
    assert snap.now - t_last <= timeout + 2 * op.period
    assert snap.watchdog_holds == 2
    held = {s: snap.arms[s].T_world_target for s in ARMS}
    snap = op.run(0.2, poses=False)  # held: the target does not move
    for s in ARMS:
        assert snap.arms[s].T_world_target.isApprox(held[s], 1e-12)
        assert snap.arms[s].engaged

    # ---- resume with the hands 7 cm higher: engage speed, no jump, then natural again.
    op.hands = {s: (p + np.array([0.0, 0.0, 0.07]), R) for s, (p, R) in REST.items()}
    snap = op.tick()
    assert modes(snap) == {"left": "natural", "right": "natural"}
    assert all(snap.arms[s].converging for s in ARMS)
    snap = op.run_until(
        lambda m: not any(m.arms[s].converging for s in ARMS), 3.0, "converged again"
    )
    snap = op.run(0.2)  # the last millimetres (within converge_tolerance) at full speed
    for s in ARMS:
        assert snap.arms[s].T_world_target.isApprox(op.predicted(s), 1e-9)

    # ---- a 50 ms stall (below the input timeout) and a pose 7 cm away right after it:
    # one tick integrates one period, so the target takes one bounded step (checked in
    # `tick`), never v_max x 50 ms.
    op.hands = REST
    op.offset += 0.05
    before = {s: snap.arms[s].T_world_target.translation.copy() for s in ARMS}
    snap = op.tick(force_pose=True)
    for s in ARMS:
        step = np.linalg.norm(snap.arms[s].T_world_target.translation - before[s])
        assert 0 < step <= rc.max_linear_speed * op.period + EPS

    # ---- a 0.5 s stall (the process was stopped): the first tick after it finds stale
    # input and holds first; the next pose resumes at the engage speed.
    op.offset += 0.5
    snap = op.tick(poses=False)
    assert modes(snap) == {"left": "hold", "right": "hold"}
    snap = op.run(0.02)
    assert modes(snap) == {"left": "natural", "right": "natural"}
    assert all(snap.arms[s].converging for s in ARMS)
    assert core.qp_fallbacks() == 0


def test_core_keeps_the_arms_apart_and_says_so(robot, cfg):
    """Through the core's own tick (the service's), a right-arm target across the body is
    met by the bimanual controller's collision rows: the arms never come closer than the
    configured margin, and the snapshot and `state` fields report the arm held back."""
    sim = LockStep(robot, cfg=control_cfg(cfg))
    home = sim.home["right"]
    sim.target["right"] = pin.SE3(
        pin.exp3(np.array([1.0, 0.5, 0.0])) @ home.rotation, np.array([0.3, 1.2, 1.0])
    )
    margin = cfg.control.collision.margin
    held = 0
    closest = np.inf
    for _ in range(750):  # 1.5 s
        sim.tick()
        closest = min(closest, sim.core.control.min_distance())
        snap = sim.core.snapshot()
        held += snap.arms["right"].held_back
        assert snap.arms["right"].held_back == sim.core.controllers["right"].held_back
    assert held > 0, "the across-the-body target never engaged the collision rows"
    # Soft rows solved to OSQP's tolerance: a few mm inside the margin at most.
    assert closest > margin - 0.005, f"arms came within {closest * 1e3:.1f} mm"


def test_the_tick_s_tcp_poses_are_forward_kinematics_of_the_measured_state(robot, cfg):
    """The core takes the measured TCP poses from the controllers' observation (one
    pinocchio pass per arm per tick): they equal plain forward kinematics of the state it
    was given, for both arms and moving arms, to 1e-12."""
    sim = LockStep(robot, cfg=control_cfg(cfg))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        sim.target[side] = pin.SE3(
            sim.home[side].rotation, sim.home[side].translation + [0.1, 0.1 * sign, 0.05]
        )
    for _ in range(100):
        state = robot.read_state()
        run_tick(sim.core, robot, sim.core.ticks * sim.core.period, sim.target)
        for side in ARMS:
            fk = sim.core.kin.tcp_pose(side, state.arms[side].q)
            T = sim.core.kin.T_world_ee[side]
            np.testing.assert_allclose(T.translation, fk.translation, atol=1e-12)
            np.testing.assert_allclose(T.rotation, fk.rotation, atol=1e-12)
    assert np.linalg.norm(robot.read_state().arms["left"].qd) > 1e-3  # it moved
