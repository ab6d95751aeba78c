"""The MPC impedance QP of one arm: structure built once, values rebuilt every tick.

Decision variables (N = horizon, na = 7 N, C = distance slots):

    x = [ q̈_0 … q̈_{N-1} | σ_v,1 … σ_v,N | σ_q,1 … σ_q,N | σ_d,1 … σ_d,N ]
          [rad/s²]          [rad/s]         [rad]           [m/s] (C per step)

joint accelerations held over step k (duration h_0 = control period, h_k = `dt_horizon`
for k ≥ 1) and the slacks of the soft rows at the predicted states 1..N. Prediction (M, h,
J, J̇q̇ frozen at the current state, double integrator; `_prediction_coefficients`):

    q̇_k = q̇ + Σ_{j<k} β_kj q̈_j ,   q_k = q + t_k q̇ + Σ_{j<k} α_kj q̈_j

Cost ½ xᵀ P x + cᵀ x, one method per term (docs/control.md table):

  `_cost_tracking`    ½ Σ_k ‖J q̈_k + J̇q̇ − ẍ_des,k‖²_W,  ẍ_des,k = ẍ_t − Λ_d⁻¹ (K_s e_k + D_s ė_k)
                      with the target predicted over the horizon (e_k = e + J (q_k − q)
                      − t_k ẋ_t, ė_k = J q̇_k − ẋ_t; ẋ_t, ẍ_t the target's feed-forward)
  `_cost_posture`     ½ w_p Σ_k ‖N (q̈_k − q̈_post)‖²,  N = I − J⁺J,
                      q̈_post = K_p (q_home − q) − 2√K_p q̇
  `_cost_smoothness`  ½ w_s Σ_k ‖q̈_k − q̈_{k−1}‖² + ½ w_r ‖q̈‖²  (q̈_{−1} = the last applied q̈)
  slack penalties     ½ w_v ‖σ_v‖² + ½ w_q ‖σ_q‖² + ½ Σ w_d ‖σ_d‖²  (constant, set once)

Constraint families (rows), one method each:

  `_rows_position`   q_min + margin ≤ q_k − σ_q,k ≤ q_max − margin                k = 1..N (soft)
  `_rows_velocity`   v_lo,k ≤ q̇_k − σ_v,k ≤ v_hi,k                                k = 1..N (soft)
  `_rows_torque`     −τ̄ ≤ M q̈_k + h ≤ τ̄                                         k = 0..N-1
                     row 0 also |M q̈_0 + h − g − τc_prev| ≤ s̄  (the gravity-free command a
                     Franka receives, changed by at most s̄ per control tick)
  `_rows_torque_rate` |M (q̈_k − q̈_{k−1})| ≤ (s̄ / h_0) h_{k−1}                   k = 1..N-1
  `_rows_acceleration` min(−q̈_max, q̈_hold) ≤ q̈_k ≤ max(q̈_max, q̈_hold)           k = 0..N-1
                     (q̈_hold = M⁻¹(τc_prev + g − h): holding the last command stays feasible)
  `_rows_distance`   jac_c q̇_k − σ_d,c,k ≥ −v_allow,c,k (collision pairs, table)  k = 1..N (soft)

with the velocity bound v_hi,k = min(q̇̄, √(2 q̈_brake (q_max − margin − q̄_k))) (v_lo,k
mirrored; q̄_k = q + t_k q̇, q̇̄ = (1 − velocity_margin) q̇_max) — the speed from which the
arm can still brake in time before a position bound (signed root: beyond it, move back);
τ̄ = (1 − torque_margin) τ_max and s̄ = (1 − command_step_margin) τ̇_max / max(f, f_check) keep
OSQP's tolerance inside the robot's own limits; the distance rows are described in
`cafe/control/collision.py`. The hard rows are always feasible (hold the command), the rest
is soft. The acceleration rows (Franka's joint acceleration limits) keep the plan where the
torque-rate limit can still undo it: a wrist joint at 12 Nm would need tens of ticks to
stop accelerating, long enough to overshoot any velocity margin. `P` (upper triangle) and
`A` keep one sparsity pattern for the life of the object; `build()` rewrites the value
arrays `Px`, `Ax`, `cost_linear`, `l`, `u` in place.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dposv

from cafe.control import qp_kernel
from cafe.control.errors import ControlSetupError
from cafe.control.impedance import ImpedanceModel
from cafe.control.terms import NV, ModelTerms

INF = 1e30
"""OSQP's infinity (`osqp.constant('OSQP_INFTY')`): a bound at ±INF is absent."""


