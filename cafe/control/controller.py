"""`ArmController`: the per-arm MPC impedance controller the service calls every tick.

    status = controller.compute(q, qd, T_world_target, tau_out)

writes the total joint torque (gravity and bias included) [Nm] into `tau_out`. Pipeline:
pinocchio terms → impedance model → QP build (values only) → OSQP solve (warm start, time
limit) → τ = M q̈_0 + h. On any non-solved OSQP status, time-limit hit or non-finite
number, the fallback law runs instead (clipped Cartesian impedance + bias + null-space
posture with damping + joint-limit springs) and is counted. Whatever produced it, the
torque is finally clipped to the torque-rate and torque limits, so `tau_out` always
respects them and is always finite.
"""

from __future__ import annotations

import enum
import time

import numpy as np
import pinocchio as pin

from cafe.config.models import CafeConfig
from cafe.control.errors import ControlSetupError
from cafe.control.impedance import ImpedanceModel
from cafe.control.qp import MpcParams, MpcQP
from cafe.control.solver import OSQP_SOLVED, OSQP_TIME_LIMIT_REACHED, QPSolver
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


class ArmController:
    """MPC impedance controller of one arm (`side`), in the world frame.

    Uses `cfg.control`, `cfg.robot.limits` and `cfg.robot.arms[side].home_q`. `model` is
    the 7-DoF arm model in the world frame (`cafe.robot.panda.load_arm_model`).

    Statistics: `fallbacks` (every non-SOLVED tick), `counts[status]`, `last_status`,
    `last_build_s` (pinocchio terms + impedance + QP build [s]), `last_solve_s` (OSQP
    update + solve [s]), `last_compute_s` (the whole `compute` [s]), `last_iterations`,
    `last_osqp_status` (all wall clock, of the last tick).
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
        """Control period [s]."""
        self.tau_max = np.asarray(lim.tau_max, dtype=float)
        """Torque limit [Nm]."""
        self._neg_tau_max = -self.tau_max
        self.tau_rate_max = float(lim.tau_rate_max)
        """Torque-rate limit [Nm/s]."""
        self.q_lo = model.lowerPositionLimit.copy()
        self.q_hi = model.upperPositionLimit.copy()
        margin = float(lim.q_margin)
        if np.any(self.q_hi - self.q_lo <= 2 * margin):
            raise ControlSetupError("q_margin leaves no room between the joint limits")
        self.q_home = np.asarray(cfg.robot.arms[side].home_q, dtype=float)
        self.params = MpcParams(
            horizon=cc.horizon,
            dt_control=self.dt,
            dt=cc.horizon_dt,
            q_min=self.q_lo + margin,
            q_max=self.q_hi - margin,
            qd_max=np.asarray(lim.qd_max, dtype=float),
            tau_max=self.tau_max,
            tau_rate_max=self.tau_rate_max,
            q_home=self.q_home,
            qdd_brake=np.asarray(cc.brake_acceleration, dtype=float),
            posture_stiffness=cc.posture_stiffness,
            w_translation=cc.weight_translation,
            w_rotation=cc.weight_rotation,
            w_posture=cc.posture_weight,
            w_smooth=cc.smoothness_weight,
            w_slack_velocity=cc.slack_weight_velocity,
            w_slack_position=cc.slack_weight_position,
        )
        self.terms = ModelTerms(model)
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
        """Last commanded torque [Nm]."""
        self.qdd_prev = np.zeros(NV)
        """Last planned joint acceleration q̈_0 [rad/s²]."""
        self._q_last = self.q_home.copy()
        self._initialised = False

        # Build once at home so that OSQP's scaling sees representative data.
        target = self._home_target()
        self._prepare(self.q_home, np.zeros(NV), target.translation, target.rotation)
        self.solver = QPSolver(
            self.qp,
            time_limit=cc.time_limit,
            eps_abs=cc.eps_abs,
            eps_rel=cc.eps_rel,
            max_iter=cc.max_iter,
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

        # Fallback scratch.
        self._tau = np.zeros(NV)
        self._tmp7 = np.zeros(NV)

    # ------------------------------------------------------------------ helpers
    def _home_target(self) -> pin.SE3:
        self.terms.update(self.q_home, np.zeros(NV))
        return pin.SE3(self.terms.R_world_ee.copy(), self.terms.p_world_ee.copy())

    def _prepare(self, q, qd, p_world_target, R_world_target) -> None:
        self.terms.update(q, qd)
        self.impedance.update(self.terms, p_world_target, R_world_target)
        self.qp.build(self.terms, self.impedance, q, qd, self.tau_prev, self.qdd_prev)

    def reset(self, q: np.ndarray) -> None:
        """Start (again) from rest at `q` [rad]: τ_prev = g(q), no acceleration history,
        OSQP warm start cleared. Statistics are kept."""
        q = np.asarray(q, dtype=float)
        if q.shape != (NV,) or not np.all(np.isfinite(q)):
            raise ControlSetupError(f"reset needs 7 finite joint positions, got {q!r}")
        g = self.terms.gravity(q)
        np.clip(g, -self.tau_max, self.tau_max, out=self.tau_prev)
        self.qdd_prev[:] = 0.0
        self._q_last[:] = q
        self.solver.warm_start()
        self._initialised = True

    # ------------------------------------------------------------------ hot path
    def compute(
        self, q: np.ndarray, qd: np.ndarray, T_world_target: pin.SE3, tau_out: np.ndarray
    ) -> ControlStatus:
        """One control tick at the measured (q [rad], q̇ [rad/s]) towards `T_world_target`
        (TCP pose in the world frame). Writes the total torque [Nm] into `tau_out`."""
        t0 = time.perf_counter_ns()
        if not self._initialised:
            self.reset(q if np.all(np.isfinite(q)) else self.q_home)
        tau = self._tau
        p_t = T_world_target.translation
        R_t = T_world_target.rotation
        if not (
            np.isfinite(q).all()
            and np.isfinite(qd).all()
            and np.isfinite(p_t).all()
            and np.isfinite(R_t).all()
        ):
            # Nothing trustworthy to compute from: hold the last torque.
            tau[:] = self.tau_prev
            status = ControlStatus.FALLBACK_NAN
            self.last_build_s = 0.0
            self.last_solve_s = 0.0
        else:
            self._q_last[:] = q
            t1 = time.perf_counter_ns()
            self._prepare(q, qd, p_t, R_t)
            t2 = time.perf_counter_ns()
            osqp_status = self.solver.solve()
            t3 = time.perf_counter_ns()
            self.last_build_s = (t2 - t1) * 1e-9
            self.last_solve_s = (t3 - t2) * 1e-9
            self.last_osqp_status = osqp_status
            self.last_iterations = self.solver.iterations
            x = self.solver.x
            if osqp_status == OSQP_SOLVED:
                qdd0 = x[:NV]
                np.dot(self.terms.M, qdd0, out=tau)
                tau += self.terms.h
                if np.isfinite(tau).all():
                    status = ControlStatus.SOLVED
                    self.qdd_prev[:] = qdd0
                else:
                    status = ControlStatus.FALLBACK_NAN
                    self.solver.warm_start()
            elif osqp_status == OSQP_TIME_LIMIT_REACHED:
                status = ControlStatus.FALLBACK_TIME
            else:
                status = ControlStatus.FALLBACK_STATUS
                if not np.isfinite(x).all():
                    self.solver.warm_start()
            if status is not ControlStatus.SOLVED:
                self._fallback(q, qd, tau)
                if not np.isfinite(tau).all():
                    tau[:] = self.tau_prev
                    status = ControlStatus.FALLBACK_NAN
                self.qdd_prev[:] = 0.0
        self._clip_and_store(tau)
        tau_out[:] = tau
        self.counts[status] += 1
        if status is not ControlStatus.SOLVED:
            self.fallbacks += 1
        self.last_status = status
        self.last_compute_s = (time.perf_counter_ns() - t0) * 1e-9
        return status

    def _clip_and_store(self, tau: np.ndarray) -> None:
        """Clip to |τ − τ_prev| ≤ τ̇_max dt, then |τ| ≤ τ_max; remember as τ_prev."""
        prev, lim, tmp = self.tau_prev, self.tau_max, self._tmp7
        step = self.tau_rate_max * self.dt
        # minimum/maximum with `out`: np.clip's dispatch costs several µs per call.
        np.add(prev, step, out=tmp)
        np.minimum(tau, tmp, out=tau)
        np.subtract(prev, step, out=tmp)
        np.maximum(tau, tmp, out=tau)
        np.minimum(tau, lim, out=tau)
        np.maximum(tau, self._neg_tau_max, out=tau)
        prev[:] = tau

    def _fallback(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> None:
        """Safe law (terms and impedance already updated at this state):

        τ = h + Jᵀ(−F_clipped) + M N (q̈_post) + joint-limit springs,

        i.e. the clipped Cartesian impedance with bias compensation, plus the null-space
        posture (critically damped) and a stiff spring pushing back inside the margin."""
        terms, imp, qp = self.terms, self.impedance, self.qp
        np.dot(terms.J_world_ee.T, imp.F_clipped, out=tau)
        tau *= -1.0
        tau += terms.h
        np.dot(qp.N_null, qp.a_post, out=self._tmp7)
        tau += terms.M @ self._tmp7
        p = self.params
        over = np.minimum(q - p.q_min, 0.0) + np.maximum(q - p.q_max, 0.0)
        # 400 1/s² spring, critically damped on the offending joints only, inertia-scaled.
        active = over != 0.0
        if active.any():
            diag = np.diag(terms.M)
            tau -= active * diag * (400.0 * over + 40.0 * qd)

    # ------------------------------------------------------------------ reporting
    def stats(self) -> dict[str, float | int]:
        """Counters for status lines and benchmarks."""
        out: dict[str, float | int] = {s.value: self.counts[s] for s in _STATUSES}
        out["fallbacks"] = self.fallbacks
        out["last_build_us"] = self.last_build_s * 1e6
        out["last_solve_us"] = self.last_solve_s * 1e6
        out["last_iterations"] = self.last_iterations
        return out
