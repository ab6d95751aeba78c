"""The MuJoCo backend behind the HAL, driven in lock-step (no wall clock)."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from cafe import ARMS
from cafe.robot.hal import RobotCommand, RobotHAL
from cafe.robot.mujoco_backend import BackendError, MujocoRobot
from cafe.robot.panda import load_arm_model

DT = 0.002  # 500 Hz control tick


@pytest.fixture
def robot(cfg):
    r = MujocoRobot(cfg)
    r.start()
    yield r
    r.stop()


@pytest.fixture(scope="module")
def arm_models(cfg):
    return {s: (m := load_arm_model(cfg.robot.arms[s].base.se3()), m.createData()) for s in ARMS}


def _gravity_command(robot, arm_models, cmd):
    state = robot.read_state()
    for s in ARMS:
        pm, pd = arm_models[s]
        cmd.arms[s].tau[:] = pin.computeGeneralizedGravity(pm, pd, state.arms[s].q)
    return cmd


def test_is_a_hal_and_starts_at_home(cfg, robot):
    assert isinstance(robot, RobotHAL)
    st = robot.read_state()
    assert st.t == 0.0
    for s in ARMS:
        assert np.allclose(st.arms[s].q, cfg.robot.arms[s].home_q)
        assert np.all(st.arms[s].qd == 0)
        assert st.arms[s].gripper_width == pytest.approx(cfg.control.gripper_open_width)
    assert np.allclose(st.neck_q, np.deg2rad(cfg.robot.neck.home_pan_tilt_deg))
    assert robot.read_state() is st  # updated in place


def test_gravity_compensation_holds_both_arms_for_5s(cfg, robot, arm_models):
    cmd = RobotCommand()
    q0 = {s: np.array(cfg.robot.arms[s].home_q) for s in ARMS}
    worst = {s: 0.0 for s in ARMS}
    for _ in range(round(5.0 / DT)):
        _gravity_command(robot, arm_models, cmd)
        robot.write_command(cmd)
        robot.advance(DT)
        st = robot.read_state()
        for s in ARMS:
            worst[s] = max(worst[s], float(np.abs(st.arms[s].q - q0[s]).max()))
    assert st.t == pytest.approx(5.0)
    for s in ARMS:
        assert worst[s] < 1e-3, f"{s} arm drifted {worst[s]:.3g} rad"


def test_gravity_compensation_with_mujoco_bias(cfg, robot):
    """The same through MuJoCo's own qfrc_bias (qd = 0), away from home."""
    q = {
        s: np.array(cfg.robot.arms[s].home_q) + [0.2, -0.2, 0.1, 0.3, 0.2, -0.3, 0.5] for s in ARMS
    }
    for s in ARMS:
        robot.set_arm_state(s, q[s])
    m, d = robot.model, robot.data
    probe = mujoco.MjData(m)
    cmd = RobotCommand()
    for _ in range(round(2.0 / DT)):
        probe.qpos[:] = d.qpos
        probe.qvel[:] = 0.0
        mujoco.mj_forward(m, probe)
        for s in ARMS:
            cmd.arms[s].tau[:] = probe.qfrc_bias[robot.ids.arms[s].dof]
        robot.write_command(cmd)
        robot.advance(DT)
    st = robot.read_state()
    for s in ARMS:
        assert np.abs(st.arms[s].q - q[s]).max() < 1e-3


def test_zero_torque_falls(robot):
    """Sanity check of the above: without gravity compensation the arms do move."""
    q0 = robot.read_state().arms["left"].q.copy()
    cmd = RobotCommand()
    for _ in range(100):
        robot.write_command(cmd)
        robot.advance(DT)
    assert np.abs(robot.read_state().arms["left"].q - q0).max() > 1e-2


def test_gripper_closes_and_opens(cfg, robot, arm_models):
    cmd = RobotCommand()
    open_w = cfg.control.gripper_open_width

    def run(seconds):
        for _ in range(round(seconds / DT)):
            _gravity_command(robot, arm_models, cmd)
            robot.write_command(cmd)
            robot.advance(DT)

    for s in ARMS:
        cmd.arms[s].gripper_closed = True
    run(0.2)
    mid = robot.read_state().arms["left"].gripper_width
    assert 0.005 < mid < open_w - 0.005  # speed-limited, not instantaneous
    run(0.8)
    for s in ARMS:
        assert robot.read_state().arms[s].gripper_width < 1e-3
    for s in ARMS:
        cmd.arms[s].gripper_closed = False
    run(1.0)
    for s in ARMS:
        assert robot.read_state().arms[s].gripper_width == pytest.approx(open_w, abs=1e-3)


def test_torques_clipped_and_reported(cfg, robot):
    tau_max = np.asarray(cfg.robot.limits.tau_max)
    cmd = RobotCommand()
    cmd.arms["left"].tau[:] = 1000.0
    cmd.arms["right"].tau[:] = -1000.0
    applied = robot.write_command(cmd)
    assert np.allclose(applied["left"], tau_max)
    assert np.allclose(applied["right"], -tau_max)
    robot.advance(DT)
    st = robot.read_state()
    assert np.allclose(st.arms["left"].tau, tau_max)
    assert np.allclose(st.arms["right"].tau, -tau_max)


