"""`MujocoRobot`: the simulated CURI-like robot behind the HAL (`cafe.robot.hal`).

Physics runs at `robot.sim.timestep` (1 kHz); `advance(dt)` integrates round(dt / timestep)
steps (2 per 500 Hz control tick). Nothing here reads the wall clock: the service paces
the calls in real time, tests drive it in lock-step.

Hot path (`read_state`, `write_command`, `advance`): no array allocation; the returned
state and applied-torque arrays are owned by the backend and updated in place.

Not thread-safe: call everything (rendering included) from one thread.
"""

from __future__ import annotations

import math
import os

import mujoco
import numpy as np

from cafe import ARMS
from cafe.config.models import CafeConfig
from cafe.errors import CafeError
from cafe.robot.cameras import RobotCameras
from cafe.robot.hal import RobotCommand, RobotHAL, RobotState
from cafe.robot.mujoco_model import FINGER_MAX, ModelIds, build_model, model_ids

_FINGER_SPEED = 0.1


class BackendError(CafeError):
    """The robot backend was used incorrectly (e.g. commanded before `start()`)."""


def _index(idx: np.ndarray) -> slice | np.ndarray:
    """A slice when `idx` is contiguous (faster, view semantics), else the index array."""
    idx = np.asarray(idx)
    if idx.size and np.all(np.diff(idx) == 1):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


