"""The MuJoCo model agrees with pinocchio (kinematics, gravity, mass matrix) and is
assembled as documented (names, collision filtering, cameras on the neck geometry)."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from cafe import ARMS
from cafe.robot.mujoco_model import (
    EYE_CAMERAS,
    NECK_JOINTS,
    OBJECTS,
    WRIST_CAMERAS,
    arm_name,
    build_model,
    camera_pose_optical,
    model_ids,
    site_pose,
)
from cafe.robot.neck import T_world_eye
from cafe.robot.panda import ARM_JOINTS, FINGER_OPEN_Q, load_arm_model, tcp_pose

N_CONFIGS = 20


@pytest.fixture(scope="module")
def mj(cfg):
    model = build_model(cfg)
    return model, mujoco.MjData(model), model_ids(model)


def _rot_err(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.linalg.norm(pin.log3(R_a.T @ R_b)))


@pytest.mark.parametrize("side", ARMS)
@pytest.mark.parametrize("finger_q", [0.0, FINGER_OPEN_Q])
def test_kinematics_and_dynamics_match_pinocchio(cfg, mj, side, finger_q):
    model, data, ids = mj
    arm = ids.arms[side]
    pm = load_arm_model(cfg.robot.arms[side].base.se3(), finger_q=finger_q)
    pd = pm.createData()
    rng = np.random.default_rng(7 if side == "left" else 8)
    M_full = np.zeros((model.nv, model.nv))
    worst = np.zeros(4)
    for _ in range(N_CONFIGS):
        q = rng.uniform(pm.lowerPositionLimit, pm.upperPositionLimit)
        mujoco.mj_resetData(model, data)
        data.qpos[arm.qpos] = q
        data.qpos[arm.finger_qpos] = finger_q
        mujoco.mj_forward(model, data)  # qvel = 0: qfrc_bias is pure gravity

        T_pin = tcp_pose(pm, pd, q)
        T_mj = site_pose(model, data, arm.tcp_site)
        g_pin = pin.computeGeneralizedGravity(pm, pd, q)
        g_mj = data.qfrc_bias[arm.dof]
        M_pin = pin.crba(pm, pd, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        mujoco.mj_fullM(model, data, M_full)
        M_mj = M_full[np.ix_(arm.dof, arm.dof)]

        errs = [
            np.linalg.norm(T_pin.translation - T_mj.translation),
            _rot_err(T_pin.rotation, T_mj.rotation),
            np.linalg.norm(g_pin - g_mj) / np.linalg.norm(g_pin),
            np.linalg.norm(M_pin - M_mj) / np.linalg.norm(M_pin),
        ]
        worst = np.maximum(worst, errs)
    dp, dR, dg, dM = worst
    assert dp < 1e-6, f"TCP position differs by {dp:.3g} m"
    assert dR < 1e-6, f"TCP rotation differs by {dR:.3g} rad"
    assert dg < 1e-6, f"gravity torques differ by {dg:.3g} (relative)"
    assert dM < 1e-6, f"mass matrices differ by {dM:.3g} (relative)"


def test_arm_base_is_the_configured_tilted_pose(cfg, mj):
    model, data, ids = mj
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    for side in ARMS:
        T = cfg.robot.arms[side].base.se3()
        b = ids.arms[side].base_body
        assert np.allclose(data.xpos[b], T.translation, atol=1e-12)
        assert np.allclose(data.xmat[b].reshape(3, 3), T.rotation, atol=1e-12)
        # The bases are tilted (SPEC §2), not upright.
        assert abs(T.rotation[2, 2]) < 0.99


def test_home_pose_grippers_above_table_pointing_down(cfg):
    top = cfg.robot.sim.table.center[2] + cfg.robot.sim.table.size[2] / 2
    for side in ARMS:
        pm = load_arm_model(cfg.robot.arms[side].base.se3())
        T = tcp_pose(pm, pm.createData(), np.array(cfg.robot.arms[side].home_q))
        assert T.translation[2] > top + 0.05
        assert T.rotation[:, 2] @ np.array([0.0, 0.0, -1.0]) > 0.99  # approach = down
        ws = cfg.robot.arms[side].workspace
        assert np.all(T.translation > ws.min) and np.all(T.translation < ws.max)


def test_names_and_zero_passive_dynamics(mj):
    model, _, ids = mj
    for side in ARMS:
        for name in ARM_JOINTS:
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, arm_name(side, name))
            assert j >= 0
            dof = model.jnt_dofadr[j]
            assert model.dof_damping[dof] == 0.0
            assert model.dof_armature[dof] == 0.0
            assert model.dof_frictionloss[dof] == 0.0
        # Torque motors limited to tau_max.
        assert np.all(model.actuator_ctrllimited[ids.arms[side].motors])
    for name in (*NECK_JOINTS, *EYE_CAMERAS.values(), *WRIST_CAMERAS.values(), *OBJECTS):
        found = [
            mujoco.mj_name2id(model, obj, name)
            for obj in (
                mujoco.mjtObj.mjOBJ_JOINT,
                mujoco.mjtObj.mjOBJ_CAMERA,
                mujoco.mjtObj.mjOBJ_BODY,
            )
        ]
        assert max(found) >= 0, name
    assert model.opt.timestep == pytest.approx(0.001)
    assert np.allclose(model.opt.gravity, [0.0, 0.0, -9.81])


def test_motor_ctrlrange_is_tau_max(cfg, mj):
    model, _, ids = mj
    tau_max = np.asarray(cfg.robot.limits.tau_max)
    for side in ARMS:
        r = model.actuator_ctrlrange[ids.arms[side].motors]
        assert np.allclose(r[:, 0], -tau_max) and np.allclose(r[:, 1], tau_max)


@pytest.mark.parametrize("pan_tilt_deg", [(0.0, 40.0), (25.0, 10.0), (-30.0, 60.0)])
def test_eye_cameras_follow_neck_geometry(cfg, mj, pan_tilt_deg):
    model, data, ids = mj
    neck = cfg.robot.neck
    pan, tilt = np.deg2rad(pan_tilt_deg)
    mujoco.mj_resetData(model, data)
    data.qpos[ids.neck_qpos] = [pan, tilt]
    mujoco.mj_forward(model, data)
    for eye, cam in ids.eye_cameras.items():
        T_ref = T_world_eye(
            neck.base.se3(), pan, tilt, eye, np.array(neck.eye_offset), neck.baseline
        )
        T_mj = camera_pose_optical(model, data, cam)
        assert np.linalg.norm(T_ref.translation - T_mj.translation) < 1e-9
        assert _rot_err(T_ref.rotation, T_mj.rotation) < 1e-9
        assert model.cam_fovy[cam] == pytest.approx(neck.eye_camera.fovy_deg)
    p_l = data.cam_xpos[ids.eye_cameras["left"]]
    p_r = data.cam_xpos[ids.eye_cameras["right"]]
    assert np.linalg.norm(p_l - p_r) == pytest.approx(neck.baseline)


def test_wrist_cameras_look_along_approach(mj):
    model, data, ids = mj
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    for side in ARMS:
        T_cam = camera_pose_optical(model, data, ids.arms[side].wrist_camera)
        T_tcp = site_pose(model, data, ids.arms[side].tcp_site)
        assert T_cam.rotation[:, 2] @ T_tcp.rotation[:, 2] > 0.999
        # Mounted on the hand, within 10 cm of the flange.
        hand = data.xpos[ids.arms[side].hand_body]
        assert np.linalg.norm(T_cam.translation - hand) < 0.1


def test_model_build_is_cached_and_private(cfg):
    a, b = build_model(cfg), build_model(cfg)
    assert a is not b
    a.opt.timestep = 0.5
    assert build_model(cfg).opt.timestep == pytest.approx(cfg.robot.sim.timestep)


def test_no_arm_contacts_at_home(cfg):
    from cafe.robot.mujoco_backend import MujocoRobot

    r = MujocoRobot(cfg)
    m, d = r.model, r.data
    arm_bodies = {
        b
        for b in range(m.nbody)
        if mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b).startswith(("left/", "right/"))
    }
    for c in d.contact[: d.ncon]:
        bodies = {m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]}
        assert not bodies & arm_bodies, [
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in (c.geom1, c.geom2)
        ]


def test_arm_collides_with_table_and_other_arm_not_itself(mj):
    model, _, _ = mj

    def bits(name):
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        return model.geom_contype[g], model.geom_conaffinity[g]

    def collide(a, b):
        (ta, aa), (tb, ab) = bits(a), bits(b)
        return bool(ta & ab or tb & aa)

    assert collide("left/panda_hand", "table")
    assert collide("left/panda_leftfinger_pad3", "box_red")
    assert collide("left/panda_hand", "right/panda_hand")
    assert not collide("left/panda_hand", "left/panda_link5")
    assert collide("left/panda_link5", "torso")
