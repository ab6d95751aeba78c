"""`TeleopCore`: the pure, synchronous teleoperation core of both arms.

It owns everything between decoded input and joint torques — the retargeters, the
controllers, the wrist-view toggles, the anchors, the input watchdog and the kinematics —
and nothing else: no sockets, no asyncio, no clock (every method takes the caller's
monotonic `now` [s]). The service is a thin asyncio shell around it; the lock-step
harness (`cafe.teleop.lockstep`) drives the very same object against the MuJoCo backend.

    core.start(state, now)                  # bumpless: targets = measured poses, arms idle
    core.on_hands(hands, now)               # a valid pose sample arrived
    core.on_controller(sides, now)          # a valid controller sample arrived
    cmd = core.tick(state, now)             # once per control period
    snap = core.snapshot()                  # `state` message, status line, tests
    msg = core.anchors_message(seq, t)      # `anchors` message

One tick (`tick`): one kinematics pass (measured TCP of both arms) → watchdog (an engaged
arm whose poses went stale is held at its measured pose) → each retargeter advances its
target by one control period at bounded speed → `BimanualController.compute` turns both
targets into torques, each arm's QP keeping away from the other arm (moving with its
current velocity), the torso and the table. The period, not the time between calls, is
what a tick integrates: a process stall counts as one period, so the target never jumps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np
import pinocchio as pin

from cafe import ARMS
from cafe.config.models import CafeConfig
from cafe.retarget.arm import ArmRetargeter
from cafe.robot.frames import Derived, derive
from cafe.robot.hal import RobotCommand, RobotHAL, RobotState
from cafe.robot.kinematics import RobotKinematics
from cafe.teleop.snapshot import ArmSnapshot, TeleopSnapshot
from cafe.teleop.watchdog import InputWatchdog
from cafe.types import ControllerSide, HandPose
from cafe.vis.anchors import AnchorComputer
from cafe.vis.views import WristViews


def _make_control(models: Mapping[str, pin.Model], cfg: CafeConfig):
    from cafe.control import BimanualController  # OSQP etc. load only when a core is built

    return BimanualController(dict(models), cfg)


class TeleopCore:
    """Retargeting + control of both arms, advanced by the caller (see the module doc).

    Args:
        cfg: the whole configuration.
        derived: `derive(cfg)` (computed if None).
    """

    def __init__(self, cfg: CafeConfig, derived: Derived | None = None) -> None:
        self.cfg = cfg
        self.derived = derived if derived is not None else derive(cfg)
        self.period = 1.0 / cfg.control.rate_hz
        """Control period [s]: what every tick integrates."""
        self.kin = RobotKinematics(
            {side: self.derived.arms[side].T_world_ab for side in ARMS}, cfg.robot.urdf
        )
        self.control = _make_control(self.kin.models, cfg)
        """Both arms' controllers in one call (arm–arm collision rows between them)."""
        self.controllers = self.control.arms
        """Per arm, its `ArmController` (statistics, `held_back`, fallbacks)."""
        self.retargeters = {side: ArmRetargeter(side, cfg, self.derived) for side in ARMS}
        self.views = WristViews(cfg.vis)
        self.anchors = AnchorComputer(cfg, self.views)
        self.watchdog = InputWatchdog(cfg.service.input_timeout)
        self.command = RobotCommand()
        self.statuses: dict[str, object] = {side: None for side in ARMS}
        """Per arm, the `ControlStatus` of the last tick."""
        self.ticks = 0
        self._state = RobotState()
        """Copy of the state the last tick read (snapshot, anchors)."""
        self._now = 0.0
        self._pose_waiting = {side: math.nan for side in ARMS}
        # Per-tick arguments of the bimanual controller, allocated once.
        self._targets: dict[str, pin.SE3] = {}
        self._taus = {side: self.command.arms[side].tau for side in ARMS}
        self.fresh_pose_arrivals: dict[str, float] = {side: math.nan for side in ARMS}
        """Per arm, the arrival time [s] of the newest pose that the last tick used for the
        first time (nan if none): the shell's pose → command latency."""

    # ------------------------------------------------------------------ lifecycle
    def start(self, state: RobotState, now: float) -> None:
        """Bumpless start: controllers reset at `q`, targets = measured poses, arms idle."""
        T_world_ee = self.kin.update(state)
        self._record(state, now)
        self.control.reset({side: state.arms[side].q for side in ARMS})
        for side in ARMS:
            self.retargeters[side].reset(T_world_ee[side], now)
        self.ticks = 0

    def hold_all(self, state: RobotState, now: float) -> None:
        """Freeze every arm at its measured pose (first step of any shutdown)."""
        T_world_ee = self.kin.update(state)
        for side in ARMS:
            self.retargeters[side].hold(T_world_ee[side], now)

    # ------------------------------------------------------------------ input
    def on_hands(self, hands: Mapping[str, HandPose], now: float) -> None:
        """A valid pose sample arrived at `now` [s] (hands already validated)."""
        for side, hand in hands.items():
            self.watchdog.pose_arrived(side, now)
            self.retargeters[side].observe(now, hand=hand)
            self._pose_waiting[side] = now

    def on_controller(self, sides: Mapping[str, ControllerSide], now: float) -> None:
        """A valid controller sample arrived at `now` [s] (edges already detected)."""
        for side, ctrl in sides.items():
            if ctrl.view_edge:
                self.views.on_view_edge(side)
            self.retargeters[side].observe(now, ctrl=ctrl)

    # ------------------------------------------------------------------ control
    def tick(
        self,
        state: RobotState,
        now: float,
        targets: Mapping[str, pin.SE3] | None = None,
    ) -> RobotCommand:
        """One control period: kinematics, watchdog, retargeting step, controllers.

        Args:
            state: the measured robot state (read just before).
            now: the caller's monotonic time [s].
            targets: world-frame TCP targets to track instead of the retargeters' (the
                lock-step controller scenarios and benches); None in the service.

        Returns the command to write (an object owned by the core, updated in place).
        """
        # One pinocchio pass per arm: the controllers' observation also gives the measured
        # TCP pose the watchdog hold, `state`, anchors and status line use.
        observed = self.control.observe(state.arms)
        T_world_ee = self.kin.T_world_ee
        for side in ARMS:
            if observed[side]:
                p, R = self.control.tcp(side)
                T_world_ee[side] = pin.SE3(R, p)  # a copy
            else:  # a non-finite state: what FK makes of it (the controllers hold)
                T_world_ee[side] = self.kin.tcp_pose(side, state.arms[side].q)
        self._record(state, now)
        watchdog = self.watchdog
        period = self.period
        for side in ARMS:
            ret = self.retargeters[side]
            if watchdog.must_hold(side, ret.mode, now):
                ret.hold(T_world_ee[side], now)
                watchdog.holds += 1
            ret.advance(now, period)
        chosen = self._targets
        for side in ARMS:
            # Held (watchdog/idle) targets go through the controller too, so the other arm
            # keeps avoiding this one.
            chosen[side] = self.retargeters[side].target if targets is None else targets[side]
        self.statuses.update(
            self.control.compute(state.arms, chosen, self._taus, observed=observed)
        )
        for side in ARMS:
            ret = self.retargeters[side]
            self.command.arms[side].gripper_closed = ret.gripper_closed
            self.fresh_pose_arrivals[side] = self._pose_waiting[side]
            self._pose_waiting[side] = math.nan
        self.ticks += 1
        return self.command

    def _record(self, state: RobotState, now: float) -> None:
        mine = self._state
        mine.t = state.t
        np.copyto(mine.neck_q, state.neck_q)
        for side in ARMS:
            src, dst = state.arms[side], mine.arms[side]
            np.copyto(dst.q, src.q)
            np.copyto(dst.qd, src.qd)
            np.copyto(dst.tau, src.tau)
            dst.gripper_width = src.gripper_width
        self._now = now

    # ------------------------------------------------------------------ output
    @property
    def compute_s(self) -> float:
        """Controller compute of the last tick, both arms [s] (the controllers' own timing)."""
        return sum(c.last_compute_s for c in self.controllers.values())

    def qp_fallbacks(self) -> int:
        return int(sum(c.fallbacks for c in self.controllers.values()))

    def snapshot(self) -> TeleopSnapshot:
        """Both arms as of the last tick (copies)."""
        st = self._state
        arms = {}
        for side in ARMS:
            ret = self.retargeters[side]
            arm = st.arms[side]
            arms[side] = ArmSnapshot(
                mode=ret.mode,
                T_world_target=ret.target,
                T_world_ee=self.kin.T_world_ee[side].copy(),
                q=arm.q.copy(),
                tau=arm.tau.copy(),
                gripper_width=float(arm.gripper_width),
                gripper_closed=bool(ret.gripper_closed),
                engaged=ret.engaged,
                converging=ret.converging,
                input_age=self.watchdog.input_age(side, self._now),
                view_shown=self.views.shown(side),
                held_back=bool(self.controllers[side].held_back),
                impact_limited=bool(self.controllers[side].impact_limited),
            )
        return TeleopSnapshot(
            now=self._now,
            sim_time=st.t,
            neck_q=st.neck_q.copy(),
            arms=arms,
            ticks=self.ticks,
            watchdog_holds=self.watchdog.holds,
            qp_fallbacks=self.qp_fallbacks(),
        )

    def anchors_message(self, seq: int, t: float | None = None) -> dict:
        """The `anchors` message for the last tick's measured state (SPEC.md §7)."""
        p_world_ee = {side: self.kin.T_world_ee[side].translation for side in ARMS}
        return self.anchors.compute(self._state, seq, t, p_world_ee=p_world_ee)


def run_tick(
    core: TeleopCore,
    hal: RobotHAL,
    now: float,
    targets: Mapping[str, pin.SE3] | None = None,
    clock: Callable[[], float] | None = None,
) -> tuple[RobotState, dict[str, np.ndarray], float]:
    """The one implementation of a control tick on a robot: read the state, `core.tick`,
    write the command, let one period pass. Used by the service's control task and by the
    lock-step harness.

    Returns (the state read, the torques the backend applied, the time the command was
    computed: `clock()` right after `core.tick` if a clock is given, else `now`)."""
    state = hal.read_state()
    command = core.tick(state, now, targets)
    t_command = now if clock is None else clock()
    applied = hal.write_command(command)
    hal.advance(core.period)
    return state, applied, t_command