class MujocoRobot(RobotHAL):
    """The MuJoCo simulation of the bimanual robot (see `cafe.robot.mujoco_model`)."""

    def __init__(self, cfg: CafeConfig) -> None:
        rc = cfg.robot
        self.cfg = cfg
        self.model: mujoco.MjModel = build_model(rc)
        self.data: mujoco.MjData = mujoco.MjData(self.model)
        self.ids: ModelIds = model_ids(self.model)
        self.cameras = RobotCameras.from_config(rc)
        self.timestep: float = float(self.model.opt.timestep)
        self._tau_max = np.asarray(rc.limits.tau_max, dtype=float)
        self._tau_min = -self._tau_max
        self._finger_open = min(cfg.control.gripper_open_width / 2, FINGER_MAX)
        self._home_q = {s: np.asarray(rc.arms[s].home_q, dtype=float) for s in ARMS}
        self._home_neck = np.deg2rad(rc.neck.home_pan_tilt_deg)

        a = self.ids.arms
        self._qpos = {s: _index(a[s].qpos) for s in ARMS}
        self._dof = {s: _index(a[s].dof) for s in ARMS}
        self._motor = {s: _index(a[s].motors) for s in ARMS}
        self._finger_qpos = {s: a[s].finger_qpos.copy() for s in ARMS}
        self._finger_act = {s: _index(a[s].finger_actuators) for s in ARMS}
        self._neck_qpos = _index(self.ids.neck_qpos)
        self._neck_act = _index(self.ids.neck_actuators)
        neck_range = self.model.jnt_range[self.model.dof_jntid[self.ids.neck_dof]]
        self._neck_lo, self._neck_hi = neck_range[:, 0].copy(), neck_range[:, 1].copy()

        self._state = RobotState()
        self._applied = {s: np.zeros(7) for s in ARMS}
        self._neck_target = np.zeros(2)
        self._finger_target = {s: self._finger_open for s in ARMS}
        self.finger_speed = _FINGER_SPEED
        """Finger speed limit of the gripper [m/s] (each finger; Franka Hand ≈ 0.05-0.1)."""
        self.rejected_commands = {s: 0 for s in ARMS}
        """Per arm, commands with non-finite torques (replaced by the bias torques)."""
        self._started = False
        self._ever_started = False
        self._viewer = None
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self.reset()

    # --- lifecycle ------------------------------------------------------------------

    def start(self) -> None:
        """Reset the simulation to the home pose (t = 0) and accept commands."""
        self.reset()
        self._started = True
        self._ever_started = True

    def stop(self) -> None:
        """Stop accepting commands (later commands are ignored, time no longer advances)
        and close the viewer; idempotent."""
        self._started = False
        self.data.ctrl[self._motor["left"]] = 0.0
        self.data.ctrl[self._motor["right"]] = 0.0
        self.close_viewer()
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    @property
    def running(self) -> bool:
        return self._started

    def reset(self) -> None:
        """Home pose: arms at `home_q`, grippers open, neck at its home angles, objects at
        their initial places, zero velocities and torques, t = 0."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        for s in ARMS:
            d.qpos[self._qpos[s]] = self._home_q[s]
            d.qpos[self._finger_qpos[s]] = self._finger_open
            d.ctrl[self._finger_act[s]] = self._finger_open
            self._finger_target[s] = self._finger_open
            self._applied[s][:] = 0.0
        d.qpos[self._neck_qpos] = self._home_neck
        d.ctrl[self._neck_act] = self._home_neck
        self._neck_target[:] = self._home_neck
        mujoco.mj_forward(m, d)
        self.read_state()

    def set_arm_state(self, side: str, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Teleport arm `side` to joint positions `q` [rad] and velocities `qd` [rad/s]
        (default 0); for tests and scripted set-ups, not for the control loop."""
        d = self.data
        d.qpos[self._qpos[side]] = q
        d.qvel[self._dof[side]] = 0.0 if qd is None else qd
        mujoco.mj_forward(self.model, d)
        self.read_state()

    # --- HAL hot path ---------------------------------------------------------------

    def read_state(self) -> RobotState:
        d, st = self.data, self._state
        qpos, qvel, force = d.qpos, d.qvel, d.actuator_force  # one binding call each
        st.t = float(d.time)
        for s in ARMS:
            arm = st.arms[s]
            arm.q[:] = qpos[self._qpos[s]]
            arm.qd[:] = qvel[self._dof[s]]
            arm.tau[:] = force[self._motor[s]]
            f = self._finger_qpos[s]
            arm.gripper_width = float(qpos[f[0]] + qpos[f[1]])
        st.neck_q[:] = qpos[self._neck_qpos]
        return st

    def write_command(self, command: RobotCommand) -> dict[str, np.ndarray]:
        """Clip each arm's torques to ±tau_max and apply them (no gravity compensation is
        added: the controller includes it). A command with a non-finite torque is rejected
        for that arm and replaced by the current bias torques (gravity + Coriolis, i.e. a
        best-effort hold), counted in `rejected_commands`. Grippers: closed → fingers to 0,
        open → `control.gripper_open_width`. Returns the applied torques [Nm] (arrays owned
        by the backend)."""
        if not self._started:
            if not self._ever_started:
                raise BackendError("MujocoRobot.write_command() before start()")
            return self._applied  # stopped: commands are ignored
        d = self.data
        ctrl = d.ctrl
        for s in ARMS:
            cmd = command.arms[s]
            out = self._applied[s]
            if math.isfinite(cmd.tau.sum()):
                np.clip(cmd.tau, self._tau_min, self._tau_max, out=out)
            else:
                self.rejected_commands[s] += 1
                out[:] = d.qfrc_bias[self._dof[s]]
                np.clip(out, self._tau_min, self._tau_max, out=out)
            ctrl[self._motor[s]] = out
            self._finger_target[s] = 0.0 if cmd.gripper_closed else self._finger_open
        if command.neck_q is not None and math.isfinite(command.neck_q.sum()):
            np.clip(command.neck_q, self._neck_lo, self._neck_hi, out=self._neck_target)
            ctrl[self._neck_act] = self._neck_target
        return self._applied

    def advance(self, dt: float) -> None:
        """Integrate round(dt / timestep) physics steps [s] (at least one for dt > 0)."""
        n = self.begin_advance(dt)
        if n:
            self.integrate(n)

    def begin_advance(self, dt: float) -> int:
        """The part of `advance(dt)` before the physics: the finger servo targets ramped
        for the coming steps; returns how many steps `integrate` must run (0: none)."""
        if not self._started:
            if not self._ever_started:
                raise BackendError("MujocoRobot.advance() before start()")
            return 0
        n = round(dt / self.timestep)
        if n < 1:
            if dt <= 0:
                return 0
            n = 1
        d = self.data
        step = self.finger_speed * n * self.timestep
        for s in ARMS:
            # Ramp the finger servo targets: the gripper moves at a bounded speed.
            act = self._finger_act[s]
            c = float(d.ctrl[act.start if isinstance(act, slice) else act[0]])
            target = self._finger_target[s]
            d.ctrl[act] = min(max(target, c - step), c + step)
        return n

    def integrate(self, n: int) -> None:
        """`n` MuJoCo steps, nothing else (`begin_advance` has prepared them)."""
        mujoco.mj_step(self.model, self.data, n)

    def steps_per(self, dt: float) -> int:
        """Physics steps that `advance(dt)` runs."""
        return max(1, round(dt / self.timestep)) if dt > 0 else 0

    # --- viewer and rendering (not for the hot path) ----------------------------------

    def open_viewer(self) -> bool:
        """Open MuJoCo's passive viewer if a display exists; returns whether it is open.
        Call `sync_viewer()` periodically (e.g. at 30-60 Hz) from the same thread."""
        if self._viewer is not None:
            return True
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            return False
        import mujoco.viewer  # noqa: PLC0415 (imports GLFW; keep headless runs free of it)

        try:
            self._viewer = mujoco.viewer.launch_passive(self.model, self.data)
        except Exception:  # noqa: BLE001 (no usable display / GL: stay headless)
            self._viewer = None
        return self._viewer is not None

    def sync_viewer(self) -> None:
        """Push the current simulation state to the viewer (no-op without a viewer)."""
        v = self._viewer
        if v is None:
            return
        if not v.is_running():
            self._viewer = None
            return
        v.sync()

    def close_viewer(self) -> None:
        if self._viewer is not None:
            try:
                self._viewer.close()
            finally:
                self._viewer = None

    def render(self, camera: str, *, segmentation: bool = False, depth: bool = False) -> np.ndarray:
        """Render MuJoCo camera `camera` at its configured resolution (needs an OpenGL
        context: set MUJOCO_GL=egl or osmesa when headless).

        Returns RGB (h, w, 3) uint8; with `segmentation`, (h, w, 2) int32 of (object id,
        object type) per pixel (-1 for background); with `depth`, (h, w) float32 [m].
        """
        intr = self.cameras.by_name(camera)
        key = (intr.height, intr.width)
        r = self._renderers.get(key)
        if r is None:
            r = mujoco.Renderer(self.model, height=intr.height, width=intr.width)
            self._renderers[key] = r
        if segmentation:
            r.enable_segmentation_rendering()
        elif depth:
            r.enable_depth_rendering()
        try:
            r.update_scene(self.data, camera=camera)
            return r.render()
        finally:
            r.disable_segmentation_rendering()
            r.disable_depth_rendering()
