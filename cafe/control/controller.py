"""`ArmController`: the per-arm MPC impedance controller the service calls every tick.

    status = controller.compute(q, qd, T_world_target, tau_out,
                                twist_world_target=None, obstacles=None)

writes the total joint torque (gravity and bias included) [Nm] into `tau_out`. Pipeline:
pinocchio terms → capsules and distance rows (`collision`) → target feed-forward
(`target`) → impedance model → QP build (values only) → OSQP solve (warm start, time
limit) → τ = M q̈_0 + h. On any non-solved OSQP status, time-limit hit or non-finite
number, the fallback law runs instead (clipped Cartesian impedance + bias + null-space
posture with damping + joint-limit springs + velocity bound) and is counted. Whatever
produced it, the torque finally passes `limits.CommandGuard` (velocity, gravity-free
torque step at the robot's 1 kHz check rate, torque), so `tau_out` always respects the
limits and is always finite. Both arms together: `cafe.control.bimanual.BimanualController`
(the other arm's capsules become obstacles).
"""

from __future__ import annotations

import enum
import time

import numpy as np
import pinocchio as pin

from cafe.config.models import CafeConfig
from cafe.control import qp_kernel
from cafe.control.collision import ArmCapsules, DistanceRows, Obstacles
from cafe.control.errors import ControlSetupError
from cafe.control.impedance import ImpedanceModel
from cafe.control.limits import CommandGuard
from cafe.control.qp import MpcParams, MpcQP
from cafe.control.solver import OSQP_SOLVED, OSQP_TIME_LIMIT_REACHED, QPSolver
from cafe.control.target import TargetMotion
from cafe.control.terms import NV, ModelTerms


class ControlStatus(enum.Enum):
    """What produced the last torque."""

    SOLVED = "solved"
    """The QP solved; τ = M q̈_0 + h."""
    FALLBACK_STATUS = "fallback_status"
    """OSQP returned a non-solved status (inaccurate, max iterations, ...)."""
    FALLBACK_TIME = "fallback_time"
    """OSQP hit its time limit."""
    FALLBACK_NAN = "fallback_nan"
    """A non-finite input or solution."""


_STATUSES = tuple(ControlStatus)


def _all_finite_numpy(a: np.ndarray, b: np.ndarray) -> bool:
    """`qp_kernel.all_finite` in numpy (numba off)."""
    return bool(np.isfinite(a).all() and np.isfinite(b).all())


