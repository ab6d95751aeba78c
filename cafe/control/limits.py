"""Hard limits on what reaches the robot: the guard every command passes last.

A Franka stops (FCI reflex) on any joint-velocity, torque or torque-rate violation, even
for one millisecond, and it checks the torque rate on the gravity-free torque τ − g(q) it
receives, at its own 1 kHz. Every torque a controller produces, by the QP or the fallback
law, therefore ends here (`CommandGuard.apply`):

1. acceleration and velocity: the joint acceleration q̈ = M⁻¹(τ − h) is bounded per
   joint to ±q̈_max (so the torque-rate limit can still undo it within a few ticks) and so
   that the next velocity q̇ + Δt q̈ stays within ±(1 − guard_velocity_margin) q̇_max and within the
   braking speed √(2 q̈_brake d) of the hard position limits (d = distance left to the
   limit minus half the configured margin, at q + Δt q̇) — so the following ticks can
   still stop in time; τ = M q̈ + h again;
2. torque rate: the gravity-free command τc = τ − g(q) moves by at most
   τ̇_max / max(f_control, f_check) per tick (a 500 Hz command held over two 1 kHz cycles
   steps once per two cycles: ≤ 1000 Nm/s · 1 ms);
3. torque: |τ| ≤ τ_max.

Steps 2–3 are one interval per joint (their intersection; if gravity moved the last
command out of the torque box, the torque limit wins). Step 1 can be undone in part by
2–3 when they bind (a torque change is spread over all joints by M⁻¹); the QP and the
fallback law keep velocity themselves, step 1 is the backstop.
"""

from __future__ import annotations

import numpy as np

from cafe.control import qp_kernel
from cafe.control.qp import braking_speed
from cafe.control.terms import NV, ModelTerms


class CommandGuard:
    """The last clamp of one arm's torque (see the module docstring)."""

    def __init__(
        self,
        dt: float,
        q_lo: np.ndarray,
        q_hi: np.ndarray,
        q_margin: float,
        qd_max: np.ndarray,
        velocity_margin: float,
        qdd_brake: np.ndarray,
        tau_max: np.ndarray,
        step_max: float,
        qdd_max: np.ndarray,
    ) -> None:
        self.dt = float(dt)
        """Control period [s]."""
        self.q_lo = np.asarray(q_lo, dtype=float) + 0.5 * q_margin
        """Position bound the velocity step brakes for [rad] (hard limit + margin/2)."""
        self.q_hi = np.asarray(q_hi, dtype=float) - 0.5 * q_margin
        self.qd_bound = (1.0 - velocity_margin) * np.asarray(qd_max, dtype=float)
        """Velocity bound of step 1 [rad/s]."""
        self._two_brake = 2.0 * np.asarray(qdd_brake, dtype=float)
        self.tau_max = np.asarray(tau_max, dtype=float)
        """Torque limit [Nm]."""
        self.qdd_max = np.asarray(qdd_max, dtype=float)
        """Joint acceleration bound [rad/s²] (yields to the velocity bound)."""
        self.step_max = float(step_max)
        """Largest change of the gravity-free command per tick [Nm]."""
        self.velocity_active = False
        """Whether step 1 changed the last command."""
        self._qdd = np.zeros(NV)
        self._d = np.zeros(NV)
        self._v_hi = np.zeros(NV)
        self._v_lo = np.zeros(NV)
        self._lo = np.zeros(NV)
        self._hi = np.zeros(NV)
        self.compiled = qp_kernel.AVAILABLE
        """`apply` runs `qp_kernel.guard_values` (else the numpy methods)."""

    def kernel_limits(self) -> tuple:
        """The guard's limits as `qp_kernel.guard_values` (and `solved_tick`) take them,
        in their order, after the state and `dt`."""
        return (
            self.q_lo,
            self.q_hi,
            self.qd_bound,
            self._two_brake,
            self.qdd_max,
            self.step_max,
            self.tau_max,
        )

    def velocity_bounds(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v_lo, v_hi) [rad/s] the next velocity must stay within (owned arrays)."""
        d = self._d
        np.multiply(qd, self.dt, out=d)
        d += q
        np.subtract(self.q_hi, d, out=d)
        braking_speed(d, self._two_brake, self._v_hi)
        np.minimum(self._v_hi, self.qd_bound, out=self._v_hi)
        np.multiply(qd, self.dt, out=d)
        d += q
        np.subtract(d, self.q_lo, out=d)
        braking_speed(d, self._two_brake, self._v_lo)
        np.negative(self._v_lo, out=self._v_lo)
        np.maximum(self._v_lo, -self.qd_bound, out=self._v_lo)
        np.maximum(self._v_hi, self._v_lo, out=self._v_hi)
        return self._v_lo, self._v_hi

    def limit_velocity(
        self, terms: ModelTerms, q: np.ndarray, qd: np.ndarray, tau: np.ndarray
    ) -> bool:
        """Step 1 in place on `tau` [Nm]; True if it changed it."""
        v_lo, v_hi = self.velocity_bounds(q, qd)
        qdd = self._qdd
        np.subtract(tau, terms.h, out=qdd)
        qdd[:] = terms.M_inv @ qdd
        lo = (v_lo - qd) / self.dt
        hi = (v_hi - qd) / self.dt
        # Acceleration bound inside the velocity box (the velocity box wins a conflict).
        lo_a = np.minimum(np.maximum(-self.qdd_max, lo), hi)
        hi_a = np.minimum(np.maximum(self.qdd_max, lo), hi)
        lo, hi = lo_a, hi_a
        if (qdd >= lo).all() and (qdd <= hi).all():
            return False
        np.maximum(qdd, lo, out=qdd)
        np.minimum(qdd, hi, out=qdd)
        np.dot(terms.M, qdd, out=tau)
        tau += terms.h
        return True

    def limit_torque(self, tau: np.ndarray, g: np.ndarray, tau_cmd_prev: np.ndarray) -> None:
        """Steps 2–3 in place on `tau` (total torque [Nm]); `tau_cmd_prev` (the last
        gravity-free command) becomes τ − g."""
        lo, hi = self._lo, self._hi
        np.subtract(tau_cmd_prev, self.step_max, out=lo)
        np.add(tau_cmd_prev, self.step_max, out=hi)
        lo += g
        hi += g
        np.maximum(lo, -self.tau_max, out=lo)
        np.minimum(hi, self.tau_max, out=hi)
        empty = lo > hi
        if empty.any():
            edge = np.where(hi < -self.tau_max + 1e-12, -self.tau_max, self.tau_max)
            lo[empty] = edge[empty]
            hi[empty] = edge[empty]
        np.maximum(tau, lo, out=tau)
        np.minimum(tau, hi, out=tau)
        np.subtract(tau, g, out=tau_cmd_prev)

    def apply(
        self,
        terms: ModelTerms,
        q: np.ndarray,
        qd: np.ndarray,
        tau: np.ndarray,
        tau_cmd_prev: np.ndarray,
    ) -> None:
        """All three steps on `tau` [Nm], at the state `terms` was updated at."""
        if self.compiled:
            self.velocity_active = qp_kernel.guard_values(
                terms.M,
                terms.M_inv,
                terms.h,
                terms.g,
                q,
                qd,
                tau,
                tau_cmd_prev,
                self.dt,
                *self.kernel_limits(),
            )
            return
        self.velocity_active = self.limit_velocity(terms, q, qd, tau)
        self.limit_torque(tau, terms.g, tau_cmd_prev)
