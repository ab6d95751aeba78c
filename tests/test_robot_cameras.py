"""Camera intrinsics and headless rendering of the eye and wrist cameras (MUJOCO_GL=egl)."""

import math

import mujoco
import numpy as np
import pytest

from cafe import ARMS
from cafe.robot.cameras import CameraIntrinsics, RobotCameras
from cafe.robot.mujoco_backend import MujocoRobot
from cafe.robot.mujoco_model import (
    EYE_CAMERAS,
    FINGER_BODIES,
    HAND_BODY,
    WRIST_CAMERAS,
    arm_name,
    build_spec,
    camera_pose_optical,
)
from tests.perception_helpers import gl_or_skip


@pytest.fixture(scope="module")
def robot(cfg):
    gl_or_skip()
    r = MujocoRobot(cfg)
    r.start()
    yield r
    r.stop()


def test_intrinsics_from_config(cfg):
    cams = RobotCameras.from_config(cfg)
    eye = cams.by_name("eye_left")
    c = cfg.robot.neck.eye_camera
    assert (eye.width, eye.height, eye.fovy_deg) == (c.width, c.height, c.fovy_deg)
    assert eye.fy == pytest.approx(c.height / 2 / math.tan(math.radians(c.fovy_deg) / 2))
    assert eye.fx == eye.fy
    assert (eye.cx, eye.cy) == ((c.width - 1) / 2, (c.height - 1) / 2)
    assert cams.by_name("wrist_right").width == cfg.robot.wrist_camera.width
    assert np.allclose(eye.project(np.array([0.0, 0.0, 2.0])), [eye.cx, eye.cy])
    K = eye.K
    p = np.array([0.1, -0.05, 1.3])
    assert np.allclose(eye.project(p), (K @ p / p[2])[:2])
    with pytest.raises(KeyError):
        cams.by_name("nose")


def test_model_cameras_carry_config_intrinsics(cfg, robot):
    m = robot.model
    for name in (*EYE_CAMERAS.values(), *WRIST_CAMERAS.values()):
        cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name)
        intr = robot.cameras.by_name(name)
        assert m.cam_fovy[cid] == pytest.approx(intr.fovy_deg)
        assert tuple(m.cam_resolution[cid]) == (intr.width, intr.height)


@pytest.mark.parametrize("camera", [*EYE_CAMERAS.values(), *WRIST_CAMERAS.values()])
def test_render_shapes(robot, camera):
    intr = robot.cameras.by_name(camera)
    rgb = robot.render(camera)
    assert rgb.shape == (intr.height, intr.width, 3) and rgb.dtype == np.uint8
    assert rgb.std() > 5  # not a blank image


def _gripper_geoms(model, side):
    bodies = {
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, arm_name(side, b))
        for b in (HAND_BODY, *FINGER_BODIES)
    }
    return np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies])


@pytest.mark.parametrize("eye", ARMS)
def test_eye_view_sees_both_grippers_at_home(robot, eye):
    seg = robot.render(EYE_CAMERAS[eye], segmentation=True)
    geom_px = np.where(seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM, seg[..., 0], -1)
    intr = robot.cameras.eye
    cols = {}
    for side in ARMS:
        mask = np.isin(geom_px, _gripper_geoms(robot.model, side))
        assert mask.sum() > 500, f"{side} gripper covers only {mask.sum()} px of {eye} eye"
        cols[side] = np.nonzero(mask)[1].mean()
    # Left gripper on the image's left (optical x = right = -y world).
    assert cols["left"] < intr.cx < cols["right"]


def _marker_centroid(cfg, camera, p_world):
    """Render a scene with a small red sphere at p_world; centroid [u, v] of its pixels."""
    spec = build_spec(cfg)
    spec.worldbody.add_geom(
        name="marker",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[0.01, 0, 0],
        pos=p_world,
        contype=0,
        conaffinity=0,
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    robot = MujocoRobot(cfg)  # only for its home state
    data.qpos[:] = robot.data.qpos
    mujoco.mj_forward(model, data)
    intr = RobotCameras.from_config(cfg).by_name(camera)
    with mujoco.Renderer(model, height=intr.height, width=intr.width) as r:
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=camera)
        seg = r.render()
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "marker")
    v, u = np.nonzero((seg[..., 0] == gid) & (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM))
    assert u.size > 20
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    return np.array([u.mean(), v.mean()]), camera_pose_optical(model, data, cid), intr


@pytest.mark.parametrize(
    ("camera", "p_world"),
    [
        ("eye_left", [0.55, 0.12, 0.80]),
        ("eye_right", [0.8, -0.12, 0.77]),
        ("eye_right", [0.45, 0.0, 0.85]),
        ("wrist_left", [0.53, 0.2, 0.8]),
        ("wrist_right", [0.56, -0.2, 0.8]),
    ],
)
def test_intrinsics_match_mujoco_projection(cfg, robot, camera, p_world):
    uv_seen, T_world_cam, intr = _marker_centroid(cfg, camera, np.array(p_world))
    p_cam = T_world_cam.actInv(np.array(p_world))
    assert p_cam[2] > 0
    uv_model = intr.project(p_cam)
    # A sphere's image centroid is within a fraction of a pixel of its centre's projection.
    assert np.linalg.norm(uv_seen - uv_model) < 0.5, (uv_seen, uv_model)


def test_intrinsics_dataclass_is_plain():
    c = CameraIntrinsics(fovy_deg=90.0, width=101, height=51)
    assert c.fy == pytest.approx(25.5)
    assert c.cx == 50.0 and c.cy == 25.0
