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


def load_arm_model(T_world_ab: pin.SE3, urdf: str | None = None) -> pin.Model:
    """A 7-DoF pinocchio model of one Panda (fingers locked open at 0), expressed in the
    world frame: its base (panda_link0) is placed at `T_world_ab`, gravity is -z world.

    The fingers' inertia stays attached to the hand, so the dynamics match a simulation in
    which the fingers are position-controlled.
    """
    full = pin.buildModelFromUrdf(str(panda_urdf_path(urdf)))
    lock = [full.getJointId(name) for name in FINGER_JOINTS if full.existJointName(name)]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    if model.nq != 7:
        raise ModelError(f"expected a 7-DoF arm after locking the fingers, got nq={model.nq}")
    # Joint 1 hangs off the universe: pre-multiplying its placement moves the whole arm.
    model.jointPlacements[1] = T_world_ab * model.jointPlacements[1]
    model.name = "panda"
    return model


def joint2_in_base(urdf: str | None = None) -> np.ndarray:
    """Centre of Franka joint 2 in the arm base frame `ab` [m] (the retargeting origin w)."""
    model = load_arm_model(pin.SE3.Identity(), urdf)
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    # Joint 2 lies on joint 1's axis, so its centre does not depend on q.
    return data.oMi[model.getJointId(JOINT2)].translation.copy()