@dataclass(frozen=True)
class MpcParams:
    """Everything constant about one arm's QP."""

    horizon: int
    """N, number of steps."""
    dt_control: float
    """Duration of step 0: the control period [s]."""
    dt_horizon: float
    """Duration of steps 1..N-1 [s]."""
    q_min: np.ndarray
    """Lower position bound, margin included [rad]."""
    q_max: np.ndarray
    """Upper position bound, margin included [rad]."""
    qd_max: np.ndarray
    """The robot's velocity limit [rad/s] (the QP keeps `velocity_margin` below it)."""
    tau_max: np.ndarray
    """Torque limit [Nm]."""
    qdd_max: np.ndarray
    """Joint acceleration bound of the plan [rad/s²]."""
    command_step_max: float
    """Largest change of the gravity-free command per control tick [Nm]: τ̇_max times
    the longer of the control period and the robot's torque-check period."""
    q_home: np.ndarray
    """Posture held in the null space [rad]."""
    qdd_brake: np.ndarray
    """Deceleration assumed available near a position bound [rad/s²]: the velocity bound
    tightens to √(2 q̈_brake d) at a distance d from it."""
    posture_stiffness: float
    """K_p of the posture task [1/s²]."""
    velocity_margin: float = 0.1
    """Fraction of `qd_max` the soft velocity bound stays below."""
    torque_margin: float = 0.02
    """Fraction of the torque limit kept free for OSQP's tolerance."""
    command_step_margin: float = 0.3
    """Fraction of the command-step limit kept free for OSQP's tolerance."""
    w_translation: float = 1.0
    w_rotation: float = 0.01
    w_posture: float = 1.0
    w_smooth: float = 1e-5
    w_reg: float = 1e-6
    w_slack_velocity: float = 1e4
    w_slack_position: float = 1e5
    w_slack_distance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Penalty per distance slot [(m/s)⁻²]; its length is the number of slots C."""
    null_damping: float = 1e-2
    """Damping λ of the pseudo-inverse J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹ in the null-space projector."""
    fallback_limit_stiffness: float = 400.0
    """Fallback law: spring inside the position margin [1/s²]."""
    fallback_limit_damping: float = 40.0
    """Fallback law: its damping [1/s]."""

    @property
    def slots(self) -> int:
        return int(np.size(self.w_slack_distance))

    @property
    def n(self) -> int:
        return 3 * NV * self.horizon + self.slots * self.horizon

    @property
    def m(self) -> int:
        return 5 * NV * self.horizon - NV + self.slots * self.horizon

    @property
    def qd_bound(self) -> np.ndarray:
        """The QP's velocity bound (1 − velocity_margin) q̇_max [rad/s]."""
        return (1.0 - self.velocity_margin) * np.asarray(self.qd_max, dtype=float)

    @property
    def tau_bound(self) -> np.ndarray:
        """The QP's torque bound (1 − torque_margin) τ_max [Nm]."""
        return (1.0 - self.torque_margin) * np.asarray(self.tau_max, dtype=float)

    @property
    def step_bound(self) -> float:
        """The QP's bound on the change of the gravity-free command per tick [Nm]."""
        return (1.0 - self.command_step_margin) * self.command_step_max


