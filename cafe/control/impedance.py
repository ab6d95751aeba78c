"""The Cartesian impedance model the end effector should follow (world frame).

    Λ_d ẍ + D ẋ + K e = 0,   e = [p_world_ee − p_world_target ; log3(R_world_ee R_world_target^T)]

K is the configured stiffness, D the critical ("factorization design") damping
D = 2ζ K^½ S^-½ K^½ with S = K^½ Λ_d⁻¹ K^½, and the impedance inertia Λ_d comes from the
arm itself: Λ⁻¹ = J M⁻¹ J^T (the inverse operational-space inertia at the TCP).

- `decoupled=True` (default): Λ_d⁻¹ keeps only the translational and rotational diagonal
  blocks of Λ⁻¹. A force then only accelerates the TCP, a torque only turns it: a 10 cm
  step barely tilts the gripper and a 30° turn barely moves the TCP.
- `decoupled=False`: Λ_d = Λ, the classic Cartesian impedance τ = Jᵀ(−K e − D ẋ) + h; a
  pure torque at the TCP also pushes it sideways (several cm for a 30° step).

With the target's motion fed forward (twist ẋ_t, acceleration ẍ_t, world axes; zero when
unknown) the model is Λ_d (ẍ − ẍ_t) + D (ẋ − ẋ_t) + K e = 0: the error rate ė = ẋ − ẋ_t
is damped, not the absolute speed, so a moving target is followed instead of trailed.

The spring-damper wrench F = K e + D ė is clipped (its translational part to
`contact_force_max`, its rotational part to `contact_torque_max`) and ẍ_des = ẍ_t − Λ_d⁻¹ F_clipped.
In a static contact the arm then exerts W = Λ Λ_d⁻¹ F_clipped: exactly F_clipped with the
natural inertia; with the decoupled one exactly F_clipped's force when the contact
transmits no torque, and a few per cent more when it does (the finger pads flat on a
table). The clip is a per-part scale s ∈ (0, 1] on K and D, computed at the current state
and held over the MPC horizon, so that the predicted impedance stays linear in the QP's
decision variables.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dsyevd

from cafe.control import qp_kernel
from cafe.control.terms import ModelTerms


class ImpedanceModel:
    """Stiffness, damping and the (clipped) impedance law; updated in place every tick."""

    def __init__(
        self,
        stiffness_translation: np.ndarray,
        stiffness_rotation: np.ndarray,
        damping_ratio: float,
        force_max: float,
        torque_max: float,
        eig_floor: float = 1.0,
        decoupled: bool = True,
    ) -> None:
        k = np.concatenate([np.asarray(stiffness_translation), np.asarray(stiffness_rotation)])
        self.K = np.diag(k)
        """Stiffness [N/m | Nm/rad], world axes."""
        self._k_sqrt = np.sqrt(k)
        self._kk = np.outer(self._k_sqrt, self._k_sqrt)
        self.zeta = float(damping_ratio)
        self.force_max = float(force_max)
        """Bound on the translational part of F [N]."""
        self.torque_max = float(torque_max)
        """Bound on the rotational part of F [Nm]."""
        self.eig_floor = float(eig_floor)
        """Floor on the eigenvalues of S [1/s²] (near singularities Λ⁻¹ loses rank)."""
        self.decoupled = bool(decoupled)
        """Use only the diagonal blocks of Λ⁻¹ (see the module docstring)."""
        self.e = np.zeros(6)
        """Pose error [m | rad], world axes."""
        self.B = np.zeros((6, 6))
        """Λ_d⁻¹: J M⁻¹ J^T, or its translational/rotational diagonal blocks when decoupled
        [1/kg | 1/(kg m²)]."""
        self.D = np.zeros((6, 6))
        """Damping [N s/m | Nm s/rad]."""
        self.F = np.zeros(6)
        """Unclipped spring-damper wrench K e + D ė [N | Nm] (the arm pushes with −F)."""
        self.twist_target = np.zeros(6)
        """Target twist ẋ_t fed forward [m/s | rad/s], world axes."""
        self.a_target = np.zeros(6)
        """Target acceleration ẍ_t fed forward [m/s² | rad/s²], world axes."""
        self.e_rate = np.zeros(6)
        """Error rate ė = ẋ − ẋ_t [m/s | rad/s]."""
        self.scale = np.ones(6)
        """Clip scale per row (s_t on rows 0..2, s_r on rows 3..5)."""
        self.Ks = np.zeros((6, 6))
        """diag(scale) K."""
        self.Ds = np.zeros((6, 6))
        """diag(scale) D."""
        self.F_clipped = np.zeros(6)
        """diag(scale) F [N | Nm]."""
        self._tmp6 = np.zeros((6, 6))
        self._p_target = np.zeros(3)
        self._R_target = np.eye(3)
        self._tmp67 = np.zeros((6, 7))
        self._k_diag = k.astype(float).copy()
        self.compiled = qp_kernel.AVAILABLE
        """The pose error, Λ_d⁻¹, D and the clipped wrench by `qp_kernel.impedance_values`
        (else numpy and `pin.log3`)."""

    def update(
        self,
        terms: ModelTerms,
        p_world_target: np.ndarray,
        R_world_target: np.ndarray,
        twist_target: np.ndarray | None = None,
    ):
        """Errors, Λ_d⁻¹, damping and the clipped wrench at the state stored in `terms`;
        `twist_target` [m/s | rad/s] (world axes) is fed forward (None: a still target)."""
        e = self.e
        if self.compiled:
            if twist_target is None:
                self.twist_target[:] = 0.0
            else:
                self.twist_target[:] = twist_target
            p_t, R_t = self._p_target, self._R_target
            p_t[:] = p_world_target  # owned float64 copies: one compiled signature
            R_t[:] = R_world_target
            qp_kernel.impedance_values(  # the rotation error too (`rotation_error`)
                terms.v_world_ee,
                self.twist_target,
                terms.p_world_ee,
                p_t,
                terms.R_world_ee,
                R_t,
                terms.J_world_ee,
                terms.M_inv,
                self._kk,
                self._k_diag,
                self.zeta,
                self.eig_floor,
                self.decoupled,
                self.force_max,
                self.torque_max,
                e,
                self.e_rate,
                self.B,
                self.D,
                self.F,
                self.scale,
                self.Ks,
                self.Ds,
                self.F_clipped,
            )
            return
        e[3:] = pin.log3(terms.R_world_ee @ R_world_target.T)
        if twist_target is None:
            self.twist_target[:] = 0.0
        else:
            self.twist_target[:] = twist_target
        np.subtract(terms.v_world_ee, self.twist_target, out=self.e_rate)
        np.subtract(terms.p_world_ee, p_world_target, out=e[:3])
        # B = J M⁻¹ J^T
        np.dot(terms.J_world_ee, terms.M_inv, out=self._tmp67)
        np.dot(self._tmp67, terms.J_world_ee.T, out=self.B)
        self.B += self.B.T
        self.B *= 0.5
        if self.decoupled:
            self.B[:3, 3:] = 0.0
            self.B[3:, :3] = 0.0
        # D = 2ζ K^½ S^-½ K^½ with S = K^½ B K^½ (eigenvalues floored).
        S = self._tmp6
        np.multiply(self.B, self._kk, out=S)
        # LAPACK directly: numpy's eigh costs 2-3x more on a 6x6 (gufunc set-up).
        w, V, info = dsyevd(S)
        if info != 0:  # pragma: no cover - symmetric 6x6, LAPACK does not fail here
            w, V = np.linalg.eigh(S)
        np.maximum(w, self.eig_floor, out=w)
        np.sqrt(w, out=w)
        np.divide(V, w, out=S)
        np.dot(S, V.T, out=self.D)
        self.D *= self._kk
        self.D *= 2.0 * self.zeta
        # F = K e + D ė, clipped per part.
        F = self.F
        np.dot(self.D, self.e_rate, out=F)
        F += self.K.diagonal() * e
        nf = float(np.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2]))
        nt = float(np.sqrt(F[3] * F[3] + F[4] * F[4] + F[5] * F[5]))
        sc = self.scale
        sc[:3] = 1.0 if nf <= self.force_max else self.force_max / nf
        sc[3:] = 1.0 if nt <= self.torque_max else self.torque_max / nt
        np.multiply(sc[:, None], self.K, out=self.Ks)
        np.multiply(sc[:, None], self.D, out=self.Ds)
        np.multiply(sc, F, out=self.F_clipped)
