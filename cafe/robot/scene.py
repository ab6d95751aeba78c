"""The `scene` message: everything a renderer needs to redraw the simulated robot.

Published by the service on ZeroMQ next to `state` (topic `scene`, same `seq` and `t`):

    {"v": 1, "seq": int, "t": float_s, "sim_t": float_s,
     "model": "<16 hex>", "nq": int, "qpos": [nq floats]}

`qpos` is MuJoCo's whole generalized position vector (arms, fingers, neck and the free
joints of the objects: [m], [rad], object quaternions [w, x, y, z]); `model` is a
fingerprint of the compiled MuJoCo model (`model_fingerprint`), so that a renderer holding
a different model (another config, another MuJoCo version) refuses the message instead of
drawing the arms in the wrong place. A robot without a simulation (a real Franka) has no
scene: `SceneSource.from_hal` returns None and the service publishes no `scene` topic.
"""

from __future__ import annotations

import hashlib

import mujoco
import numpy as np

from cafe.io.wire import PROTOCOL_VERSION, TOPIC_SCENE  # noqa: F401  (one source)

SCENE_KEYS = frozenset({"v", "seq", "t", "sim_t", "model", "nq", "qpos"})


def model_fingerprint(model: mujoco.MjModel) -> str:
    """16 hex digits of the SHA-256 of MuJoCo's binary serialization of `model`.

    Computed on the model as compiled (before any renderer changes its `vis` options:
    those are serialized too). Two processes that build the model from the same robot
    config with the same MuJoCo version get the same fingerprint.
    """
    buf = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return hashlib.sha256(buf.tobytes()).hexdigest()[:16]


class SceneSource:
    """Builds `scene` messages from a MuJoCo model/data pair (fingerprint computed once)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, settle=None) -> None:
        self.model = model
        self.data = data
        self.fingerprint = model_fingerprint(model)
        self._settle = settle
        """Called before `data` is read: a HAL whose physics runs on a worker thread
        (`BackgroundPhysics.settle`) waits there for the steps in progress."""

    @classmethod
    def from_hal(cls, hal) -> SceneSource | None:
        """A source for a HAL that carries a MuJoCo simulation (`model`, `data`
        attributes, e.g. `MujocoRobot`), else None (real robots have no scene)."""
        model = getattr(hal, "model", None)
        data = getattr(hal, "data", None)
        if not isinstance(model, mujoco.MjModel) or not isinstance(data, mujoco.MjData):
            return None
        return cls(model, data, getattr(hal, "settle", None))

    def message(self, seq: int, t: float) -> dict:
        """The `scene` message now; `t` [s] is the caller's clock (the `state` message's
        `t`), `sim_t` the simulation time [s]."""
        if self._settle is not None:
            self._settle()
        qpos = self.data.qpos.tolist()  # non-finite values go out as null (encode_pub)
        return {
            "v": PROTOCOL_VERSION,
            "seq": int(seq),
            "t": float(t),
            "sim_t": float(self.data.time),
            "model": self.fingerprint,
            "nq": int(self.model.nq),
            "qpos": qpos,
        }