def test_non_finite_torques_rejected(robot):
    cmd = RobotCommand()
    cmd.arms["left"].tau[3] = np.nan
    applied = robot.write_command(cmd)
    assert np.all(np.isfinite(applied["left"]))
    assert robot.rejected_commands == {"left": 1, "right": 0}


def test_advance_steps_and_time(robot):
    assert robot.steps_per(DT) == 2
    robot.write_command(RobotCommand())
    for _ in range(10):
        robot.advance(DT)
    assert robot.read_state().t == pytest.approx(0.02)
    robot.advance(0.0)
    assert robot.read_state().t == pytest.approx(0.02)


def test_neck_command(robot):
    cmd = RobotCommand(neck_q=np.deg2rad([20.0, 30.0]))
    for _ in range(500):
        robot.write_command(cmd)
        robot.advance(DT)
    assert np.allclose(robot.read_state().neck_q, np.deg2rad([20.0, 30.0]), atol=1e-3)


def test_lifecycle(cfg):
    r = MujocoRobot(cfg)
    with pytest.raises(BackendError):
        r.write_command(RobotCommand())
    with pytest.raises(BackendError):
        r.advance(DT)
    r.start()
    r.advance(DT)
    r.stop()
    r.stop()  # idempotent
    t = r.read_state().t
    r.write_command(RobotCommand())  # ignored after stop
    r.advance(DT)
    assert r.read_state().t == t
    r.start()  # restart resets to home
    assert r.read_state().t == 0.0


def test_deterministic_lock_step(cfg, arm_models):
    def run():
        r = MujocoRobot(cfg)
        r.start()
        cmd = RobotCommand()
        for k in range(200):
            _gravity_command(r, arm_models, cmd)
            cmd.arms["left"].tau[0] += 2.0 * np.sin(0.05 * k)
            r.write_command(cmd)
            r.advance(DT)
        return r.read_state().copy()

    a, b = run(), run()
    for s in ARMS:
        assert np.array_equal(a.arms[s].q, b.arms[s].q)


def test_hot_path_does_not_allocate_arrays(robot):
    import tracemalloc

    cmd = RobotCommand()
    for _ in range(10):  # warm up
        robot.read_state()
        robot.write_command(cmd)
        robot.advance(DT)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(500):
        robot.read_state()
        robot.write_command(cmd)
        robot.advance(DT)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 20_000, f"hot path grew memory by {grown} bytes over 500 ticks"


def test_gripper_grasps_and_lifts_an_object(cfg, robot):
    """Joint PD + gravity to above box_red, down, close, lift: the box comes along."""
    side = "left"
    pm = load_arm_model(cfg.robot.arms[side].base.se3())
    pd = pm.createData()
    fid = pm.getFrameId("panda_hand_tcp")
    box = robot.ids.objects["box_red"]
    p_box = robot.data.xpos[box].copy()

    def ik(q, p):
        pin.framesForwardKinematics(pm, pd, q)
        R = pd.oMf[fid].rotation.copy()
        for _ in range(100):
            pin.framesForwardKinematics(pm, pd, q)
            err = pin.log6(pd.oMf[fid].actInv(pin.SE3(R, p))).vector
            J = pin.computeFrameJacobian(pm, pd, q, fid, pin.LOCAL)
            q = q + J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), err)
        return q

    q_home = np.array(cfg.robot.arms[side].home_q)
    q_above = ik(q_home, p_box + [0.0, 0.0, 0.12])
    q_grasp = ik(q_above, p_box)
    models = {s: load_arm_model(cfg.robot.arms[s].base.se3()) for s in ARMS}
    datas = {s: models[s].createData() for s in ARMS}
    q_target = {s: np.array(cfg.robot.arms[s].home_q) for s in ARMS}
    cmd = RobotCommand()

    def move(q0, q1, seconds):
        n = round(seconds / DT)
        for k in range(1, n + 1):
            q_target[side] = q0 + (q1 - q0) * min(1.0, 1.5 * k / n)
            st = robot.read_state()
            for s in ARMS:
                a = st.arms[s]
                g = pin.computeGeneralizedGravity(models[s], datas[s], a.q)
                cmd.arms[s].tau[:] = g + 200.0 * (q_target[s] - a.q) - 20.0 * a.qd
            robot.write_command(cmd)
            robot.advance(DT)

    move(q_home, q_above, 1.5)
    move(q_above, q_grasp, 1.5)
    cmd.arms[side].gripper_closed = True
    move(q_grasp, q_grasp, 1.0)
    width = robot.read_state().arms[side].gripper_width
    assert 0.03 < width < 0.045  # stopped by the 4 cm box
    move(q_grasp, q_above, 1.5)
    assert robot.data.xpos[box][2] > p_box[2] + 0.08


def test_viewer_headless(robot, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert robot.open_viewer() is False
    robot.sync_viewer()  # no-op
