"""`RobotKinematics`: the measured TCP pose of each arm, computed once per control tick.

One forward-kinematics pass per tick (`update(state)`): the teleoperation core hands the
result to the watchdog hold, the `state` message, the anchors and the status line, so
nothing else in cafe keeps a private Panda model for it. In the control tick the
teleoperation core takes the TCP poses from the controllers' own observation instead (one
pinocchio pass per arm: `cafe.control.terms` needs the Jacobians and dynamics anyway) and
writes them into `T_world_ee`; `update` serves everything outside the tick.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pinocchio as pin

from cafe import ARMS
from cafe.errors import CafeError
from cafe.robot.hal import RobotState
from cafe.robot.panda import load_arm_model, tcp_frame_id


class KinematicsError(CafeError):
    """Forward kinematics called with joint positions of the wrong shape."""


class RobotKinematics:
    """Pinocchio models of both arms in the world frame and their TCP (`panda_hand_tcp`).

    Args:
        T_world_ab: per arm, the arm base (panda_link0) in the world frame.
        urdf: URDF override (`robot.urdf`), None for the packaged Panda.

    `models[side]` are the 7-DoF world-frame models the controllers use as well (built
    once here). After `update(state)`, `T_world_ee[side]` holds the measured TCP pose of
    the state's joint positions (world frame); `update` returns that dict.
    """

    def __init__(self, T_world_ab: Mapping[str, pin.SE3], urdf: str | None = None) -> None:
        self.models: dict[str, pin.Model] = {
            side: load_arm_model(T_world_ab[side], urdf) for side in ARMS
        }
        self._data = {side: self.models[side].createData() for side in ARMS}
        self._tcp = {side: tcp_frame_id(self.models[side]) for side in ARMS}
        self.T_world_ee: dict[str, pin.SE3] = {side: pin.SE3.Identity() for side in ARMS}
        """Measured TCP pose per arm (world frame) of the last `update`."""

    @classmethod
    def for_config(cls, cfg) -> RobotKinematics:
        """Both arms of `cfg.robot` (bases `robot.arms.*.base`, `robot.urdf`)."""
        rc = cfg.robot
        return cls({side: rc.arms[side].base.se3() for side in ARMS}, rc.urdf)

    def tcp_positions(self, state: RobotState) -> dict[str, np.ndarray]:
        """`update(state)`, then the TCP positions in the world frame [m] (copies)."""
        return {side: T.translation.copy() for side, T in self.update(state).items()}

    def tcp_pose(self, side: str, q: np.ndarray) -> pin.SE3:
        """`T_world_ee` of `side` for joint positions `q` [rad], shape (7,) (a new SE3)."""
        model = self.models[side]
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (model.nq,):
            raise KinematicsError(f"{side} arm: q must have shape ({model.nq},), got {q.shape}")
        data = self._data[side]
        pin.forwardKinematics(model, data, q)
        return pin.updateFramePlacement(model, data, self._tcp[side]).copy()

    def update(self, state: RobotState) -> dict[str, pin.SE3]:
        """One pass for both arms of `state`; fills and returns `T_world_ee`."""
        for side in ARMS:
            self.T_world_ee[side] = self.tcp_pose(side, state.arms[side].q)
        return self.T_world_ee
