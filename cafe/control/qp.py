"""The MPC impedance QP of one arm: structure built once, values rebuilt every tick.

Decision variables (n = 21 N), N = horizon:

    x = [ q̈_0 … q̈_{N-1} | σ_v,1 … σ_v,N | σ_q,1 … σ_q,N ]          [rad/s², rad/s, rad]

joint accelerations held over step k (duration dt_0 = control period, dt_k = horizon_dt
for k ≥ 1), and velocity / position slacks of the predicted states 1..N. Prediction (M, h,
J, J̇q̇ frozen at the current state, double integrator):

    q̇_k = q̇ + Σ_{j<k} dt_j q̈_j ,   q_k = q + t_k q̇ + Σ_{j<k} dt_j (t_k − t_j − dt_j/2) q̈_j

Cost (½ xᵀ P x + qᵀ x), per step k = 0..N-1:

    ½‖J q̈_k + J̇q̇ − ẍ_des,k‖²_W      ẍ_des,k = −Λ⁻¹ (K_s e_k + D_s ẋ_k)  (impedance at the
                                       predicted state, e_k = e + J (q_k − q), ẋ_k = J q̇_k)
  + ½ w_p ‖N (q̈_k − q̈_post)‖²       null-space posture, N = I − J⁺J, q̈_post = K_p(q_home − q)
                                       − 2√K_p q̇
  + ½ w_s ‖q̈_k − q̈_{k−1}‖²          smoothness (q̈_{−1} = the previously applied q̈)
  + ½ w_r ‖q̈_k‖²                    regularisation
  + ½ w_v ‖σ_v‖² + ½ w_q ‖σ_q‖²     soft velocity / position limits

Constraints (rows, m = 28 N − 7):

    q_min + margin ≤ q_k − σ_q,k ≤ q_max − margin        k = 1..N      (soft position)
    v_lo,k ≤ q̇_k − σ_v,k ≤ v_hi,k                         k = 1..N      (soft velocity)
    −τ_max ≤ M q̈_k + h ≤ τ_max                            k = 0..N-1    (torque)
    |M q̈_0 + h − τ_prev| ≤ τ̇_max dt_0                                    (torque rate, row 0)
    |M (q̈_k − q̈_{k−1})| ≤ τ̇_max dt_{k−1}                  k = 1..N-1    (torque rate)

with v_hi,k = min(q̇_max, √(2 q̈_brake (q_max − margin − q̄_k))) (and v_lo,k mirrored),
q̄_k = q + t_k q̇: the velocity limit tightened near a position bound so that the arm can
still brake in time beyond the short horizon (signed root: beyond the bound it must move
back). The hard rows are always feasible (hold τ_prev), the rest is soft: the QP never becomes
infeasible. `P` (upper triangle) and `A` keep one sparsity pattern for the life of the
object; `build()` rewrites the value arrays `Px`, `Ax`, `q`, `l`, `u` in place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dposv

from cafe.control.impedance import ImpedanceModel
from cafe.control.terms import NV, ModelTerms


@dataclass(frozen=True)
class MpcParams:
    """Everything constant about one arm's QP."""

    horizon: int
    """N, number of steps."""
    dt_control: float
    """Duration of step 0: the control period [s]."""
    dt: float
    """Duration of steps 1..N-1 [s]."""
    q_min: np.ndarray
    """Lower position bound, margin included [rad]."""
    q_max: np.ndarray
    """Upper position bound, margin included [rad]."""
    qd_max: np.ndarray
    """Velocity bound [rad/s]."""
    tau_max: np.ndarray
    """Torque bound [Nm]."""
    tau_rate_max: float
    """Torque-rate bound [Nm/s]."""
    q_home: np.ndarray
    """Posture held in the null space [rad]."""
    qdd_brake: np.ndarray
    """Deceleration assumed available near a position bound [rad/s²]: the velocity bound
    tightens to √(2 q̈_brake d) at a distance d from it."""
    posture_stiffness: float
    """K_p of the posture task [1/s²]."""
    w_translation: float = 1.0
    w_rotation: float = 0.01
    w_posture: float = 1.0
    w_smooth: float = 1e-5
    w_reg: float = 1e-6
    w_slack_velocity: float = 1e4
    w_slack_position: float = 1e5
    null_damping: float = 1e-2
    """Damping λ of the pseudo-inverse J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹ in the null-space projector."""

    @property
    def n(self) -> int:
        return 3 * NV * self.horizon

    @property
    def m(self) -> int:
        return 4 * NV * self.horizon - NV


