"""The Franka Panda description from `example-robot-data` and pinocchio arm models.

The URDF and meshes are data files of the `example-robot-data` PyPI package (installed
under `site-packages/cmeel.prefix/share/example-robot-data`); nothing is downloaded.
"""

from __future__ import annotations

import sys
import sysconfig
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from cafe.errors import ModelError

ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{k}" for k in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
TCP_FRAME = "panda_hand_tcp"
FINGER_OPEN_Q = 0.04
"""Position of each finger joint when the gripper is fully open [m] (width 0.08 m)."""
JOINT2 = "panda_joint2"


def _candidate_prefixes() -> list[Path]:
    paths = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    paths.update(p for p in sys.path if p.endswith("site-packages"))
    return [Path(p) / "cmeel.prefix" / "share" / "example-robot-data" for p in sorted(paths)]


@lru_cache(maxsize=1)
def robot_data_dir() -> Path:
    """The `example-robot-data` share folder (parent of `robots/`)."""
    for prefix in _candidate_prefixes():
        if (prefix / "robots" / "panda_description" / "urdf" / "panda.urdf").is_file():
            return prefix
    tried = ", ".join(str(p) for p in _candidate_prefixes())
    raise ModelError(
        f"example-robot-data Panda URDF not found (looked in {tried}); "
        "install it with: pip install example-robot-data"
    )


def panda_urdf_path(override: str | None = None) -> Path:
    """Path of the Panda URDF: `override` if given, else the packaged one."""
    if override:
        path = Path(override).expanduser()
        if not path.is_file():
            raise ModelError(f"robot.urdf: file not found: {path}")
        return path
    return robot_data_dir() / "robots" / "panda_description" / "urdf" / "panda.urdf"


def panda_mesh_dir() -> Path:
    return robot_data_dir() / "robots" / "panda_description" / "meshes"


def load_arm_model(
    T_world_ab: pin.SE3, urdf: str | None = None, finger_q: float = FINGER_OPEN_Q
) -> pin.Model:
    """A 7-DoF pinocchio model of one Panda, expressed in the world frame: its base
    (panda_link0) is placed at `T_world_ab`, gravity is -z world.

    The fingers are locked at `finger_q` [m] each (0 = closed, 0.04 = fully open, the
    default and the simulation's home state) and their inertia stays attached to the hand,
    so the dynamics match a simulation in which the fingers are position-controlled. The
    two fingers move symmetrically, so their combined centre of mass (hence the gravity
    torques) does not depend on `finger_q`; only the mass matrix changes, by at most
    2 · 0.015 kg · (0.04 m)² ≈ 5e-5 kg m².
    """
    full = pin.buildModelFromUrdf(str(panda_urdf_path(urdf)))
    lock = [full.getJointId(name) for name in FINGER_JOINTS if full.existJointName(name)]
    q_lock = pin.neutral(full)
    for jid in lock:
        q_lock[full.joints[jid].idx_q] = finger_q
    model = pin.buildReducedModel(full, lock, q_lock)
    if model.nq != 7:
        raise ModelError(f"expected a 7-DoF arm after locking the fingers, got nq={model.nq}")
    # Joint 1 hangs off the universe: pre-multiplying its placement moves the whole arm.
    model.jointPlacements[1] = T_world_ab * model.jointPlacements[1]
    model.name = "panda"
    return model


def tcp_frame_id(model: pin.Model) -> int:
    """Id of the `panda_hand_tcp` frame in a model from `load_arm_model`."""
    if not model.existFrame(TCP_FRAME):
        raise ModelError(f"pinocchio model has no frame {TCP_FRAME!r}")
    return model.getFrameId(TCP_FRAME)


def tcp_pose(model: pin.Model, data: pin.Data, q: np.ndarray) -> pin.SE3:
    """`T_world_ee`: the TCP (`panda_hand_tcp`, z = approach) at joint positions `q` [rad].

    Runs forward kinematics on `data` (updates `data.oMf`); returns a new SE3.
    """
    fid = tcp_frame_id(model)
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    return pin.SE3(data.oMf[fid])


def joint2_in_base(urdf: str | None = None) -> np.ndarray:
    """Centre of Franka joint 2 in the arm base frame `ab` [m] (the retargeting origin w)."""
    model = load_arm_model(pin.SE3.Identity(), urdf)
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    # Joint 2 lies on joint 1's axis, so its centre does not depend on q.
    return data.oMi[model.getJointId(JOINT2)].translation.copy()
