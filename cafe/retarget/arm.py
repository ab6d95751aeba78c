"""The per-arm retargeting state machine (SPEC.md §3, §8).

`ArmRetargeter` turns the latest operator hand pose (shoulder frame) and controller side
into an end-effector target `T_world_ee` (world frame) and a gripper command. It is pure
and synchronous: the caller passes monotonic time stamps [s] and nothing here reads a
clock, a socket or the config file.

Two halves, so that speed limits hold in time, not per datagram (issue #16):
`observe(t, hand, ctrl)` takes a sample when it arrives (edges, mode changes, the latest
hand pose); `advance(t, dt)` moves the target once per control tick by at most
`max_linear_speed · dt` and `max_angular_speed · dt`, integrating the fine-mode stick and
the recovery SLERP over the same `dt`. The teleoperation core calls `advance` with the
control period every tick, whatever arrived (a gap, a burst, a stall), so the commanded
target cannot jump. `update(t, hand, ctrl)` = `observe` + `advance` over the time since
the previous call (capped at `MAX_STEP_DT`), for offline use and unit tests.

Mode graph (config `retarget.mode` picks the family):

    IDLE ──engage──▶ NATURAL ◀──────────── RECOVERING (remaining angle < snap_angle)
                       │  ▲ trigger held        ▲ trigger released
                       ▼  │ (coarse_to_fine)    │
                      FINE ─────────────────────┘
    IDLE ──engage──▶ RELATIVE_IDLE ◀─trigger─▶ RELATIVE_ENGAGED     (relative)
    any  ──hold()──▶ HOLD ──next valid hand pose──▶ the engaged mode (or IDLE)

Safety (every transition included): the target never moves faster than
`max_linear_speed` / `max_angular_speed` (`engage_*_speed` while converging
after (re-)engagement); desired positions are clipped to the arm's world-frame workspace
box before the speed bound, so a target that starts outside the box is brought in at
bounded speed; hand poses arrive validated (`HandPose` checks itself). The only
discontinuities are `reset()` and `hold()`, which place the target *on the measured
pose* (where the robot already is), so they command no motion.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from cafe.config.models import CafeConfig
from cafe.retarget.mapping import (
    clip_position,
    fine_rotation_step,
    natural_target,
    relative_target,
    rotate_toward,
    rotation_angle,
    step_toward_parts,
)
from cafe.retarget.modes import Mode
from cafe.robot.frames import Derived
from cafe.types import ControllerSide, HandPose

MAX_STEP_DT = 0.1
"""Longest time step `update()` integrates over [s] (`advance()` takes the caller's dt,
the control period in the service)."""

_ZERO2 = np.zeros(2)


def _finite_se3(T: pin.SE3) -> bool:
    return bool(np.all(np.isfinite(T.homogeneous)))


class ArmRetargeter:
    """Retargeting for one arm: hand pose + controller → `T_world_ee` target, gripper.

    Call `reset()` with the measured end-effector pose before the first `update()`.
    """

    def __init__(self, side: str, cfg: CafeConfig, derived: Derived) -> None:
        rc = cfg.retarget
        frames = derived.arms[side]
        self.side = side
        self._family = rc.mode
        self._s1 = float(rc.s1)
        self._s2 = float(rc.s2)
        self._w_rec = float(rc.recovery_rate)
        self._snap = float(rc.snap_angle)
        self._v_max = float(rc.max_linear_speed)
        self._w_max = float(rc.max_angular_speed)
        self._v_eng = float(rc.engage_linear_speed)
        self._w_eng = float(rc.engage_angular_speed)
        self._tol = float(rc.converge_tolerance)
        self._R_hand_ee = np.array(rc.R_hand_ee.rotation(), dtype=float)
        self._s = np.array(derived.s, dtype=float)
        self._scale_rel = (
            self._s.copy() if rc.relative_scale is None else np.full(3, float(rc.relative_scale))
        )
        self._T_world_ab = frames.T_world_ab.copy()
        self._T_ab_w = frames.T_ab_w.copy()
        self._R_world_w = np.array(frames.T_world_w.rotation, dtype=float)
        box = cfg.robot.arms[side].workspace
        self._box_lo = np.array(box.min, dtype=float)
        self._box_hi = np.array(box.max, dtype=float)
        self._ctrl_timeout = float(cfg.service.input_timeout)

        self._T_world_ee: pin.SE3 | None = None
        self._mode = Mode.IDLE
        self._clear_state(0.0)

    # ----------------------------------------------------------------- public API

    @property
    def target(self) -> pin.SE3:
        """The end-effector target `T_world_ee` (world frame), a copy."""
        if self._T_world_ee is None:
            raise RuntimeError("ArmRetargeter.reset() must be called with the measured pose")
        return self._T_world_ee.copy()

    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def gripper_closed(self) -> bool:
        """Gripper command: follows `ctrl.grip_closed` while engaged, else keeps its value."""
        return self._gripper_closed

    @property
    def engaged(self) -> bool:
        """The operator's engagement toggle (also true while HOLD interrupts it)."""
        return self._engaged

    @property
    def converging(self) -> bool:
        """True while the target approaches the hand at engage speed after (re-)engagement."""
        return self._converging

    @property
    def T_world_natural(self) -> pin.SE3 | None:
        """The natural-mode pose of the latest valid hand sample (unclipped), if any."""
        return None if self._T_world_nat is None else self._T_world_nat.copy()

    def reset(self, T_world_ee_measured: pin.SE3, t: float) -> None:
        """Bumpless start: target = measured pose, mode IDLE, engagement and inputs cleared.

        Args:
            T_world_ee_measured: the measured gripper pose (world frame).
            t: monotonic time [s].
        """
        if not _finite_se3(T_world_ee_measured):
            raise ValueError("reset() needs a finite measured pose")
        self._T_world_ee = T_world_ee_measured.copy()
        self._mode = Mode.IDLE
        self._clear_state(t)

    def hold(self, T_world_ee_measured: pin.SE3, t: float) -> None:
        """Input watchdog: mode HOLD, target frozen at the measured pose.

        The engagement toggle is kept; the next valid hand pose passed to `update()` leaves
        HOLD and, if engaged, converges back to the hand at the engage speed (no jump).
        A non-finite measured pose keeps the current target instead.
        """
        if _finite_se3(T_world_ee_measured):
            self._T_world_ee = T_world_ee_measured.copy()
        elif self._T_world_ee is None:
            raise ValueError("hold() needs a finite measured pose before reset()")
        self._mode = Mode.HOLD
        self._converging = False
        self._advance_clock(t)

    def observe(
        self, t: float, hand: HandPose | None = None, ctrl: ControllerSide | None = None
    ) -> Mode:
        """Take a new hand and/or controller sample (either may be None) arriving at t [s].

        The latest sample of each is kept; the target does not move here (`advance` moves
        it). `ctrl.engage_edge` toggles engagement; `ctrl.fine_held` is the fine-mode
        trigger (coarse_to_fine) or the clutch (relative); it is ignored in `natural` mode.
        A hand pose leaves HOLD. Returns the mode after the sample.
        """
        if self._T_world_ee is None:
            raise RuntimeError("ArmRetargeter.reset() must be called with the measured pose")
        new_hand = hand is not None and self._take_hand(hand)
        if ctrl is not None:
            self._take_ctrl(ctrl, t)
        if self._mode is Mode.HOLD:
            if new_hand:
                self._leave_hold()
        elif not self._engaged:
            self._mode = Mode.IDLE
        return self._mode

    def advance(self, t: float, dt: float) -> Mode:
        """Let `dt` [s] pass at time `t` [s]: mode transitions of the held trigger, the
        fine-mode stick and recovery integrated over `dt`, and one speed-bounded step of the
        target toward the mode's desired pose (at most v_max·dt, ω_max·dt). HOLD and IDLE
        keep the target. Returns the mode."""
        if self._T_world_ee is None:
            raise RuntimeError("ArmRetargeter.reset() must be called with the measured pose")
        if math.isfinite(t) and t > self._t_last:
            self._t_last = t
        if self._mode is Mode.HOLD or not self._engaged:
            return self._mode
        dt = max(0.0, float(dt))
        self._transition(t, dt)
        T_des = self._desired()
        if T_des is not None:
            self._track(T_des, dt)
        return self._mode

    def update(
        self, t: float, hand: HandPose | None = None, ctrl: ControllerSide | None = None
    ) -> Mode:
        """`observe` the samples, then `advance` over the time since the previous call
        (≥ 0, ≤ `MAX_STEP_DT`). Offline use and tests; the service ticks `advance` itself."""
        if self._T_world_ee is None:
            raise RuntimeError("ArmRetargeter.reset() must be called with the measured pose")
        dt = self._advance_clock(t)
        self.observe(t, hand, ctrl)
        return self.advance(t, dt)

    # ----------------------------------------------------------------- internals

    def _clear_state(self, t: float) -> None:
        self._t_last = float(t) if math.isfinite(t) else 0.0
        self._engaged = False
        self._converging = False
        self._gripper_closed = False
        self._p_sh_hand: np.ndarray | None = None
        self._R_sh_hand: np.ndarray | None = None
        self._T_world_nat: pin.SE3 | None = None
        self._fine_held = False
        self._stick = _ZERO2.copy()
        self._t_ctrl = -math.inf
        self._R_world_fine: np.ndarray | None = None
        self._R_world_rec: np.ndarray | None = None
        self._T_world_clutch: pin.SE3 | None = None
        self._p_sh_clutch: np.ndarray | None = None
        self._R_sh_clutch: np.ndarray | None = None

    def _advance_clock(self, t: float) -> float:
        """dt since the previous update [s], ≥ 0 and ≤ MAX_STEP_DT; ignores bad stamps."""
        if not math.isfinite(t):
            return 0.0
        dt = t - self._t_last
        if dt <= 0.0:
            return 0.0
        self._t_last = t
        return min(dt, MAX_STEP_DT)

    def _take_hand(self, hand: HandPose) -> bool:
        # Valid by construction (HandPose checks itself where it is decoded).
        p_sh_hand, R_sh_hand = hand.p, hand.R
        self._p_sh_hand = p_sh_hand
        self._R_sh_hand = R_sh_hand
        T_ab_ee = natural_target(p_sh_hand, R_sh_hand, self._s, self._T_ab_w, self._R_hand_ee)
        self._T_world_nat = self._T_world_ab * T_ab_ee
        return True

    def _take_ctrl(self, ctrl: ControllerSide, t: float) -> None:
        stick = np.asarray(ctrl.stick, dtype=float).reshape(-1)
        if stick.shape != (2,) or not np.all(np.isfinite(stick)):
            stick = _ZERO2
        self._stick = np.clip(stick, -1.0, 1.0)
        self._fine_held = bool(ctrl.fine_held) and self._family != "natural"
        self._t_ctrl = t
        if ctrl.engage_edge:
            if self._engaged:
                self._engaged = False
                self._converging = False
                if self._mode is not Mode.HOLD:
                    self._mode = Mode.IDLE
            else:
                self._engaged = True
                if self._mode is not Mode.HOLD:
                    self._enter_engaged()
        if self._engaged and self._mode is not Mode.HOLD:
            self._gripper_closed = bool(ctrl.grip_closed)

    def _enter_engaged(self) -> None:
        """Start tracking: from the held target toward the hand at engage speed."""
        if self._family == "relative":
            self._mode = Mode.RELATIVE_IDLE  # engagement only arms the clutch
            self._converging = False
        else:
            self._mode = Mode.NATURAL
            self._converging = True

    def _leave_hold(self) -> None:
        if self._engaged:
            self._enter_engaged()
        else:
            self._mode = Mode.IDLE

    def _stick_now(self, t: float) -> np.ndarray:
        """The stick, or zero when the controller has been silent for too long."""
        return self._stick if t - self._t_ctrl <= self._ctrl_timeout else _ZERO2

    def _transition(self, t: float, dt: float) -> None:
        mode = self._mode
        held = self._fine_held
        if self._family == "natural":
            self._mode = Mode.NATURAL
        elif self._family == "coarse_to_fine":
            if held and mode in (Mode.NATURAL, Mode.RECOVERING):
                # Eq. 5 at t0: record the current target orientation.
                self._R_world_fine = self._T_world_ee.rotation.copy()
                self._mode = Mode.FINE
            elif mode is Mode.FINE and held:
                self._R_world_fine = fine_rotation_step(
                    self._R_world_fine, self._stick_now(t), dt, self._s1, self._s2
                )
            elif mode is Mode.FINE:
                self._R_world_rec = self._T_world_ee.rotation.copy()
                self._mode = Mode.RECOVERING
            if self._mode is Mode.RECOVERING:
                self._recover(dt)
        else:  # relative
            if mode is Mode.RELATIVE_IDLE and held and self._p_sh_hand is not None:
                self._T_world_clutch = self._T_world_ee.copy()
                self._p_sh_clutch = self._p_sh_hand.copy()
                self._R_sh_clutch = self._R_sh_hand.copy()
                self._mode = Mode.RELATIVE_ENGAGED
            elif mode is Mode.RELATIVE_ENGAGED and not held:
                self._mode = Mode.RELATIVE_IDLE

    def _recover(self, dt: float) -> None:
        """SLERP toward the current natural orientation at ω_rec; snap under snap_angle."""
        if self._T_world_nat is None:
            self._mode = Mode.NATURAL
            return
        R_nat = self._T_world_nat.rotation
        self._R_world_rec = rotate_toward(self._R_world_rec, R_nat, self._w_rec * dt)
        if rotation_angle(self._R_world_rec, R_nat) < self._snap:
            self._mode = Mode.NATURAL

    def _desired(self) -> pin.SE3 | None:
        """The pose the target moves toward in the current mode (world frame)."""
        mode = self._mode
        nat = self._T_world_nat
        if mode is Mode.NATURAL:
            return nat
        if mode is Mode.FINE:
            p = self._T_world_ee.translation if nat is None else nat.translation
            return pin.SE3(self._R_world_fine, p)
        if mode is Mode.RECOVERING:
            return pin.SE3(self._R_world_rec, nat.translation)
        if mode is Mode.RELATIVE_ENGAGED:
            return relative_target(
                self._T_world_clutch,
                self._p_sh_clutch,
                self._R_sh_clutch,
                self._p_sh_hand,
                self._R_sh_hand,
                self._scale_rel,
                self._R_world_w,
            )
        return None  # RELATIVE_IDLE: the target stays

    def _track(self, T_des: pin.SE3, dt: float) -> None:
        """Clip the desired pose to the workspace box, then take a speed-bounded step."""
        p_des = clip_position(T_des.translation, self._box_lo, self._box_hi)
        R_des = T_des.rotation
        if self._converging:
            v, w = self._v_eng, self._w_eng
        else:
            v, w = self._v_max, self._w_max
        T = self._T_world_ee
        R, p = step_toward_parts(T.rotation, T.translation, R_des, p_des, v * dt, w * dt)
        self._T_world_ee = pin.SE3(R, p)
        if self._converging:
            d = p - p_des
            if math.sqrt(float(d @ d)) < self._tol and rotation_angle(R, R_des) < self._snap:
                self._converging = False
