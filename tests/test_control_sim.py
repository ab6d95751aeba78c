"""Closed-loop behaviour of the MPC impedance controller on the MuJoCo robot, lock-step.

Both arms are controlled every 2 ms (the arm not under test holds its home pose); physics
runs 2 x 1 ms per tick. Nothing here reads the wall clock: OSQP's time limit is raised so
that a slow or loaded machine cannot change the result (except in the test that forces the
fallback on purpose).
"""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from cafe import ARMS
from cafe.control import ArmController, ControlStatus
from cafe.robot.hal import RobotCommand
from cafe.robot.mujoco_backend import MujocoRobot
from cafe.robot.panda import load_arm_model


def control_cfg(cfg, **control):
    return cfg.model_copy(
        update={"control": cfg.control.model_copy(update={"time_limit": 0.1, **control})}
    )


@pytest.fixture(scope="module")
def models(cfg):
    return {s: load_arm_model(cfg.robot.arms[s].base.se3()) for s in ARMS}


@pytest.fixture(scope="module")
def robot(cfg):
    r = MujocoRobot(cfg)
    yield r
    r.stop()


class LockStep:
    """The simulated robot plus one `ArmController` per arm, advanced tick by tick."""

    def __init__(self, robot: MujocoRobot, models, cfg):
        self.robot = robot
        self.cfg = cfg
        self.dt = 1.0 / cfg.control.rate_hz
        robot.start()  # home pose, t = 0
        self.ctl = {s: ArmController(models[s], cfg, s) for s in ARMS}
        state = robot.read_state()
        self.home = {}
        for s in ARMS:
            self.ctl[s].reset(state.arms[s].q)
            self.home[s] = self.tcp(s)
        self.target = dict(self.home)
        self.cmd = RobotCommand()
        self.prev_applied = {s: None for s in ARMS}

    def tcp(self, side: str) -> pin.SE3:
        """Measured TCP pose in the world frame, from MuJoCo's own site."""
        d, site = self.robot.data, self.robot.ids.arms[side].tcp_site
        return pin.SE3(d.site_xmat[site].reshape(3, 3).copy(), d.site_xpos[site].copy())

    def tick(self):
        state = self.robot.read_state()
        statuses = {}
        for s in ARMS:
            arm = state.arms[s]
            statuses[s] = self.ctl[s].compute(arm.q, arm.qd, self.target[s], self.cmd.arms[s].tau)
        applied = self.robot.write_command(self.cmd)
        self.robot.advance(self.dt)
        return state, applied, statuses

    def run(self, seconds: float, each=None):
        for _ in range(round(seconds / self.dt)):
            state, applied, statuses = self.tick()
            if each is not None:
                each(state, applied, statuses)


def angle_deg(R_a, R_b) -> float:
    return float(np.degrees(np.linalg.norm(pin.log3(R_a @ R_b.T))))


# ---------------------------------------------------------------------- step responses
@pytest.mark.parametrize(
    ("side", "step"),
    [
        pytest.param("left", [0.10, 0.0, 0.0], id="left+x"),
        pytest.param("right", [0.0, -0.10, 0.0], id="right-y"),
        pytest.param("left", [0.0, 0.0, -0.10], id="left-z"),
    ],
)
def test_translation_step_settles_without_overshoot(robot, models, cfg, side, step):
    sim = LockStep(robot, models, control_cfg(cfg))
    step = np.asarray(step)
    home = sim.home[side]
    target = pin.SE3(home.rotation, home.translation + step)
    sim.target[side] = target
    u = step / np.linalg.norm(step)
    progress, errors, times = [], [], []

    def record(state, applied, statuses):
        p = sim.tcp(side).translation
        progress.append(float((p - home.translation) @ u))
        errors.append(float(np.linalg.norm(p - target.translation)))
        times.append(state.t)

    sim.run(2.0, record)
    times, errors = np.asarray(times), np.asarray(errors)
    overshoot = (max(progress) - 0.10) / 0.10
    assert overshoot < 0.20, f"overshoot {overshoot:.1%}"
    settled = errors[times >= 1.5]
    assert settled.max() <= 0.005, f"error after 1.5 s up to {settled.max() * 1e3:.1f} mm"
    assert sim.ctl[side].fallbacks == 0