def _triangular_coefficients(p: MpcParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t_k (k = 0..N), α[k, j] and β[k, j] (k = 0..N, j = 0..N-1) of the prediction."""
    N = p.horizon
    dts = np.full(N, p.dt)
    dts[0] = p.dt_control
    t = np.concatenate([[0.0], np.cumsum(dts)])
    alpha = np.zeros((N + 1, N))
    beta = np.zeros((N + 1, N))
    for k in range(N + 1):
        for j in range(min(k, N)):
            alpha[k, j] = dts[j] * (t[k] - t[j] - 0.5 * dts[j])
            beta[k, j] = dts[j]
    return t, alpha, beta


class MpcQP:
    """Builder of one arm's QP (`P`, `q`, `A`, `l`, `u`) with a fixed sparsity pattern.

    `P_csc()` / `A_csc()` give the matrices for the solver's set-up; afterwards only the
    value arrays `Px`, `Ax` (CSC data, pattern fixed), `q`, `l`, `u` change. Slices: `ia`
    (accelerations), `isv`, `isq` (slacks) of x; `r_pos`, `r_vel`, `r_tau`, `r_rate` of
    the rows.
    """

    def __init__(self, params: MpcParams) -> None:
        p = self.params = params
        N = p.horizon
        if N < 1:
            from cafe.control.errors import ControlSetupError

            raise ControlSetupError(f"horizon must be ≥ 1, got {N}")
        na = NV * N
        self.N = N
        self.na = na
        self.n, self.m = p.n, p.m
        n, m = self.n, self.m
        self.ia = slice(0, na)
        self.isv = slice(na, 2 * na)
        self.isq = slice(2 * na, 3 * na)
        self.r_pos = slice(0, na)
        self.r_vel = slice(na, 2 * na)
        self.r_tau = slice(2 * na, 3 * na)
        self.r_rate = slice(3 * na, 4 * na - NV)
        self.t, self.alpha, self.beta = _triangular_coefficients(p)
        self.dts = np.diff(self.t)

        # ---- sparsity pattern and constant values, assembled densely once ---------------
        # P: dense upper triangle on the accelerations, diagonal on the slacks.
        P_mask = np.zeros((n, n), dtype=bool)
        P_mask[:na, :na] = np.triu(np.ones((na, na), dtype=bool))
        P_mask[na:, na:] = np.eye(n - na, dtype=bool)
        P_init = np.zeros((n, n))
        P_init[na:, na:] = np.diag(
            np.concatenate([np.full(na, p.w_slack_velocity), np.full(na, p.w_slack_position)])
        )
        # A: prediction rows (constant), torque rows (M blocks), rate rows (±M blocks).
        # Block-code array: 0 = constant, 1 = +M entry, 2 = −M entry; src = entry of M.
        A_mask = np.zeros((m, n), dtype=bool)
        A_init = np.zeros((m, n))
        A_code = np.zeros((m, n), dtype=np.int64)
        A_src = np.zeros((m, n), dtype=np.int64)
        blk = np.arange(NV * NV).reshape(NV, NV)
        for k in range(1, N + 1):
            rp, rv = (k - 1) * NV, na + (k - 1) * NV
            for j in range(k):
                for i in range(NV):
                    A_init[rp + i, j * NV + i] = self.alpha[k, j]
                    A_init[rv + i, j * NV + i] = self.beta[k, j]
            for i in range(NV):
                A_init[rp + i, 2 * na + (k - 1) * NV + i] = -1.0
                A_init[rv + i, na + (k - 1) * NV + i] = -1.0
        A_mask[:] = A_init != 0.0

        def put(r0: int, c0: int, code: int) -> None:
            A_mask[r0 : r0 + NV, c0 : c0 + NV] = True
            A_code[r0 : r0 + NV, c0 : c0 + NV] = code
            A_src[r0 : r0 + NV, c0 : c0 + NV] = blk

        for k in range(N):
            put(2 * na + k * NV, k * NV, 1)
        for k in range(1, N):
            put(3 * na + (k - 1) * NV, k * NV, 1)
            put(3 * na + (k - 1) * NV, (k - 1) * NV, 2)

        self._P_rows, self._P_cols = self._csc_order(P_mask)
        self._A_rows, self._A_cols = self._csc_order(A_mask)
        self.Px = P_init[self._P_rows, self._P_cols].copy()
        """CSC values of P (upper triangle), fixed pattern."""
        self.Ax = A_init[self._A_rows, self._A_cols].copy()
        """CSC values of A, fixed pattern."""
        # P entries of the acceleration block come first in CSC order (columns 0..na-1).
        self._n_aa = na * (na + 1) // 2
        self._P_aa_flat = self._P_rows[: self._n_aa] * na + self._P_cols[: self._n_aa]
        # A entries that take M values: positions in Ax and sources in [M.ravel(), -M.ravel()].
        code = A_code[self._A_rows, self._A_cols]
        src = A_src[self._A_rows, self._A_cols]
        self._A_M_pos = np.flatnonzero(code > 0)
        self._A_M_src = src[self._A_M_pos] + np.where(code[self._A_M_pos] == 2, NV * NV, 0)
        self._M_pm = np.zeros(2 * NV * NV)

        self.q = np.zeros(n)
        """Linear cost."""
        self.l = np.zeros(m)
        """Lower bounds of the rows."""
        self.u = np.zeros(m)
        """Upper bounds of the rows."""
        rate = p.tau_rate_max * self.dts[:-1]  # rows k = 1..N-1 bound |τ_k − τ_{k−1}|
        self.l[self.r_rate] = -np.repeat(rate, NV)
        self.u[self.r_rate] = np.repeat(rate, NV)

        # ---- per-tick scratch ----------------------------------------------------------
        self._w = np.tile(np.array([p.w_translation] * 3 + [p.w_rotation] * 3), N)
        self.G = np.zeros((6 * N, na))
        """Tracking residual r = G q̈ + c over the horizon (6 rows per step)."""
        self._G4 = self.G.reshape(N, 6, N, NV)
        self._Gw = np.zeros((6 * N, na))
        self.c = np.zeros(6 * N)
        self._c2 = self.c.reshape(N, 6)
        self._P_aa = np.zeros((na, na))
        self._P4 = self._P_aa.reshape(N, NV, N, NV)
        self._alpha4 = self.alpha[:N, None, :, None].copy()
        self._beta4 = self.beta[:N, None, :, None].copy()
        self._tmp4 = np.zeros((N, 6, N, NV))
        self._ar = np.arange(N)
        # Smoothness + regularisation: constant part of P_aa.
        S = np.zeros((N, N))
        for k in range(N):
            S[k, k] = p.w_reg + (2.0 * p.w_smooth if k < N - 1 else p.w_smooth)
            if k + 1 < N:
                S[k, k + 1] = S[k + 1, k] = -p.w_smooth
        self._P_const = np.kron(S, np.eye(NV))
        self._eye = np.eye(NV)
        self._t1 = self.t[1:, None].copy()
        self._tN = self.t[:N, None].copy()
        self._drift = np.zeros((N, NV))
        self._two_brake = 2.0 * np.asarray(p.qdd_brake, dtype=float)
        self._lo_pos = self.l[self.r_pos].reshape(N, NV)
        self._hi_pos = self.u[self.r_pos].reshape(N, NV)
        self._lo_vel = self.l[self.r_vel].reshape(N, NV)
        self._hi_vel = self.u[self.r_vel].reshape(N, NV)
        self._lo_tau = self.l[self.r_tau].reshape(N, NV)
        self._hi_tau = self.u[self.r_tau].reshape(N, NV)
        self._qa2 = self.q[:na].reshape(N, NV)
        self.a_post = np.zeros(NV)
        """Posture acceleration target of the last build [rad/s²]."""
        self.N_null = np.zeros((NV, NV))
        """Null-space projector I − J⁺J of the last build."""

    @staticmethod
    def _csc_order(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices of the True entries of `mask`, in CSC order (column by
        column, rows ascending)."""
        cols, rows = np.nonzero(mask.T)
        return rows, cols

    @staticmethod
    def _csc(values, rows, cols, shape) -> sp.csc_matrix:
        indptr = np.searchsorted(cols, np.arange(shape[1] + 1)).astype(np.int64)
        return sp.csc_matrix((values.copy(), rows.copy(), indptr), shape=shape)

    def P_csc(self) -> sp.csc_matrix:
        """P (upper triangle) with the fixed pattern and the current values."""
        return self._csc(self.Px, self._P_rows, self._P_cols, (self.n, self.n))

    def A_csc(self) -> sp.csc_matrix:
        """A with the fixed pattern and the current values."""
        return self._csc(self.Ax, self._A_rows, self._A_cols, (self.m, self.n))

    def _braking_speed(self, distance: np.ndarray, out: np.ndarray) -> None:
        """out = sign(d) √(2 q̈_brake |d|) [rad/s] for the signed distances d [rad] to a
        position bound: the fastest approach that can still stop at it."""
        np.abs(distance, out=out)
        out *= self._two_brake
        np.sqrt(out, out=out)
        np.copysign(out, distance, out=out)

    def build(
        self,
        terms: ModelTerms,
        imp: ImpedanceModel,
        q: np.ndarray,
        qd: np.ndarray,
        tau_prev: np.ndarray,
        qdd_prev: np.ndarray,
    ) -> None:
        """Rewrite `Px`, `q`, `Ax`, `l`, `u` for the current state.

        `terms` and `imp` must already be updated at (q [rad], q̇ [rad/s]) and the target;
        `tau_prev` is the last commanded torque [Nm] (within ±τ_max), `qdd_prev` the last
        applied joint acceleration [rad/s²].
        """
        p = self.params
        J = terms.J_world_ee
        M = terms.M
        B = imp.B
        v = terms.v_world_ee
        ar = self._ar

        # ---- tracking residual r_k = Σ_j G_kj q̈_j + c_k --------------------------------
        BKs = B @ imp.Ks
        BDs = B @ imp.Ds
        G4 = self._G4
        np.multiply(self._alpha4, (BKs @ J)[None, :, None, :], out=G4)
        np.multiply(self._beta4, (BDs @ J)[None, :, None, :], out=self._tmp4)
        G4 += self._tmp4
        G4[ar, :, ar, :] = J
        c0 = terms.a_world_ee_bias + BKs @ imp.e + BDs @ v
        np.multiply(self._tN, BKs @ v, out=self._c2)
        self._c2 += c0
        np.multiply(self.G, self._w[:, None], out=self._Gw)
        P_aa = self._P_aa
        np.dot(self.G.T, self._Gw, out=P_aa)
        P_aa += self._P_const
        qa = self.q[: self.na]
        np.dot(self._Gw.T, self.c, out=qa)

        # ---- null-space posture ----------------------------------------------------------
        JJt = J @ J.T
        JJt.flat[::7] += p.null_damping**2
        Nn = self.N_null
        # J⁺ᵀ = (JJᵀ + λ²I)⁻¹ J by Cholesky (LAPACK directly: ~4x cheaper than numpy's solve).
        _, Jpt, info = dposv(JJt, J)
        if info != 0:  # pragma: no cover - JJᵀ + λ²I is positive definite
            Jpt = np.linalg.solve(JJt, J)
        np.dot(Jpt.T, J, out=Nn)
        np.subtract(self._eye, Nn, out=Nn)
        wNtN = Nn.T @ Nn
        wNtN *= p.w_posture
        kp = p.posture_stiffness
        a_post = self.a_post
        np.subtract(p.q_home, q, out=a_post)
        a_post *= kp
        a_post -= (2.0 * np.sqrt(kp)) * qd
        self._P4[ar, :, ar, :] += wNtN
        self._qa2 -= wNtN @ a_post
        qa[:NV] -= p.w_smooth * qdd_prev
        np.take(P_aa.ravel(), self._P_aa_flat, out=self.Px[: self._n_aa])

        # ---- constraint matrix: torque and torque-rate blocks ---------------------------
        Mpm = self._M_pm
        Mpm[: NV * NV] = M.ravel()
        np.negative(Mpm[: NV * NV], out=Mpm[NV * NV :])
        self.Ax[self._A_M_pos] = Mpm[self._A_M_src]

        # ---- bounds --------------------------------------------------------------------
        drift = self._drift
        np.multiply(self._t1, qd, out=drift)
        drift += q
        np.subtract(p.q_min, drift, out=self._lo_pos)
        np.subtract(p.q_max, drift, out=self._hi_pos)
        # Velocity bounds: the limit, tightened near a position bound to the speed from
        # which `qdd_brake` still stops in time, |q̇| ≤ √(2 q̈_brake d) (d = the distance
        # left at the drifting position; negative beyond it: move back).
        v_hi, v_lo = self._hi_vel, self._lo_vel
        self._braking_speed(self._hi_pos, v_hi)
        np.minimum(v_hi, p.qd_max, out=v_hi)
        self._braking_speed(self._lo_pos, v_lo)
        np.maximum(v_lo, -p.qd_max, out=v_lo)
        np.maximum(v_hi, v_lo, out=v_hi)
        v_hi -= qd
        v_lo -= qd
        h = terms.h
        lo_t, hi_t = self._lo_tau, self._hi_tau
        np.subtract(-p.tau_max, h, out=lo_t[-1])
        np.subtract(p.tau_max, h, out=hi_t[-1])
        lo_t[1:] = lo_t[-1]
        hi_t[1:] = hi_t[-1]
        step = p.tau_rate_max * p.dt_control
        np.maximum(-p.tau_max, tau_prev - step, out=lo_t[0])
        lo_t[0] -= h
        np.minimum(p.tau_max, tau_prev + step, out=hi_t[0])
        hi_t[0] -= h
