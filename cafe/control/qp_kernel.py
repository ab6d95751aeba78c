"""The per-tick value rewrite of `MpcQP` as one compiled function (numba, `cache=True`).

`MpcQP.build` in numpy costs ~60 small array operations per arm and tick; each is ~0.3–1 µs
of interpreter and ufunc dispatch for a few dozen floats, so the build's time was almost
all dispatch (`bench/solver.py`, docs/control.md). `build_values` does the same
arithmetic — term by term, in the order and with the formulas of `MpcQP`'s methods
(`_cost_tracking`, `_cost_posture`, `_cost_smoothness`, `_rows_*`), which stay the
documented reference — in one call with plain loops. The kernels call no BLAS or LAPACK
routine either (their matrices are at most 21 x 21): measured on the 2-core AMD VM, a
dgemm/dsyevd/dgesv behind numba's `@`, `eigh` and `solve` cost several µs each at a cold
cache, which is what the tick sees after the MuJoCo step and the other arm (impedance
13 µs alone, 34 µs after a physics step; docs/control.md, "Issue 12, fourth pass"); the
symmetric eigenproblem of the impedance is a small Jacobi solver (`sym_eig`).
`tests/test_control_qp.py` checks the compiled build against both the numpy methods and
the dense written formulation.

Start-up: the first process in a fresh checkout compiles every kernel (~40 s on the
loaded 2-core Xeon, once; `ArmController` warms them at construction, never in a tick);
`cache=True` stores the machine code in `__pycache__` next to these files, so later
processes load it in ~0.6 s for both arms (plus ~0.5 s to import numba). Without numba,
or with `CAFE_NUMBA=0`, `AVAILABLE` is False and every caller uses its numpy methods.
"""

from __future__ import annotations

import os

import numpy as np

try:  # pragma: no cover - exercised by whichever environment runs the tests
    from numba import njit

    AVAILABLE = os.environ.get("CAFE_NUMBA", "1") != "0"
    """Whether the controller uses the kernels (`CAFE_NUMBA=0`: the numpy methods)."""
except ImportError:  # pragma: no cover
    AVAILABLE = False

    def njit(*_a, **_k):
        def wrap(f):
            return f

        return wrap


NV = 7


@njit(cache=True, fastmath=False, nogil=True)
def _braking(d, two_brake):
    """sign(d) √(2 a |d|) (see `qp.braking_speed`)."""
    v = np.sqrt(two_brake * abs(d))
    return v if d >= 0.0 else -v


@njit(cache=True, fastmath=False, nogil=True)
def _matmul(A, B, out):
    """out = A B with plain loops (small matrices: no BLAS call, see the module docstring)."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[k, j]
            out[i, j] = s


@njit(cache=True, fastmath=False, nogil=True)
def cholesky_lower(A, L) -> bool:
    """A = L Lᵀ with `L` lower triangular (written in place, plain loops; `A` unchanged).
    False (L incomplete) when `A` is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        for i in range(j):
            L[i, j] = 0.0
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    return True


@njit(cache=True, fastmath=False, nogil=True)
def _spd_solve(A, B, X):
    """X = A⁻¹ B for a symmetric positive-definite `A` (`cholesky_lower`, then two
    triangular solves). Used on J Jᵀ + λ²I, positive definite for λ > 0."""
    n = A.shape[0]
    L = np.empty((n, n))
    cholesky_lower(A, L)
    for col in range(B.shape[1]):
        for i in range(n):  # L y = b
            s = B[i, col]
            for k in range(i):
                s -= L[i, k] * X[k, col]
            X[i, col] = s / L[i, i]
        for i in range(n - 1, -1, -1):  # Lᵀ x = y
            s = X[i, col]
            for k in range(i + 1, n):
                s -= L[k, i] * X[k, col]
            X[i, col] = s / L[i, i]


