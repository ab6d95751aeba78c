"""Measured end-effector poses from joint positions (pinocchio, preallocated data)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cafe.robot.panda import TCP_FRAME


class TcpKinematics:
    """Forward kinematics of one arm's TCP (`panda_hand_tcp`) in the world frame."""

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self.data = model.createData()
        self.frame_id = model.getFrameId(TCP_FRAME)

    def T_world_ee(self, q: np.ndarray) -> pin.SE3:
        """Pose of the TCP in the world frame for joint positions `q` [rad] (a copy)."""
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.frame_id).copy()