def _prediction_coefficients(p: MpcParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t_k (k = 0..N), α[k, j] and β[k, j] (k = 0..N, j = 0..N-1) of the prediction."""
    N = p.horizon
    steps = np.full(N, p.dt_horizon)
    steps[0] = p.dt_control
    t = np.concatenate([[0.0], np.cumsum(steps)])
    alpha = np.zeros((N + 1, N))
    beta = np.zeros((N + 1, N))
    for k in range(N + 1):
        for j in range(min(k, N)):
            alpha[k, j] = steps[j] * (t[k] - t[j] - 0.5 * steps[j])
            beta[k, j] = steps[j]
    return t, alpha, beta


def braking_speed(distance: np.ndarray, two_brake, out: np.ndarray) -> np.ndarray:
    """out = sign(d) √(2 a |d|) [rad/s or m/s] for signed distances d to a bound: the
    fastest approach from which a deceleration a still stops at it (`two_brake` = 2a)."""
    np.abs(distance, out=out)
    out *= two_brake
    np.sqrt(out, out=out)
    np.copysign(out, distance, out=out)
    return out


# Codes of the A entries that change every tick (constant entries have code 0).
_A_PLUS_M, _A_MINUS_M, _A_DIST = 1, 2, 3


class MpcQP:
    """Builder of one arm's QP (`P`, `cost_linear`, `A`, `l`, `u`), fixed sparsity.

    `P_csc()` / `A_csc()` give the matrices for the solver's set-up; afterwards only the
    value arrays `Px`, `Ax` (CSC data, pattern fixed), `cost_linear`, `l`, `u` change.
    Slices of x: `ia` (accelerations), `isv`, `isq`, `isd` (slacks); of the rows: `r_pos`,
    `r_vel`, `r_tau`, `r_rate`, `r_dist`.
    """

    def __init__(self, params: MpcParams, compiled: bool = True) -> None:
        p = self.params = params
        self.compiled = bool(compiled) and qp_kernel.AVAILABLE
        """`build` runs the compiled `qp_kernel.build_values` (else the numpy methods)."""
        N = p.horizon
        if N < 1:
            raise ControlSetupError(f"horizon must be ≥ 1, got {N}")
        C = p.slots
        na = NV * N
        nd = C * N
        self.N, self.na, self.C = N, na, C
        self.n, self.m = p.n, p.m
        n, m = self.n, self.m
        self.ia = slice(0, na)
        self.isv = slice(na, 2 * na)
        self.isq = slice(2 * na, 3 * na)
        self.isd = slice(3 * na, 3 * na + nd)
        self.r_pos = slice(0, na)
        self.r_vel = slice(na, 2 * na)
        self.r_tau = slice(2 * na, 3 * na)
        self.r_rate = slice(3 * na, 4 * na - NV)
        self.r_acc = slice(4 * na - NV, 5 * na - NV)
        self.r_dist = slice(5 * na - NV, m)
        self.t, self.alpha, self.beta = _prediction_coefficients(p)
        self.step_durations = np.diff(self.t)
        """h_k: duration of step k [s]."""

        # ---- sparsity pattern and constant values, assembled densely once ---------------
        # P: dense upper triangle on the accelerations, diagonal on the slacks.
        P_mask = np.zeros((n, n), dtype=bool)
        P_mask[:na, :na] = np.triu(np.ones((na, na), dtype=bool))
        P_mask[na:, na:] = np.eye(n - na, dtype=bool)
        P_init = np.zeros((n, n))
        slack_w = np.concatenate(
            [
                np.full(na, p.w_slack_velocity),
                np.full(na, p.w_slack_position),
                np.tile(np.asarray(p.w_slack_distance, dtype=float), N),
            ]
        )
        P_init[na:, na:] = np.diag(slack_w)
        A_init, A_code, A_src, A_coef = self._A_structure()
        A_mask = (A_init != 0.0) | (A_code != 0)
        self._P_rows, self._P_cols = self._csc_order(P_mask)
        self._A_rows, self._A_cols = self._csc_order(A_mask)
        self.Px = P_init[self._P_rows, self._P_cols].copy()
        """CSC values of P (upper triangle), fixed pattern."""
        self.Ax = A_init[self._A_rows, self._A_cols].copy()
        """CSC values of A, fixed pattern."""
        # P entries of the acceleration block come first in CSC order (columns 0..na-1).
        self._n_P_acc = na * (na + 1) // 2
        self._P_acc_flat_index = self._P_rows[: self._n_P_acc] * na + self._P_cols[: self._n_P_acc]
        # A entries written every tick: positions in Ax, sources and coefficients.
        code = A_code[self._A_rows, self._A_cols]
        src = A_src[self._A_rows, self._A_cols]
        coef = A_coef[self._A_rows, self._A_cols]
        m_pos = np.flatnonzero((code == _A_PLUS_M) | (code == _A_MINUS_M))
        self._Ax_M_pos = m_pos
        """Positions in Ax of the ±M entries (torque and torque-rate rows)."""
        self._Ax_M_src = src[m_pos] + np.where(code[m_pos] == _A_MINUS_M, NV * NV, 0)
        """Their sources in `_M_plus_minus` = [M.ravel(), −M.ravel()]."""
        self._M_plus_minus = np.zeros(2 * NV * NV)
        d_pos = np.flatnonzero(code == _A_DIST)
        self._Ax_dist_pos = d_pos
        """Positions in Ax of the distance-row entries β_kj jac_c,i."""
        self._Ax_dist_src = src[d_pos]
        """Their sources in jac.ravel() (c·7 + i)."""
        self._Ax_dist_coef = coef[d_pos]
        """Their coefficients β_kj."""

        self.cost_linear = np.zeros(n)
        """Linear cost c of ½ xᵀPx + cᵀx."""
        self.l = np.zeros(m)
        """Lower bounds of the rows."""
        self.u = np.zeros(m)
        """Upper bounds of the rows."""
        self._set_constant_bounds()

        # ---- per-tick scratch, named by what they hold ----------------------------------
        self._w_track = np.tile(np.array([p.w_translation] * 3 + [p.w_rotation] * 3), N)
        self.G_track = np.zeros((6 * N, na))
        """Tracking residual r = G_track q̈ + c_track over the horizon (6 rows per step)."""
        self._G_track4 = self.G_track.reshape(N, 6, N, NV)
        self._G_track_weighted = np.zeros((6 * N, na))
        self.c_track = np.zeros(6 * N)
        self._c_track2 = self.c_track.reshape(N, 6)
        self._G_velocity_part4 = np.zeros((N, 6, N, NV))
        self.P_acc = np.zeros((na, na))
        """Dense acceleration block of P of the last build (both triangles)."""
        self._P_acc4 = self.P_acc.reshape(N, NV, N, NV)
        self._alpha4 = self.alpha[:N, None, :, None].copy()
        self._beta4 = self.beta[:N, None, :, None].copy()
        self._steps = np.arange(N)
        self._P_acc_smooth = self._smoothness_block()
        self._eye7 = np.eye(NV)
        self._t_next = self.t[1:, None].copy()
        """t_k of the predicted states k = 1..N, column [s]."""
        self._t_now = self.t[:N, None].copy()
        """t_k of the steps k = 0..N-1, column [s]."""
        self._q_drift = np.zeros((N, NV))
        """q + t_k q̇, k = 1..N [rad]."""
        self._two_brake = 2.0 * np.asarray(p.qdd_brake, dtype=float)
        self._qd_bound = p.qd_bound
        self._tau_bound = p.tau_bound
        self._lo_pos = self.l[self.r_pos].reshape(N, NV)
        self._hi_pos = self.u[self.r_pos].reshape(N, NV)
        self._lo_vel = self.l[self.r_vel].reshape(N, NV)
        self._hi_vel = self.u[self.r_vel].reshape(N, NV)
        self._lo_tau = self.l[self.r_tau].reshape(N, NV)
        self._hi_tau = self.u[self.r_tau].reshape(N, NV)
        self._lo_acc = self.l[self.r_acc].reshape(N, NV)
        self._hi_acc = self.u[self.r_acc].reshape(N, NV)
        self._qdd_max = np.asarray(p.qdd_max, dtype=float)
        self.qdd_hold = np.zeros(NV)
        """M⁻¹(τc_prev + g − h): the acceleration of holding the last command [rad/s²]."""
        self._lo_dist = self.l[self.r_dist].reshape(N, C)
        self._dist_drift = np.zeros((N, C))
        self._dist_speed = np.zeros((N, C))
        self._lin_acc2 = self.cost_linear[:na].reshape(N, NV)
        self.a_post = np.zeros(NV)
        """Posture acceleration target of the last build [rad/s²]."""
        self.N_null = np.zeros((NV, NV))
        """Null-space projector I − J⁺J of the last build."""
        # ---- constants of the compiled build (`qp_kernel.build_values`) ----------------
        self._k_alpha = np.ascontiguousarray(self.alpha[:N, :N])
        self._k_beta = np.ascontiguousarray(self.beta[:N, :N])
        self._k_w_track = np.ascontiguousarray(self._w_track[:6])
        self._k_P_flat = np.ascontiguousarray(self._P_acc_flat_index, dtype=np.int64)
        self._k_M_pos = np.ascontiguousarray(self._Ax_M_pos, dtype=np.int64)
        self._k_M_src = np.ascontiguousarray(self._Ax_M_src, dtype=np.int64)
        self._k_d_pos = np.ascontiguousarray(self._Ax_dist_pos, dtype=np.int64)
        self._k_d_src = np.ascontiguousarray(self._Ax_dist_src, dtype=np.int64)
        self._k_d_coef = np.ascontiguousarray(self._Ax_dist_coef, dtype=float)
        self._k_q_min = np.asarray(p.q_min, dtype=float).copy()
        self._k_q_max = np.asarray(p.q_max, dtype=float).copy()
        self._k_q_home = np.asarray(p.q_home, dtype=float).copy()
        self._k_scalars = np.array(
            [
                p.w_posture,
                p.posture_stiffness,
                p.null_damping**2,
                p.w_smooth,
                p.step_bound,
                INF,
            ]
        )
        self._k_dist_for = None  # the `DistanceRows` whose arrays `_k_dist` holds
        self._k_dist = ()
        self._k_no_dist = (
            np.zeros((C, NV)),
            np.zeros(C),
            np.zeros(C),
            np.zeros(C),
            np.zeros(C),
            np.zeros(C, dtype=np.bool_),
            np.zeros(C, dtype=np.bool_),
        )

    # ------------------------------------------------------------------ structure
    def _A_structure(self):
        """Dense A with its constant values, plus per-entry codes (which tick-varying value
        goes there), sources and coefficients."""
        N, na, C = self.N, self.na, self.C
        m, n = self.m, self.n
        A_init = np.zeros((m, n))
        A_code = np.zeros((m, n), dtype=np.int64)
        A_src = np.zeros((m, n), dtype=np.int64)
        A_coef = np.zeros((m, n))
        eye = np.eye(NV)
        # Prediction rows: position (α) and velocity (β), minus their slacks.
        for k in range(1, N + 1):
            rp = slice((k - 1) * NV, k * NV)
            rv = slice(na + (k - 1) * NV, na + k * NV)
            for j in range(k):
                cj = slice(j * NV, (j + 1) * NV)
                A_init[rp, cj] = self.alpha[k, j] * eye
                A_init[rv, cj] = self.beta[k, j] * eye
            A_init[rp, 2 * na + (k - 1) * NV : 2 * na + k * NV] = -eye
            A_init[rv, na + (k - 1) * NV : na + k * NV] = -eye
        M_index = np.arange(NV * NV).reshape(NV, NV)

        def put_M(r0: int, c0: int, code: int) -> None:
            A_code[r0 : r0 + NV, c0 : c0 + NV] = code
            A_src[r0 : r0 + NV, c0 : c0 + NV] = M_index

        for k in range(N):  # torque rows: M q̈_k
            put_M(2 * na + k * NV, k * NV, _A_PLUS_M)
        for k in range(1, N):  # rate rows: M (q̈_k − q̈_{k−1})
            put_M(3 * na + (k - 1) * NV, k * NV, _A_PLUS_M)
            put_M(3 * na + (k - 1) * NV, (k - 1) * NV, _A_MINUS_M)
        for k in range(N):  # acceleration rows: q̈_k
            A_init[
                self.r_acc.start + k * NV : self.r_acc.start + (k + 1) * NV, k * NV : (k + 1) * NV
            ] = eye
        r0 = self.r_dist.start
        for k in range(1, N + 1):  # distance rows: Σ_j β_kj jac_c q̈_j − σ_d
            for c in range(C):
                r = r0 + (k - 1) * C + c
                for j in range(k):
                    cols = slice(j * NV, (j + 1) * NV)
                    A_code[r, cols] = _A_DIST
                    A_src[r, cols] = c * NV + np.arange(NV)
                    A_coef[r, cols] = self.beta[k, j]
                A_init[r, 3 * na + (k - 1) * C + c] = -1.0
        return A_init, A_code, A_src, A_coef

    def _set_constant_bounds(self) -> None:
        """Bounds that never change: the torque-rate rows (`_rows_torque_rate`) and the
        distance rows' upper."""
        p = self.params
        s = p.step_bound
        rate = (s / p.dt_control) * self.step_durations[:-1]  # rows k = 1..N-1
        self.l[self.r_rate] = -np.repeat(rate, NV)
        self.u[self.r_rate] = np.repeat(rate, NV)
        self.l[self.r_dist] = -INF
        self.u[self.r_dist] = INF

    def _smoothness_block(self) -> np.ndarray:
        """Constant part of P_acc: smoothness w_s Σ‖q̈_k − q̈_{k−1}‖² + regularisation."""
        p, N = self.params, self.N
        S = np.zeros((N, N))
        for k in range(N):
            S[k, k] = p.w_reg + (2.0 * p.w_smooth if k < N - 1 else p.w_smooth)
            if k + 1 < N:
                S[k, k + 1] = S[k + 1, k] = -p.w_smooth
        return np.kron(S, np.eye(NV))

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

    # ------------------------------------------------------------------ per tick
    def build(
        self,
        terms: ModelTerms,
        imp: ImpedanceModel,
        q: np.ndarray,
        qd: np.ndarray,
        tau_cmd_prev: np.ndarray,
        qdd_prev: np.ndarray,
        dist=None,
    ) -> None:
        """Rewrite `Px`, `cost_linear`, `Ax`, `l`, `u` for the current state.

        `terms` and `imp` must already be updated at (q [rad], q̇ [rad/s]) and the target;
        `tau_cmd_prev` is the last gravity-free command τ − g [Nm], `qdd_prev` the last
        applied joint acceleration [rad/s²], `dist` the `DistanceRows` of this tick (None:
        every distance row inactive). Runs the compiled kernel when `compiled`, else
        `build_numpy` (same values, method by method).
        """
        if not self.compiled:
            self.build_numpy(terms, imp, q, qd, tau_cmd_prev, qdd_prev, dist)
            return
        if dist is None or self.C == 0:
            dist_on, d = False, self._k_no_dist
        else:
            dist_on = True  # the kernel looks at `active` itself (a numpy any() costs more)
            if dist is not self._k_dist_for:  # the same arrays every tick: one tuple
                self._k_dist_for = dist
                self._k_dist = (
                    dist.jac,
                    dist.rate,
                    dist.gap,
                    dist.two_brake,
                    dist.floor,
                    dist.one_sided,
                    dist.active,
                )
            d = self._k_dist
        qp_kernel.build_values(
            terms.J_world_ee,
            terms.a_world_ee_bias,
            terms.M,
            terms.M_inv,
            terms.h,
            terms.g,
            q,
            qd,
            tau_cmd_prev,
            qdd_prev,
            imp.B,
            imp.Ks,
            imp.Ds,
            imp.e,
            imp.e_rate,
            imp.a_target,
            dist_on,
            *d,
            self._k_alpha,
            self._k_beta,
            self.t,
            self._k_w_track,
            self._P_acc_smooth,
            self._k_P_flat,
            self._k_M_pos,
            self._k_M_src,
            self._k_d_pos,
            self._k_d_src,
            self._k_d_coef,
            self._k_q_min,
            self._k_q_max,
            self._two_brake,
            self._qd_bound,
            self._tau_bound,
            self._qdd_max,
            self._k_q_home,
            self._k_scalars,
            self.r_acc.start,
            self.r_dist.start,
            self.P_acc,
            self.Px,
            self.cost_linear,
            self.Ax,
            self.l,
            self.u,
            self.a_post,
            self.N_null,
            self.qdd_hold,
        )

    def build_numpy(
        self,
        terms: ModelTerms,
        imp: ImpedanceModel,
        q: np.ndarray,
        qd: np.ndarray,
        tau_cmd_prev: np.ndarray,
        qdd_prev: np.ndarray,
        dist=None,
    ) -> None:
        """`build` with numpy, one method per cost term and constraint family (the
        documented reference of the compiled kernel)."""
        self._cost_tracking(terms, imp)
        self._cost_posture(terms, q, qd)
        self._cost_smoothness(qdd_prev)
        np.take(self.P_acc.ravel(), self._P_acc_flat_index, out=self.Px[: self._n_P_acc])
        self._rows_position(q, qd)
        self._rows_velocity(qd)
        self._rows_torque(terms, tau_cmd_prev)
        self._rows_acceleration(terms, tau_cmd_prev)
        self._rows_distance(dist)

    def _cost_tracking(self, terms: ModelTerms, imp: ImpedanceModel) -> None:
        """P_acc = GᵀWG, c_acc = GᵀWc for the residual r_k = J q̈_k + J̇q̇ − ẍ_des,k:

        r = G q̈ + c,  G_kj = J δ_kj + B K_s J α_kj + B D_s J β_kj,
        c_k = J̇q̇ − ẍ_t + B K_s (e + t_k ė) + B D_s ė,  ė = J q̇ − ẋ_t."""
        J, B = terms.J_world_ee, imp.B
        BKs = B @ imp.Ks
        BDs = B @ imp.Ds
        G4, steps = self._G_track4, self._steps
        np.multiply(self._alpha4, (BKs @ J)[None, :, None, :], out=G4)
        np.multiply(self._beta4, (BDs @ J)[None, :, None, :], out=self._G_velocity_part4)
        G4 += self._G_velocity_part4
        G4[steps, :, steps, :] = J
        e_rate = imp.e_rate
        c_step0 = terms.a_world_ee_bias - imp.a_target + BKs @ imp.e + BDs @ e_rate
        np.multiply(self._t_now, BKs @ e_rate, out=self._c_track2)
        self._c_track2 += c_step0
        np.multiply(self.G_track, self._w_track[:, None], out=self._G_track_weighted)
        np.dot(self.G_track.T, self._G_track_weighted, out=self.P_acc)
        np.dot(self._G_track_weighted.T, self.c_track, out=self.cost_linear[: self.na])

    def _cost_posture(self, terms: ModelTerms, q: np.ndarray, qd: np.ndarray) -> None:
        """Adds w_p NᵀN to each diagonal block of P_acc and −w_p NᵀN q̈_post to c_acc."""
        p, J = self.params, terms.J_world_ee
        JJt = J @ J.T
        JJt.flat[::7] += p.null_damping**2
        Nn = self.N_null
        # J⁺ᵀ = (JJᵀ + λ²I)⁻¹ J by Cholesky (LAPACK directly: ~4x cheaper than numpy's solve).
        _, Jpinv_T, info = dposv(JJt, J)
        if info != 0:  # pragma: no cover - JJᵀ + λ²I is positive definite
            Jpinv_T = np.linalg.solve(JJt, J)
        np.dot(Jpinv_T.T, J, out=Nn)
        np.subtract(self._eye7, Nn, out=Nn)
        wNtN = Nn.T @ Nn
        wNtN *= p.w_posture
        kp = p.posture_stiffness
        a_post = self.a_post
        np.subtract(p.q_home, q, out=a_post)
        a_post *= kp
        a_post -= (2.0 * np.sqrt(kp)) * qd
        self._P_acc4[self._steps, :, self._steps, :] += wNtN
        self._lin_acc2 -= wNtN @ a_post

    def _cost_smoothness(self, qdd_prev: np.ndarray) -> None:
        """Adds the constant smoothness/regularisation block; −w_s q̈_prev to c of step 0."""
        self.P_acc += self._P_acc_smooth
        self.cost_linear[:NV] -= self.params.w_smooth * qdd_prev

    def _rows_position(self, q: np.ndarray, qd: np.ndarray) -> None:
        """q_min − q̄_k ≤ Σ α q̈ − σ_q ≤ q_max − q̄_k, q̄_k = q + t_k q̇ (k = 1..N)."""
        p = self.params
        drift = self._q_drift
        np.multiply(self._t_next, qd, out=drift)
        drift += q
        np.subtract(p.q_min, drift, out=self._lo_pos)
        np.subtract(p.q_max, drift, out=self._hi_pos)

    def _rows_velocity(self, qd: np.ndarray) -> None:
        """v_lo,k − q̇ ≤ Σ β q̈ − σ_v ≤ v_hi,k − q̇, with the bound q̇̄ tightened near a
        position bound to the braking speed √(2 q̈_brake d) (d = the distance left at the
        drifting position, from `_rows_position`; negative beyond it: move back)."""
        v_hi, v_lo = self._hi_vel, self._lo_vel
        braking_speed(self._hi_pos, self._two_brake, v_hi)
        np.minimum(v_hi, self._qd_bound, out=v_hi)
        braking_speed(self._lo_pos, self._two_brake, v_lo)
        np.maximum(v_lo, -self._qd_bound, out=v_lo)
        np.maximum(v_hi, v_lo, out=v_hi)
        v_hi -= qd
        v_lo -= qd

    def _rows_torque(self, terms: ModelTerms, tau_cmd_prev: np.ndarray) -> None:
        """Torque rows −τ̄ − h ≤ M q̈_k ≤ τ̄ − h; row 0 also within ±s̄ of the last
        gravity-free command (τc_prev + g − h ± s̄). Writes M into the torque and rate rows."""
        p, M, h, g = self.params, terms.M, terms.h, terms.g
        Mpm = self._M_plus_minus
        Mpm[: NV * NV] = M.ravel()
        np.negative(Mpm[: NV * NV], out=Mpm[NV * NV :])
        self.Ax[self._Ax_M_pos] = Mpm[self._Ax_M_src]
        lo_t, hi_t = self._lo_tau, self._hi_tau
        tau_bound = self._tau_bound
        np.subtract(-tau_bound, h, out=lo_t[-1])
        np.subtract(tau_bound, h, out=hi_t[-1])
        lo_t[1:] = lo_t[-1]
        hi_t[1:] = hi_t[-1]
        s = p.step_bound
        lo0, hi0 = lo_t[0], hi_t[0]
        np.add(tau_cmd_prev, g, out=lo0)  # the last command with today's gravity
        np.add(lo0, s, out=hi0)
        lo0 -= s
        np.maximum(lo0, -tau_bound, out=lo0)
        np.minimum(hi0, tau_bound, out=hi0)
        empty = lo0 > hi0
        if empty.any():  # gravity moved the last command beyond τ̄: go back to the bound
            edge = np.where(hi0 < -tau_bound + 1e-12, -tau_bound, tau_bound)
            lo0[empty] = edge[empty]
            hi0[empty] = edge[empty]
        lo0 -= h
        hi0 -= h

    def _rows_acceleration(self, terms: ModelTerms, tau_cmd_prev: np.ndarray) -> None:
        """|q̈_k| ≤ q̈_max, widened per joint to include q̈_hold: the plan "hold the last
        command" satisfies every hard row, so the QP stays feasible."""
        hold = self.qdd_hold
        np.add(tau_cmd_prev, terms.g, out=hold)
        hold -= terms.h
        np.dot(terms.M_inv, hold, out=hold)
        np.minimum(-self._qdd_max, hold, out=self._lo_acc[0])
        np.maximum(self._qdd_max, hold, out=self._hi_acc[0])
        self._lo_acc[1:] = self._lo_acc[0]
        self._hi_acc[1:] = self._hi_acc[0]

    def _rows_distance(self, dist) -> None:
        """Σ_j β_kj jac_c q̈_j − σ_d ≥ −v_allow,c,k − ḋ_c for the active slots (the
        approach-speed bound of `cafe/control/collision.py`); inactive slots: no bound."""
        if self.C == 0:
            return
        lo = self._lo_dist
        if dist is None or not dist.active.any():
            lo[:] = -INF
            return
        self.Ax[self._Ax_dist_pos] = self._Ax_dist_coef * dist.jac.ravel()[self._Ax_dist_src]
        drift = self._dist_drift
        np.multiply(self._t_next, dist.rate, out=drift)
        drift += dist.gap
        np.copyto(drift, np.maximum(drift, 0.0), where=dist.one_sided)
        speed = self._dist_speed
        braking_speed(drift, dist.two_brake, speed)
        speed += dist.floor
        np.negative(speed, out=lo)
        lo -= dist.rate
        lo[:, ~dist.active] = -INF