@njit(cache=True, fastmath=False, nogil=True)
def build_values(
    # state and terms
    J,
    bias,
    M,
    M_inv,
    h,
    g,
    q,
    qd,
    tau_cmd_prev,
    qdd_prev,
    # impedance
    B,
    Ks,
    Ds,
    e,
    e_rate,
    a_target,
    # distance rows (C may be 0); dist_on: the rows' arrays are this tick's (then the
    # rows are written if any slot is active), else every row is off
    dist_on,
    d_jac,
    d_rate,
    d_gap,
    d_two_brake,
    d_floor,
    d_one_sided,
    d_active,
    # constants
    alpha,
    beta,
    t,
    w_track,
    P_smooth,
    P_acc_flat_index,
    Ax_M_pos,
    Ax_M_src,
    Ax_dist_pos,
    Ax_dist_src,
    Ax_dist_coef,
    q_min,
    q_max,
    two_brake,
    qd_bound,
    tau_bound,
    qdd_max,
    q_home,
    scalars,
    r_acc0,
    r_dist0,
    # outputs
    P_acc,
    Px,
    cost_linear,
    Ax,
    lo,
    hi,
    a_post,
    N_null,
    qdd_hold,
):
    """Rewrites P_acc, Px[:len(index)], cost_linear, the tick-varying Ax entries, l, u,
    a_post, N_null and qdd_hold. `scalars` = [w_posture, posture_stiffness, null_damping²,
    w_smooth, step_bound, INF]."""
    N = alpha.shape[1]
    na = NV * N
    C = d_rate.shape[0]
    w_p, kp, lam2, w_s, s_bound, INF = (
        scalars[0],
        scalars[1],
        scalars[2],
        scalars[3],
        scalars[4],
        scalars[5],
    )
    # ---- tracking: r = G q̈ + c, P_acc = GᵀWG, c_acc = GᵀWc (`_cost_tracking`)
    BKs = np.empty((6, 6))
    BDs = np.empty((6, 6))
    _matmul(B, Ks, BKs)
    _matmul(B, Ds, BDs)
    KJ = np.empty((6, NV))
    DJ = np.empty((6, NV))
    _matmul(BKs, J, KJ)
    _matmul(BDs, J, DJ)
    c0 = np.empty(6)
    ke = np.empty(6)
    for r in range(6):
        s_e = 0.0
        s_d = 0.0
        s_k = 0.0
        for j in range(6):
            s_e += BKs[r, j] * e[j]
            s_d += BDs[r, j] * e_rate[j]
            s_k += BKs[r, j] * e_rate[j]
        c0[r] = bias[r] - a_target[r] + s_e + s_d
        ke[r] = s_k
    G = np.empty((6 * N, na))
    cvec = np.empty(6 * N)
    for k in range(N):
        for r in range(6):
            row = 6 * k + r
            cvec[row] = c0[r] + t[k] * ke[r]
            for j in range(N):
                a_kj = alpha[k, j]
                b_kj = beta[k, j]
                for i in range(NV):
                    v = a_kj * KJ[r, i] + b_kj * DJ[r, i]
                    if j == k:
                        v = J[r, i]
                    G[row, NV * j + i] = v
    GW = np.empty((6 * N, na))
    for row in range(6 * N):
        w = w_track[row % 6]
        for col in range(na):
            GW[row, col] = w * G[row, col]
    for a in range(na):  # GᵀWG is symmetric: one triangle, mirrored
        for b in range(a, na):
            s = 0.0
            for row in range(6 * N):
                s += G[row, a] * GW[row, b]
            P_acc[a, b] = s
            P_acc[b, a] = s
    cl = np.empty(na)
    for a in range(na):
        s = 0.0
        for row in range(6 * N):
            s += GW[row, a] * cvec[row]
        cl[a] = s
    # ---- posture (`_cost_posture`): N = I − J⁺J with J⁺ᵀ = (J Jᵀ + λ²I)⁻¹ J
    JJt = np.empty((6, 6))
    for r in range(6):
        for c in range(r, 6):
            s = 0.0
            for k in range(NV):
                s += J[r, k] * J[c, k]
            JJt[r, c] = s
            JJt[c, r] = s
        JJt[r, r] += lam2
    JpT = np.empty((6, NV))
    _spd_solve(JJt, J, JpT)
    for r in range(NV):
        for c in range(NV):
            s = 0.0
            for k in range(6):
                s += JpT[k, r] * J[k, c]
            N_null[r, c] = (1.0 if r == c else 0.0) - s
    wNtN = np.empty((NV, NV))
    for r in range(NV):
        for c in range(r, NV):
            s = 0.0
            for k in range(NV):
                s += N_null[k, r] * N_null[k, c]
            wNtN[r, c] = w_p * s
            wNtN[c, r] = w_p * s
    sk = 2.0 * np.sqrt(kp)
    for i in range(NV):
        a_post[i] = kp * (q_home[i] - q[i]) - sk * qd[i]
    wa = np.empty(NV)
    for i in range(NV):
        s = 0.0
        for j in range(NV):
            s += wNtN[i, j] * a_post[j]
        wa[i] = s
    for k in range(N):
        o = NV * k
        for i in range(NV):
            cl[o + i] -= wa[i]
            for j in range(NV):
                P_acc[o + i, o + j] += wNtN[i, j]
    # ---- smoothness (`_cost_smoothness`)
    P_acc += P_smooth
    for i in range(NV):
        cl[i] -= w_s * qdd_prev[i]
    for i in range(na):
        cost_linear[i] = cl[i]
    Pflat = P_acc.ravel()
    for i in range(P_acc_flat_index.shape[0]):
        Px[i] = Pflat[P_acc_flat_index[i]]
    # ---- position and velocity rows (`_rows_position`, `_rows_velocity`)
    for k in range(N):
        tk = t[k + 1]
        for i in range(NV):
            drift = q[i] + tk * qd[i]
            lp = q_min[i] - drift
            hp = q_max[i] - drift
            rp = NV * k + i
            lo[rp] = lp
            hi[rp] = hp
            v_hi = min(_braking(hp, two_brake[i]), qd_bound[i])
            v_lo = max(_braking(lp, two_brake[i]), -qd_bound[i])
            v_hi = max(v_hi, v_lo)
            lo[na + rp] = v_lo - qd[i]
            hi[na + rp] = v_hi - qd[i]
    # ---- torque rows (`_rows_torque`): M into the torque and rate rows, bounds
    # (M indexed by row and column: `M.ravel()` copies a non-contiguous view, once per
    # entry, which cost more than the rest of this kernel together.)
    for p in range(Ax_M_pos.shape[0]):
        src = Ax_M_src[p]
        if src < NV * NV:
            Ax[Ax_M_pos[p]] = M[src // NV, src % NV]
        else:
            src -= NV * NV
            Ax[Ax_M_pos[p]] = -M[src // NV, src % NV]
    rt = 2 * na
    for i in range(NV):
        tb = tau_bound[i]
        for k in range(1, N):
            lo[rt + NV * k + i] = -tb - h[i]
            hi[rt + NV * k + i] = tb - h[i]
        base = tau_cmd_prev[i] + g[i]  # the last command with today's gravity
        l0 = max(base - s_bound, -tb)
        h0 = min(base + s_bound, tb)
        if l0 > h0:  # gravity moved the last command beyond τ̄: go back to the bound
            edge = -tb if h0 < -tb + 1e-12 else tb
            l0 = edge
            h0 = edge
        lo[rt + i] = l0 - h[i]
        hi[rt + i] = h0 - h[i]
    # ---- acceleration rows (`_rows_acceleration`)
    for i in range(NV):
        s = 0.0
        for j in range(NV):
            s += M_inv[i, j] * (tau_cmd_prev[j] + g[j] - h[j])
        qdd_hold[i] = s
    for i in range(NV):
        la = min(-qdd_max[i], qdd_hold[i])
        ha = max(qdd_max[i], qdd_hold[i])
        for k in range(N):
            lo[r_acc0 + NV * k + i] = la
            hi[r_acc0 + NV * k + i] = ha
    # ---- distance rows (`_rows_distance`)
    if C > 0:
        if dist_on:
            dist_on = False
            for c in range(C):
                if d_active[c]:
                    dist_on = True
                    break
        if not dist_on:
            for p in range(N * C):
                lo[r_dist0 + p] = -INF
        else:
            jflat = d_jac.ravel()
            for p in range(Ax_dist_pos.shape[0]):
                Ax[Ax_dist_pos[p]] = Ax_dist_coef[p] * jflat[Ax_dist_src[p]]
            for k in range(N):
                tk = t[k + 1]
                for c in range(C):
                    r = r_dist0 + C * k + c
                    if not d_active[c]:
                        lo[r] = -INF
                        continue
                    drift = d_gap[c] + tk * d_rate[c]
                    if d_one_sided[c] and drift < 0.0:
                        drift = 0.0
                    speed = _braking(drift, d_two_brake[c]) + d_floor[c]
                    lo[r] = -speed - d_rate[c]


_EPS = float(np.finfo(np.float64).eps)
_LOG3_PREC = _EPS ** (1.0 / 3.0)
"""Where `rotation_error` switches to its series (θ → 0) and singular (θ → π) forms:
pinocchio's `TaylorSeriesExpansion<double>::precision<2>()`, ~6e-6."""


@njit(cache=True, nogil=True)
def rotation_error(R_a, R_b, out, o):
    """out[o:o+3] = log3(R_a R_bᵀ) [rad]: the rotation vector taking R_b to R_a (the
    impedance's e[3:] with R_a = R_world_ee, R_b = R_world_target), with the cases and
    formulas of `pin.log3` (pinocchio 3, spatial/log.hxx): the product re-orthonormalised,
    θ = acos((tr − 1)/2) with θ/sin θ (its series near 0) times the skew part, and near
    θ = π the axis from the largest diagonal entry (quaternion-style, atan2 angle). Held to
    `pin.log3` by tests/test_control_qp.py (within 1e-13 rad below π/2, 1e-13 / sin θ up
    to π − 1e-3, the same rotation and angle nearer π); in the kernel because `pin.log3`
    plus the product cost ~3 µs of binding per arm and tick."""
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = R_a[i, 0] * R_b[j, 0] + R_a[i, 1] * R_b[j, 1] + R_a[i, 2] * R_b[j, 2]
    # Re-orthonormalise: columns 0 and 1 normalised, c2 = c0 × c1, c0 = c1 × c2.
    n0 = np.sqrt(R[0, 0] * R[0, 0] + R[1, 0] * R[1, 0] + R[2, 0] * R[2, 0])
    n1 = np.sqrt(R[0, 1] * R[0, 1] + R[1, 1] * R[1, 1] + R[2, 1] * R[2, 1])
    a0, a1, a2 = R[0, 0] / n0, R[1, 0] / n0, R[2, 0] / n0
    b0, b1, b2 = R[0, 1] / n1, R[1, 1] / n1, R[2, 1] / n1
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    a0, a1, a2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    R[0, 0], R[1, 0], R[2, 0] = a0, a1, a2
    R[0, 1], R[1, 1], R[2, 1] = b0, b1, b2
    R[0, 2], R[1, 2], R[2, 2] = c0, c1, c2
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cos_value = (tr - 1.0) / 2.0
    prec = _LOG3_PREC
    if cos_value >= -1.0 + prec:
        if tr <= 3.0 - prec:
            theta = np.arccos(cos_value)
        else:
            theta = np.sqrt(2.0 * (1.0 - cos_value) + _EPS * _EPS)
        w0 = 0.5 * (R[2, 1] - R[1, 2])
        w1 = 0.5 * (R[0, 2] - R[2, 0])
        w2 = 0.5 * (R[1, 0] - R[0, 1])
        if theta >= prec:
            t = theta / np.sin(theta)
        else:
            s2 = w0 * w0 + w1 * w1 + w2 * w2
            t = 1.0 + s2 / 6.0 + s2 * s2 * 3.0 / 40.0
        out[o] = t * w0
        out[o + 1] = t * w1
        out[o + 2] = t * w2
        return
    # θ near π: the axis from the largest of 2 R_ii − tr + 1 (ties to the lower index).
    v0 = 2.0 * R[0, 0] - tr + 1.0
    v1 = 2.0 * R[1, 1] - tr + 1.0
    v2 = 2.0 * R[2, 2] - tr + 1.0
    if v0 >= v1:
        i0, val = (0, v0) if v0 >= v2 else (2, v2)
    else:
        i0, val = (1, v1) if v1 >= v2 else (2, v2)
    i1 = (i0 + 1) % 3
    i2 = (i0 + 2) % 3
    s = np.sqrt(val + _EPS + _EPS * _EPS)
    if R[i2, i1] < R[i1, i2]:
        s = -s
    axis = np.empty(3)
    axis[i0] = s / 2.0
    axis[i1] = (R[i1, i0] + R[i0, i1]) / (2.0 * s)
    axis[i2] = (R[i2, i0] + R[i0, i2]) / (2.0 * s)
    w = (R[i2, i1] - R[i1, i2]) / (2.0 * s)
    norm = np.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    angle = 2.0 * np.arctan2(norm, w)
    for k in range(3):
        out[o + k] = angle * axis[k] / norm


@njit(cache=True, nogil=True)
def impedance_values(
    v_ee,
    twist_target,
    p_ee,
    p_target,
    R_ee,
    R_target,
    J,
    M_inv,
    kk,
    k_diag,
    zeta,
    eig_floor,
    decoupled,
    force_max,
    torque_max,
    e,
    e_rate,
    B,
    D,
    F,
    scale,
    Ks,
    Ds,
    F_clipped,
):
    """`ImpedanceModel.update`: the pose error e = [p_ee − p_target ; log3(R_ee R_targetᵀ)]
    (`rotation_error`), the error rate ė = v_ee − ẋ_t (`twist_target`),
    B = J M⁻¹ Jᵀ (block-diagonal when `decoupled`), D = 2ζ K^½ S^-½ K^½ (S = K^½ B K^½,
    eigenvalues floored), F = K e + D ė clipped per part (same formulas as numpy there)."""
    for i in range(3):
        e[i] = p_ee[i] - p_target[i]
    rotation_error(R_ee, R_target, e, 3)
    for i in range(6):
        e_rate[i] = v_ee[i] - twist_target[i]
    # B = J M⁻¹ Jᵀ, symmetrised (plain loops: no BLAS/LAPACK call in the tick, see the
    # module docstring).
    T = np.empty((6, NV))
    for r in range(6):
        for c in range(NV):
            s = 0.0
            for k in range(NV):
                s += J[r, k] * M_inv[k, c]
            T[r, c] = s
    for r in range(6):
        for c in range(r, 6):
            s_rc = 0.0
            s_cr = 0.0
            for k in range(NV):
                s_rc += T[r, k] * J[c, k]
                s_cr += T[c, k] * J[r, k]
            x = 0.5 * (s_rc + s_cr)
            if decoupled and r < 3 and c >= 3:
                x = 0.0
            B[r, c] = x
            B[c, r] = x
    S = np.empty((6, 6))
    for r in range(6):
        for c in range(6):
            S[r, c] = B[r, c] * kk[r, c]
    w = np.empty(6)
    V = np.empty((6, 6))
    sym_eig(S, w, V)
    for i in range(6):
        w[i] = 1.0 / np.sqrt(max(w[i], eig_floor))
    two_zeta = 2.0 * zeta
    for r in range(6):
        for c in range(r, 6):
            s = 0.0
            for k in range(6):
                s += V[r, k] * w[k] * V[c, k]
            x = s * kk[r, c] * two_zeta
            D[r, c] = x
            D[c, r] = x
    for i in range(6):
        s = k_diag[i] * e[i]
        for j in range(6):
            s += D[i, j] * e_rate[j]
        F[i] = s
    nf = np.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
    nt = np.sqrt(F[3] * F[3] + F[4] * F[4] + F[5] * F[5])
    st = 1.0 if nf <= force_max else force_max / nf
    sr = 1.0 if nt <= torque_max else torque_max / nt
    for i in range(6):
        sc = st if i < 3 else sr
        scale[i] = sc
        F_clipped[i] = sc * F[i]
        for j in range(6):
            Ks[i, j] = sc * (k_diag[i] if i == j else 0.0)
            Ds[i, j] = sc * D[i, j]


@njit(cache=True, nogil=True)
def sym_eig(A, w, V):
    """Eigen-decomposition of the symmetric n x n `A` (destroyed) by cyclic Jacobi
    rotations: A = V diag(w) Vᵀ, columns of `V` orthonormal, `w` unsorted. Rotations of
    zero entries are skipped, so a block-diagonal A costs only its blocks. Accurate to a
    few ulps of ‖A‖ (tests hold it to LAPACK's `dsyevd`); ~1 µs for the decoupled 6 x 6,
    where LAPACK through numba costs several µs and cold caches inside a tick."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            V[i, j] = 1.0 if i == j else 0.0
    total = 0.0
    for i in range(n):
        for j in range(n):
            total += A[i, j] * A[i, j]
    for _sweep in range(50):
        off = 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                off += A[p, q] * A[p, q]
        if off <= 1e-32 * total:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # A J (columns p, q)
                    akp = A[k, p]
                    akq = A[k, q]
                    A[k, p] = c * akp - s * akq
                    A[k, q] = s * akp + c * akq
                for k in range(n):  # Jᵀ (A J) (rows p, q)
                    apk = A[p, k]
                    aqk = A[q, k]
                    A[p, k] = c * apk - s * aqk
                    A[q, k] = s * apk + c * aqk
                A[p, q] = 0.0
                A[q, p] = 0.0
                for k in range(n):
                    vkp = V[k, p]
                    vkq = V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
    for i in range(n):
        w[i] = A[i, i]


@njit(cache=True, nogil=True)
def guard_values(
    M,
    M_inv,
    h,
    g,
    q,
    qd,
    tau,
    tau_cmd_prev,
    dt,
    q_lo,
    q_hi,
    qd_bound,
    two_brake,
    qdd_max,
    step_max,
    tau_max,
):
    """`CommandGuard.apply` (steps 1–3, same formulas as its numpy methods) in place on
    `tau` [Nm] and `tau_cmd_prev`; returns whether step 1 changed the command."""
    n = q.shape[0]
    qdd = np.empty(n)
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M_inv[i, j] * (tau[j] - h[j])
        qdd[i] = s
    lo = np.empty(n)
    hi = np.empty(n)
    inside = True
    for i in range(n):
        d = qd[i] * dt + q[i]
        v_hi = min(_braking(q_hi[i] - d, two_brake[i]), qd_bound[i])
        v_lo = max(-_braking(d - q_lo[i], two_brake[i]), -qd_bound[i])
        v_hi = max(v_hi, v_lo)
        lv = (v_lo - qd[i]) / dt
        hv = (v_hi - qd[i]) / dt
        # Acceleration bound inside the velocity box (the velocity box wins a conflict).
        lo[i] = min(max(-qdd_max[i], lv), hv)
        hi[i] = min(max(qdd_max[i], lv), hv)
        if not (qdd[i] >= lo[i] and qdd[i] <= hi[i]):
            inside = False
    changed = False
    if not inside:
        for i in range(n):
            qdd[i] = min(max(qdd[i], lo[i]), hi[i])
        for i in range(n):
            s = h[i]
            for j in range(n):
                s += M[i, j] * qdd[j]
            tau[i] = s
        changed = True
    for i in range(n):
        tm = tau_max[i]
        lt = max(tau_cmd_prev[i] - step_max + g[i], -tm)
        ht = min(tau_cmd_prev[i] + step_max + g[i], tm)
        if lt > ht:
            edge = -tm if ht < -tm + 1e-12 else tm
            lt = edge
            ht = edge
        tau[i] = min(max(tau[i], lt), ht)
        tau_cmd_prev[i] = tau[i] - g[i]
    return changed


@njit(cache=True, nogil=True)
def all_finite(a, b):
    """Whether every entry of the arrays `a` and `b` is finite: the controller's input
    checks, one call for a pair (`np.isfinite(x).all()` costs ~2.6 µs of ufunc dispatch per
    small array on the 2-core AMD VM, this ~0.5 µs for both)."""
    for v in a.flat:
        if not np.isfinite(v):
            return False
    for v in b.flat:
        if not np.isfinite(v):
            return False
    return True


@njit(cache=True, nogil=True)
def solved_torque(M, h, x, qd, dt, tau, qdd_prev, tau_qp, qd_next):
    """`ArmController._solved_torque`: τ = M q̈_0 + h (q̈_0 = x[:7]); if every entry is
    finite, also q̈_prev = q̈_0, τ_qp = τ, q̇_next = q̇ + Δt q̈_0. Returns whether it is."""
    finite = True
    for i in range(NV):
        s = h[i]
        for j in range(NV):
            s += M[i, j] * x[j]
        tau[i] = s
        if not np.isfinite(s):
            finite = False
    if finite:
        for i in range(NV):
            qdd_prev[i] = x[i]
            tau_qp[i] = tau[i]
            qd_next[i] = qd[i] + dt * x[i]
    return finite


@njit(cache=True, nogil=True)
def binding_rows(y, r0, N, C, active, pairs):
    """`ArmController._binding_rows`: bit 0 = a collision-pair row binds (a negative dual
    on an active slot < `pairs` at any step), bit 1 = the table slot (`pairs`) binds."""
    code = 0
    for c in range(min(C, active.shape[0])):
        if not active[c]:
            continue
        for k in range(N):
            if y[r0 + C * k + c] < -1e-6:
                code |= 1 if c < pairs else 2
                break
    return code


@njit(cache=True, nogil=True)
def solved_tick(
    # `solved_torque`
    M,
    h,
    x,
    qd,
    dt,
    tau,
    qdd_prev,
    tau_qp,
    qd_next,
    # `binding_rows`
    y,
    r0,
    N,
    C,
    active,
    pairs,
    # `guard_values` (`CommandGuard.kernel_limits` from q_lo on)
    M_inv,
    g,
    q,
    tau_cmd_prev,
    q_lo,
    q_hi,
    qd_bound,
    two_brake,
    qdd_max,
    step_max,
    tau_max,
):
    """The rest of a tick whose QP solved, in one call (one dispatch instead of three):
    `solved_torque`; if τ is finite, `binding_rows` and `guard_values` on it. Returns -1
    when τ is not finite (nothing else done: the caller falls back), else bit 0 / bit 1
    of `binding_rows` plus 4 when the guard's velocity step changed the command."""
    if not solved_torque(M, h, x, qd, dt, tau, qdd_prev, tau_qp, qd_next):
        return -1
    code = binding_rows(y, r0, N, C, active, pairs)
    if guard_values(
        M, M_inv, h, g, q, qd, tau, tau_cmd_prev, dt, q_lo, q_hi, qd_bound, two_brake,
        qdd_max, step_max, tau_max,
    ):  # fmt: skip
        code |= 4
    return code
