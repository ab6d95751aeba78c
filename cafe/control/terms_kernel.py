"""The glue of `ModelTerms.update` after `pin.computeAllTerms` as one compiled function
(numba, `cache=True`; see `qp_kernel` for the start-up cost and the fallback without numba).

`ModelTerms._update_numpy` (the reference) copies M, M⁻¹, h, g, J and the TCP pose out of
pinocchio's `Data`, mirrors the triangles and calls four more pinocchio functions:
~6 µs of pinocchio and ~8 µs of Python/numpy glue per arm and tick. `terms_values` reads
pinocchio's own memory (views, `terms.data_views`) and writes every public array of
`ModelTerms` in one call:

- M: the upper triangle mirrored (pinocchio fills at least that);
- M⁻¹ from a 7 x 7 Cholesky factor of M (instead of `pin.computeMinverse`, which runs
  another articulated-body pass; the two agree to ~1e-13 relative);
- the TCP pose oMf = oMi[parent] iMf, its LOCAL_WORLD_ALIGNED Jacobian (the point
  Jacobian v + ω × p of the world joint Jacobians `data.J`, as `pin.getFrameJacobian`) and
  twist J q̇;
- J̇ q̇ from the joint's spatial velocity and acceleration at q̈ = 0, which
  `computeAllTerms` leaves in `data.v`, `data.a` (its RNEA pass): the classical
  acceleration a + α × p + ω × (v + ω × p) of the TCP point, in world axes (as
  `pin.getFrameClassicalAcceleration` after a second-order `forwardKinematics`).
"""

from __future__ import annotations

import numpy as np

from cafe.control.qp_kernel import cholesky_lower, njit

# Offsets into ModelTerms' packed output buffer.
M_AT, MINV_AT, H_AT, G_AT, J_AT, BIAS_AT, P_AT, R_AT, V_AT, SIZE = (
    0,
    49,
    98,
    105,
    112,
    154,
    160,
    163,
    172,
    178,
)


@njit(cache=True, nogil=True)
def terms_values(dM, dJ, nle, g, oMi, v, a, frame, parent, qd, out):
    """Fill `out` (the packed public arrays of `ModelTerms`, offsets above) from
    pinocchio's `dM` (upper triangle), `dJ` (6 x 7, WORLD), `nle`, `g`, joint placements
    `oMi` (njoints x 12: R column-major, t), local joint velocities `v` and accelerations
    `a` at q̈ = 0 (njoints x 6: linear, angular), the TCP frame's placement in its parent
    joint `frame` (12: R column-major, p) and q̇. Returns False (M⁻¹ not written) when M
    is not positive definite."""
    n = 7
    M = out[M_AT : M_AT + 49].reshape((n, n))
    Mi = out[MINV_AT : MINV_AT + 49].reshape((n, n))
    for r in range(n):
        for c in range(r, n):
            x = dM[r, c]
            M[r, c] = x
            M[c, r] = x
        out[H_AT + r] = nle[r]
        out[G_AT + r] = g[r]
    # Cholesky M = L Lᵀ, then M⁻¹ = L⁻ᵀ L⁻¹ (L⁻¹ is lower triangular).
    L = np.empty((n, n))
    if not cholesky_lower(M, L):
        return False
    W = np.zeros((n, n))  # L⁻¹
    for j in range(n):
        W[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s -= L[i, k] * W[k, j]
            W[i, j] = s / L[i, i]
    for r in range(n):
        for c in range(r, n):
            s = 0.0
            for k in range(c, n):
                s += W[k, r] * W[k, c]
            Mi[r, c] = s
            Mi[c, r] = s
    # TCP pose: R = R_i R_f, p = R_i p_f + t_i (R column-major in oMi and frame).
    Hi = oMi[parent]
    R = out[R_AT : R_AT + 9].reshape((3, 3))
    for r in range(3):
        for c in range(3):
            R[r, c] = (
                Hi[r] * frame[3 * c] + Hi[3 + r] * frame[3 * c + 1] + Hi[6 + r] * frame[3 * c + 2]
            )
        out[P_AT + r] = Hi[r] * frame[9] + Hi[3 + r] * frame[10] + Hi[6 + r] * frame[11] + Hi[9 + r]
    px, py, pz = out[P_AT], out[P_AT + 1], out[P_AT + 2]
    # LOCAL_WORLD_ALIGNED Jacobian: columns of joints up to the parent, v + ω × p.
    J = out[J_AT : J_AT + 42].reshape((6, n))
    for c in range(n):
        if c < parent:
            wx, wy, wz = dJ[3, c], dJ[4, c], dJ[5, c]
            J[0, c] = dJ[0, c] + (wy * pz - wz * py)
            J[1, c] = dJ[1, c] + (wz * px - wx * pz)
            J[2, c] = dJ[2, c] + (wx * py - wy * px)
            J[3, c] = wx
            J[4, c] = wy
            J[5, c] = wz
        else:
            for r in range(6):
                J[r, c] = 0.0
    for r in range(6):
        s = 0.0
        for c in range(n):
            s += J[r, c] * qd[c]
        out[V_AT + r] = s
    # J̇ q̇ (joint-local axes first): spatial v, a at the joint origin moved to the point
    # p_f, plus ω × v_point (classical acceleration), then rotated to world axes.
    fx, fy, fz = frame[9], frame[10], frame[11]
    vx, vy, vz, wx, wy, wz = (
        v[parent, 0],
        v[parent, 1],
        v[parent, 2],
        v[parent, 3],
        v[parent, 4],
        v[parent, 5],
    )
    ax, ay, az, bx, by, bz = (
        a[parent, 0],
        a[parent, 1],
        a[parent, 2],
        a[parent, 3],
        a[parent, 4],
        a[parent, 5],
    )
    upx = vx + (wy * fz - wz * fy)
    upy = vy + (wz * fx - wx * fz)
    upz = vz + (wx * fy - wy * fx)
    cx = ax + (by * fz - bz * fy) + (wy * upz - wz * upy)
    cy = ay + (bz * fx - bx * fz) + (wz * upx - wx * upz)
    cz = az + (bx * fy - by * fx) + (wx * upy - wy * upx)
    for r in range(3):
        out[BIAS_AT + r] = Hi[r] * cx + Hi[3 + r] * cy + Hi[6 + r] * cz
        out[BIAS_AT + 3 + r] = Hi[r] * bx + Hi[3 + r] * by + Hi[6 + r] * bz
    return True