@pytest.mark.parametrize(
    ("side", "axis"),
    [
        pytest.param("left", [1.0, 0.0, 0.0], id="left-about-x"),
        pytest.param("right", [0.0, 0.0, 1.0], id="right-about-z"),
    ],
)
def test_orientation_step_settles_within_2_degrees(robot, models, cfg, side, axis):
    sim = LockStep(robot, models, control_cfg(cfg))
    home = sim.home[side]
    R = pin.exp3(np.radians(30.0) * np.asarray(axis))
    target = pin.SE3(R @ home.rotation, home.translation)
    sim.target[side] = target
    angles, times, pos_dev = [], [], []

    def record(state, applied, statuses):
        T = sim.tcp(side)
        angles.append(angle_deg(T.rotation, target.rotation))
        pos_dev.append(float(np.linalg.norm(T.translation - target.translation)))
        times.append(state.t)

    sim.run(2.0, record)
    times, angles = np.asarray(times), np.asarray(angles)
    assert angles[0] == pytest.approx(30.0, abs=0.5)
    assert angles[times >= 1.5].max() <= 2.0
    assert max(pos_dev) < 0.02  # the TCP stays put (decoupled impedance inertia)
    assert sim.ctl[side].fallbacks == 0


# ------------------------------------------------------------------------- limits
@pytest.mark.parametrize(
    ("side", "p"),
    [
        pytest.param("left", [-0.6, 0.3, 2.5], id="left-behind-above"),
        pytest.param("right", [0.3, 1.2, 1.0], id="right-across-the-body"),
    ],
)
def test_unreachable_target_respects_every_limit_every_tick(robot, models, cfg, side, p):
    """A target far outside the reach with a large orientation error: the arm stretches
    into a joint-limit region; the controller must keep the joint, torque and torque-rate
    limits of both arms on every tick and never produce NaN."""
    c = control_cfg(cfg)
    tau_max = np.asarray(c.robot.limits.tau_max)
    step_max = c.robot.limits.tau_rate_max / c.control.rate_hz
    m = robot.model
    sim = LockStep(robot, models, c)
    limits = {}
    for s in ARMS:
        jnt = robot.ids.arms[s].joints
        limits[s] = (m.jnt_range[jnt, 0], m.jnt_range[jnt, 1])  # MuJoCo's own limits
    home = sim.home[side]
    rot = pin.exp3(np.array([1.0, 0.5, 0.0]))
    sim.target[side] = pin.SE3(rot @ home.rotation, np.array(p))
    prev = {s: None for s in ARMS}
    margins = []

    def check(state, applied, statuses):
        for s in ARMS:
            q, qd, tau = state.arms[s].q, state.arms[s].qd, applied[s]
            lo, hi = limits[s]
            assert np.isfinite(q).all() and np.isfinite(qd).all() and np.isfinite(tau).all()
            assert np.all(q >= lo) and np.all(q <= hi), f"{s} joint limit crossed: {q}"
            assert np.all(np.abs(tau) <= tau_max + 1e-9)
            if prev[s] is not None:
                assert np.all(np.abs(tau - prev[s]) <= step_max + 1e-9)
            prev[s] = tau.copy()
        q = state.arms[side].q
        lo, hi = limits[side]
        margins.append(float(np.min(np.minimum(q - lo, hi - q))))

    sim.run(3.0, check)
    assert len(margins) == 1500
    # The target really was out of reach and pulled the arm into a limit region.
    assert np.linalg.norm(sim.tcp(side).translation - p) > 0.3
    assert min(margins) < 0.2