class ArmController:
    """MPC impedance controller of one arm (`side`), in the world frame.

    Uses `cfg.control`, `cfg.robot.limits` and `cfg.robot.arms[side].home_q`. `model` is
    the 7-DoF arm model in the world frame (`cafe.robot.panda.load_arm_model`).

    Statistics: `fallbacks` (every non-SOLVED tick), `counts[status]`, `last_status`,
    `last_build_s` (pinocchio terms + impedance + QP build [s]), `last_solve_s` (OSQP
    update + solve [s]), `last_compute_s` (the whole `compute` [s]), `last_iterations`,
    `last_osqp_status` (all wall clock, of the last tick); `held_back` (a collision row
    binds: the arm is being held back from the other arm or the torso), `impact_limited`
    (the table row binds), `min_distance` [m] to the obstacles, `held_back_ticks`.
    Of the last tick, for tests: `tau_qp` (the QP's own torque M q̈_0 + h, before the
    guard [Nm]), `qd_next_qp` (its predicted velocity q̇ + Δt q̈_0 [rad/s]).
    """

    def __init__(self, model: pin.Model, cfg: CafeConfig, side: str) -> None:
        if model.nq != NV or model.nv != NV:
            raise ControlSetupError(f"expected a 7-DoF arm model, got nq={model.nq}")
        if side not in cfg.robot.arms:
            raise ControlSetupError(f"unknown arm side '{side}'")
        cc = cfg.control
        lim = cfg.robot.limits
        self.side = side
        self.model = model
        self.dt = 1.0 / cc.rate_hz
        """Control period [s]; also the first step of the horizon."""
        self.tau_max = np.asarray(lim.tau_max, dtype=float)
        """Torque limit [Nm]."""
        self.tau_rate_max = float(lim.tau_rate_max)
        """Torque-rate limit [Nm/s]."""
        self.command_step_max = self.tau_rate_max / max(cc.rate_hz, lim.torque_check_rate_hz)
        """Largest change of the gravity-free command per tick [Nm] (held commands step
        once per tick; the robot checks its rate every 1/torque_check_rate_hz)."""
        self.qd_max = np.asarray(lim.qd_max, dtype=float)
        """Velocity limit [rad/s]."""
        self.q_lo = model.lowerPositionLimit.copy()
        self.q_hi = model.upperPositionLimit.copy()
        margin = float(lim.q_margin)
        if np.any(self.q_hi - self.q_lo <= 2 * margin):
            raise ControlSetupError("q_margin leaves no room between the joint limits")
        self.q_home = np.asarray(cfg.robot.arms[side].home_q, dtype=float)
        self.terms = ModelTerms(model)
        self.capsules = ArmCapsules(model, cfg)
        """This arm's collision capsules at the last observed state."""
        self.distances = DistanceRows(cfg, self.capsules)
        """The distance rows (collision pairs, table) of the last tick."""
        self.static_obstacles = Obstacles.static(cfg)
        """World-fixed capsules (the torso), always obstacles."""
        col, imp = cc.collision, cc.impact
        slots = np.zeros(0)
        if col.enabled or imp.enabled:
            slots = self.distances.slack_weight.copy()
        qdd_brake = np.asarray(cc.brake_acceleration, dtype=float)
        self.params = MpcParams(
            horizon=cc.horizon,
            dt_control=self.dt,
            dt_horizon=cc.horizon_dt,
            q_min=self.q_lo + margin,
            q_max=self.q_hi - margin,
            qd_max=self.qd_max,
            tau_max=self.tau_max,
            qdd_max=np.asarray(lim.qdd_max, dtype=float),
            command_step_max=self.command_step_max,
            q_home=self.q_home,
            qdd_brake=qdd_brake,
            posture_stiffness=cc.posture_stiffness,
            velocity_margin=cc.velocity_margin,
            torque_margin=cc.torque_margin,
            command_step_margin=cc.command_step_margin,
            w_translation=cc.weight_translation,
            w_rotation=cc.weight_rotation,
            w_posture=cc.posture_weight,
            w_smooth=cc.smoothness_weight,
            w_slack_velocity=cc.slack_weight_velocity,
            w_slack_position=cc.slack_weight_position,
            w_slack_distance=slots,
            fallback_limit_stiffness=cc.fallback_limit_stiffness,
            fallback_limit_damping=cc.fallback_limit_damping,
        )
        self.guard = CommandGuard(
            self.dt,
            self.q_lo,
            self.q_hi,
            margin,
            self.qd_max,
            cc.guard_velocity_margin,
            qdd_brake,
            self.tau_max,
            self.command_step_max,
            np.asarray(lim.qdd_max, dtype=float),
        )
        self._fallback_velocity = CommandGuard(  # the fallback law's own velocity bound
            self.dt,
            self.q_lo + margin,
            self.q_hi - margin,
            0.0,
            self.qd_max,
            cc.velocity_margin,
            qdd_brake,
            self.tau_max,
            self.command_step_max,
            np.asarray(lim.qdd_max, dtype=float),
        )
        self.feedforward = bool(cc.feedforward)
        self.target_motion = TargetMotion(
            self.dt,
            cc.feedforward_filter_s,
            cc.feedforward_linear_speed_max,
            cc.feedforward_angular_speed_max,
        )
        self.impedance = ImpedanceModel(
            np.asarray(cc.stiffness_translation),
            np.asarray(cc.stiffness_rotation),
            cc.damping_ratio,
            cc.contact_force_max,
            cc.contact_torque_max,
            decoupled=cc.decoupled_inertia,
        )
        self.qp = MpcQP(self.params)

        # Internal state: the last commanded torque and applied acceleration.
        self.tau_prev = np.zeros(NV)
        """Last commanded torque, total [Nm]."""
        self.tau_cmd_prev = np.zeros(NV)
        """Last gravity-free command τ − g(q) [Nm] (what a Franka receives)."""
        self.qdd_prev = np.zeros(NV)
        """Last planned joint acceleration q̈_0 [rad/s²]."""
        self._initialised = False
        self._observed = False
        self._obs_q = np.zeros(NV)
        self._obs_qd = np.zeros(NV)
        self._p_t = np.zeros(3)
        self._R_t = np.eye(3)
        # The input checks: one compiled call per pair of arrays (owned copies, so its
        # types never change), else numpy.
        self._finite = qp_kernel.all_finite if qp_kernel.AVAILABLE else _all_finite_numpy

        # Build once at home so that OSQP's scaling sees representative data.
        target = self._home_target()
        self.tau_cmd_prev[:] = 0.0
        self._prepare(self.q_home, np.zeros(NV), target.translation, target.rotation)
        self.solver = QPSolver(
            self.qp,
            time_limit=cc.time_limit,
            eps_abs=cc.eps_abs,
            eps_rel=cc.eps_rel,
            max_iter=cc.max_iter,
            scaling=cc.osqp_scaling,
            hold_scaling=cc.osqp_hold_scaling,
        )

        # Statistics.
        self.fallbacks = 0
        """Number of ticks that used the fallback law."""
        self.counts = {s: 0 for s in ControlStatus}
        """Ticks per status."""
        self.last_status = ControlStatus.SOLVED
        self.last_build_s = 0.0
        """Model terms + impedance + QP build of the last tick, wall clock [s]."""
        self.last_solve_s = 0.0
        """OSQP update (values, refactorisation) + solve of the last tick, wall clock [s]."""
        self.last_compute_s = 0.0
        """Whole `compute()` of the last tick, wall clock [s]."""
        self.last_iterations = 0
        self.last_osqp_status = 0
        self.held_back = False
        """A collision row binds this tick: the arm is held back from an obstacle."""
        self.held_back_ticks = 0
        self.impact_limited = False
        """The table row binds this tick: the approach speed to the table is limited."""
        self.tau_qp = np.zeros(NV)
        """The QP's own torque M q̈_0 + h of the last SOLVED tick, before the guard [Nm]."""
        self.qd_next_qp = np.zeros(NV)
        """The QP's predicted velocity q̇ + Δt q̈_0 of the last SOLVED tick [rad/s]."""

        # Fallback scratch.
        self._tau = np.zeros(NV)
        self._qdd_fallback = np.zeros(NV)
        self._warm_kernels()

    def _warm_kernels(self) -> None:
        """Run every compiled kernel once with the hot path's argument types, so that no
        tick pays numba's compilation or cache load (the first call of a process: ~0.1 s
        from the cache, seconds without one). Leaves no state behind."""
        self.observe(self.q_home, np.zeros(NV))
        self._observed = False
        self._finite(self._p_t, self._R_t)  # the target check's types (observe: the state's)
        tau, cmd = self.terms.h.copy(), self.terms.h - self.terms.g
        self.guard.apply(self.terms, self._obs_q, self._obs_qd, tau, cmd)
        dist = self.distances
        if self.qp.compiled:
            qp_kernel.binding_rows(
                self.solver.y, self.qp.r_dist.start, self.qp.N, self.qp.C, dist.active, 0
            )
            z = np.zeros(NV)
            qp_kernel.solved_torque(
                self.terms.M, self.terms.h, np.zeros(self.qp.n), self._obs_qd, self.dt,
                tau, z, z.copy(), z.copy(),
            )  # fmt: skip
            if self.guard.compiled:  # on copies: leaves no state behind
                mine = (self.qdd_prev, self.tau_qp, self.qd_next_qp, self.tau_cmd_prev)
                keep = [a.copy() for a in mine]
                self._finish_solved(np.zeros(self.qp.n), self._obs_q, self._obs_qd, tau)
                for a, k in zip(mine, keep, strict=True):
                    a[:] = k
                self.held_back = self.impact_limited = self.guard.velocity_active = False
        if dist.collision_enabled:
            dist._pairs(self.capsules, Obstacles.join(self.capsules, self.static_obstacles))
            dist.clear()
            dist.invalidate()

    # ------------------------------------------------------------------ helpers
    def _home_target(self) -> pin.SE3:
        self.terms.update(self.q_home, np.zeros(NV))
        return pin.SE3(self.terms.R_world_ee.copy(), self.terms.p_world_ee.copy())

    def _prepare(
        self, q, qd, p_world_target, R_world_target, twist_target=None, obstacles=None
    ) -> None:
        """Terms, capsules, distance rows, impedance and the QP at (q, q̇) and the target."""
        self.observe(q, qd)
        self._observed = False
        self.distances.update(self._obstacles(obstacles))
        self.impedance.update(self.terms, p_world_target, R_world_target, twist_target)
        self.qp.build(
            self.terms, self.impedance, q, qd, self.tau_cmd_prev, self.qdd_prev, self.distances
        )

    def _obstacles(self, obstacles: Obstacles | None) -> Obstacles:
        return self.static_obstacles if obstacles is None else obstacles

    def observe(self, q: np.ndarray, qd: np.ndarray) -> bool:
        """Update the model terms and capsules at the measured (q [rad], q̇ [rad/s]) ahead
        of `compute` (which then skips it), so that another arm can use this arm's capsules
        as obstacles in the same tick. False for non-finite input: the model terms and
        capsules keep the last finite state."""
        # Own copies first: the compiled kernels then always see the same array types (a
        # read-only or float32 caller array would compile a new variant inside a tick).
        self._obs_q[:] = q
        self._obs_qd[:] = qd
        if not self._finite(self._obs_q, self._obs_qd):
            self._observed = False  # the copies are not a state that was observed
            return False
        self.terms.update(self._obs_q, self._obs_qd)
        self.capsules.update(self.terms.data, self._obs_qd)
        self._observed = True
        return True

    def reset(self, q: np.ndarray) -> None:
        """Start (again) from rest at `q` [rad]: τ_prev = g(q), no acceleration history,
        no target motion, OSQP warm start cleared. Statistics are kept."""
        q = np.asarray(q, dtype=float)
        if q.shape != (NV,) or not np.all(np.isfinite(q)):
            raise ControlSetupError(f"reset needs 7 finite joint positions, got {q!r}")
        g = self.terms.gravity(q)
        np.clip(g, -self.tau_max, self.tau_max, out=self.tau_prev)
        np.subtract(self.tau_prev, g, out=self.tau_cmd_prev)
        self.qdd_prev[:] = 0.0
        self.target_motion.reset()
        self.distances.invalidate()
        self.solver.warm_start()
        self._observed = False
        self._initialised = True

    # ------------------------------------------------------------------ hot path
    def compute(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        T_world_target: pin.SE3,
        tau_out: np.ndarray,
        *,
        twist_world_target: np.ndarray | None = None,
        obstacles: Obstacles | None = None,
        observed: bool = False,
    ) -> ControlStatus:
        """One control tick at the measured (q [rad], q̇ [rad/s]) towards `T_world_target`
        (TCP pose in the world frame). Writes the total torque [Nm] into `tau_out`.

        `twist_world_target` [m/s | rad/s] (world axes): the target's own motion, if the
        caller knows it; otherwise it is estimated from consecutive targets. `obstacles`:
        capsules to keep away from (default: the static ones, e.g. the torso); the other
        arm's via `BimanualController`. `observed`: the caller has just run `observe(q, qd)`
        with these very arrays, unchanged since (skips comparing them again)."""
        t0 = time.perf_counter_ns()
        if not self._initialised:
            self.reset(q if np.all(np.isfinite(q)) else self.q_home)
        tau = self._tau
        # Owned copies of the target (pinocchio hands out new arrays): fixed types for the
        # compiled check and kernels.
        p_t, R_t = self._p_t, self._R_t
        p_t[:] = T_world_target.translation
        R_t[:] = T_world_target.rotation
        self.held_back = False
        self.impact_limited = False
        # observe() accepted (q, q̇) only if they were finite: no need to check them again.
        known = observed and self._observed
        if not (
            (known or (np.isfinite(q).all() and np.isfinite(qd).all()))
            and self._finite(p_t, R_t)
            and (twist_world_target is None or np.isfinite(twist_world_target).all())
        ):
            # Nothing trustworthy to compute from: hold the last torque.
            tau[:] = self.tau_prev
            status = ControlStatus.FALLBACK_NAN
            self.last_build_s = 0.0
            self.last_solve_s = 0.0
            self._observed = False
            self.target_motion.reset()
            self.guard.limit_torque(tau, self.terms.g, self.tau_cmd_prev)
        else:
            t1 = time.perf_counter_ns()
            if not (
                known
                or (
                    self._observed
                    and np.array_equal(q, self._obs_q)
                    and np.array_equal(qd, self._obs_qd)
                )
            ):
                self.observe(q, qd)
            self._observed = False
            # From here on the owned copies: the compiled kernels then always see the same
            # array types (a read-only or float32 caller array would compile a new variant).
            q, qd = self._obs_q, self._obs_qd
            twist = None
            if self.feedforward:
                if twist_world_target is None:
                    twist = self.target_motion.update(p_t, R_t)
                else:
                    twist = self.target_motion.given(twist_world_target, p_t, R_t)
            self.distances.update(self._obstacles(obstacles))
            self.impedance.update(self.terms, p_t, R_t, twist)
            self.qp.build(
                self.terms,
                self.impedance,
                q,
                qd,
                self.tau_cmd_prev,
                self.qdd_prev,
                self.distances,
            )
            t2 = time.perf_counter_ns()
            osqp_status = self.solver.solve()
            t3 = time.perf_counter_ns()
            self.last_build_s = (t2 - t1) * 1e-9
            self.last_solve_s = (t3 - t2) * 1e-9
            self.last_osqp_status = osqp_status
            self.last_iterations = self.solver.iterations
            x = self.solver.x
            guarded = False
            if osqp_status == OSQP_SOLVED:
                if self.qp.compiled and self.guard.compiled:
                    # Torque, binding rows and guard in one compiled call.
                    guarded = self._finish_solved(x, q, qd, tau)
                    ok = guarded
                else:
                    ok = self._solved_torque(x, qd, tau)
                    if ok:
                        self._binding_rows()
                if ok:
                    status = ControlStatus.SOLVED
                else:
                    status = ControlStatus.FALLBACK_NAN
                    self.solver.warm_start()
            elif osqp_status == OSQP_TIME_LIMIT_REACHED:
                status = ControlStatus.FALLBACK_TIME
            else:
                status = ControlStatus.FALLBACK_STATUS
                self.solver.warm_start()  # e.g. infeasible: do not restart from its iterate
            if status is not ControlStatus.SOLVED:
                self._fallback(q, qd, tau)
                if not np.isfinite(tau).all():
                    tau[:] = self.tau_prev
                    status = ControlStatus.FALLBACK_NAN
                self.qdd_prev[:] = 0.0
            if not guarded:
                self.guard.apply(self.terms, q, qd, tau, self.tau_cmd_prev)
        self.tau_prev[:] = tau
        tau_out[:] = tau
        self.counts[status] += 1
        if status is not ControlStatus.SOLVED:
            self.fallbacks += 1
        if self.held_back:
            self.held_back_ticks += 1
        self.last_status = status
        self.last_compute_s = (time.perf_counter_ns() - t0) * 1e-9
        return status

    def _finish_solved(self, x: np.ndarray, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> bool:
        """`_solved_torque`, `_binding_rows` and `guard.apply` of a solved tick in one
        `qp_kernel.solved_tick` call (the same kernels inside). False if τ is not finite
        (then only `tau` was written: the caller falls back and guards)."""
        terms, guard, qp, dist = self.terms, self.guard, self.qp, self.distances
        code = qp_kernel.solved_tick(
            terms.M, terms.h, x, qd, self.dt, tau, self.qdd_prev, self.tau_qp, self.qd_next_qp,
            self.solver.y, qp.r_dist.start, qp.N, qp.C, dist.active, dist.pairs,
            terms.M_inv, terms.g, q, self.tau_cmd_prev, *guard.kernel_limits(),
        )  # fmt: skip
        if code < 0:
            return False
        self.held_back = bool(code & 1)
        self.impact_limited = bool(code & 2)
        guard.velocity_active = bool(code & 4)
        return True

    def _solved_torque(self, x: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> bool:
        """τ = M q̈_0 + h from the solution into `tau`; if finite, also `qdd_prev`, `tau_qp`
        and `qd_next_qp` = q̇ + Δt q̈_0. Returns whether τ is finite."""
        terms = self.terms
        if self.qp.compiled:
            return qp_kernel.solved_torque(
                terms.M, terms.h, x, qd, self.dt, tau, self.qdd_prev, self.tau_qp, self.qd_next_qp
            )
        qdd0 = x[:NV]
        np.dot(terms.M, qdd0, out=tau)
        tau += terms.h
        if not np.isfinite(tau).all():
            return False
        self.qdd_prev[:] = qdd0
        self.tau_qp[:] = tau
        np.multiply(qdd0, self.dt, out=self.qd_next_qp)
        self.qd_next_qp += qd
        return True

    def _binding_rows(self) -> None:
        """`held_back` / `impact_limited` from the duals of the active distance rows (a
        binding lower bound has a negative multiplier in OSQP's convention)."""
        dist = self.distances
        if self.qp.compiled:
            code = qp_kernel.binding_rows(
                self.solver.y, self.qp.r_dist.start, self.qp.N, self.qp.C, dist.active, dist.pairs
            )
            self.held_back = bool(code & 1)
            self.impact_limited = bool(code & 2)
            return
        if not dist.active.any():
            return
        y = self.solver.y[self.qp.r_dist].reshape(self.qp.N, self.qp.C)
        binding = (y < -1e-6).any(axis=0) & dist.active
        self.held_back = bool(binding[: dist.pairs].any())
        self.impact_limited = bool(binding[dist.pairs])

    def _fallback(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> None:
        """Safe law (terms and impedance already updated at this state):

        τ = h + Jᵀ(−F_clipped) + M N q̈_post + M q̈_limits,

        i.e. the clipped Cartesian impedance with bias compensation, plus the null-space
        posture (critically damped) and a stiff spring pushing back inside the margin
        (`fallback_limit_stiffness`/`_damping`), then the joint acceleration bounded so
        that the next velocity stays within the QP's velocity bound (braking speed near
        the position bounds included)."""
        terms, imp, qp, p = self.terms, self.impedance, self.qp, self.params
        np.dot(terms.J_world_ee.T, imp.F_clipped, out=tau)
        tau *= -1.0
        tau += terms.h
        acc = self._qdd_fallback
        np.dot(qp.N_null, qp.a_post, out=acc)
        over = np.minimum(q - p.q_min, 0.0) + np.maximum(q - p.q_max, 0.0)
        active = over != 0.0
        if active.any():
            acc -= active * (p.fallback_limit_stiffness * over + p.fallback_limit_damping * qd)
        tau += terms.M @ acc
        self._fallback_velocity.limit_velocity(terms, q, qd, tau)

    # ------------------------------------------------------------------ reporting
    def stats(self) -> dict[str, float | int | bool]:
        """Counters for status lines and benchmarks."""
        out: dict[str, float | int | bool] = {s.value: self.counts[s] for s in _STATUSES}
        out["fallbacks"] = self.fallbacks
        out["last_build_us"] = self.last_build_s * 1e6
        out["last_solve_us"] = self.last_solve_s * 1e6
        out["last_iterations"] = self.last_iterations
        out["held_back"] = self.held_back
        out["held_back_ticks"] = self.held_back_ticks
        out["impact_limited"] = self.impact_limited
        out["min_distance_m"] = float(self.distances.min_distance)
        return out