# ------------------------------------------------------------------------- contact
def gripper_table_force(robot: MujocoRobot, side: str) -> np.ndarray:
    """Total contact force of the table on the gripper (hand + fingers), world frame [N]."""
    m, d = robot.model, robot.data
    table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "table")
    a = robot.ids.arms[side]
    grip = {a.hand_body, *a.finger_bodies.tolist()}
    f6 = np.zeros(6)
    total = np.zeros(3)
    for i in range(d.ncon):
        con = d.contact[i]
        b1, b2 = m.geom_bodyid[con.geom1], m.geom_bodyid[con.geom2]
        if {b1, b2} & grip and table in (b1, b2):
            mujoco.mj_contactForce(m, d, i, f6)
            f_world = con.frame.reshape(3, 3).T @ f6[:3]  # force on geom2, world frame
            total += f_world if b2 in grip else -f_world
    return total


def test_pushing_into_the_table_gives_a_bounded_force(robot, models, cfg):
    c = control_cfg(cfg)
    table = c.robot.sim.table
    top = table.center[2] + table.size[2] / 2
    side = "left"
    sim = LockStep(robot, models, c)
    home = sim.home[side]
    p = np.array([home.translation[0], home.translation[1], top - 0.10])
    sim.target[side] = pin.SE3(home.rotation, p)
    forces = []
    sim.run(2.5, lambda *_: forces.append(gripper_table_force(robot, side)))
    F = np.asarray(forces)
    steady = F[-250:]  # the last 0.5 s
    f_max = c.control.contact_force_max
    norms = np.linalg.norm(steady, axis=1)
    assert norms.mean() > 0.5 * f_max, "no steady contact with the table"
    assert norms.max() <= 1.1 * f_max, f"steady contact force up to {norms.max():.1f} N"
    assert np.all(steady[:, 2] > 0)  # the table pushes up on the gripper
    assert sim.tcp(side).translation[2] > top  # resting on it, not through it


# ------------------------------------------------------------------------- fallbacks
@pytest.mark.parametrize(
    ("override", "expected"),
    [
        pytest.param({"time_limit": 1e-9}, ControlStatus.FALLBACK_TIME, id="time-limit"),
        pytest.param(
            {"max_iter": 10, "eps_abs": 1e-12, "eps_rel": 1e-12},
            ControlStatus.FALLBACK_STATUS,
            id="max-iter",
        ),
    ],
)
def test_forced_solver_failures_use_the_fallback_and_stay_stable(
    robot, models, cfg, override, expected
):
    c = control_cfg(cfg)
    c = c.model_copy(update={"control": c.control.model_copy(update=override)})
    sim = LockStep(robot, models, c)
    side = "left"
    home = sim.home[side]
    target = pin.SE3(home.rotation, home.translation + np.array([0.05, -0.05, 0.03]))
    sim.target[side] = target
    tau_max = np.asarray(c.robot.limits.tau_max)
    seen = []

    def check(state, applied, statuses):
        seen.append(statuses[side])
        for s in ARMS:
            assert np.isfinite(applied[s]).all() and np.all(np.abs(applied[s]) <= tau_max)

    sim.run(2.0, check)
    ctl = sim.ctl[side]
    n = len(seen)
    # Out of time at iteration 0, OSQP reports "solved inaccurate" instead of "time limit"
    # when the warm start already meets its loose tolerances: either way it is a fallback.
    assert ctl.counts[ControlStatus.SOLVED] <= 0.1 * n, ctl.stats()
    assert ctl.counts[expected] >= 0.5 * n, ctl.stats()
    assert ctl.fallbacks == n - ctl.counts[ControlStatus.SOLVED]
    assert ctl.stats()["fallbacks"] == ctl.fallbacks
    # Stable: the fallback law still brings the gripper to the target and keeps it still.
    T = sim.tcp(side)
    assert np.linalg.norm(T.translation - target.translation) < 0.01
    assert angle_deg(T.rotation, target.rotation) < 3.0
    qd = robot.read_state().arms[side].qd
    assert np.abs(qd).max() < 0.05
