"""The capsule pair search of `DistanceRows` as one compiled function (numba, `cache=True`).

`DistanceRows._pairs_numpy` broadcasts the closest-point computation over all (own
capsule, obstacle) pairs and then gathers the chosen pairs' rows: ~45 small numpy calls,
~90 µs per arm and tick of which nearly all is dispatch (`bench/solver.py`). `pair_rows`
does the same arithmetic (`collision.closest_points`, `capsule_distances` and the slot
selection of `_pairs_numpy`, same formulas and order) in one call with plain loops;
`tests/test_control_limits.py` checks the two against each other. See `qp_kernel` for the
start-up cost and the fallback without numba.

`distance_rows` wraps it with the rest of `DistanceRows.update` (clearing the slots, the
table row) and `capsule_ends_views` computes `ArmCapsules`' endpoints straight from
pinocchio's joint placements (`terms.vector_view`), so that the observation path of one
arm is one call each, with packed arguments (numba's dispatch costs ~90 ns per array
argument); `tests/test_control_collision.py` checks both against the numpy paths tick by
tick.
"""

from __future__ import annotations

import numpy as np

from cafe.control.qp_kernel import njit

_EPS = 1e-12


@njit(cache=True, nogil=True)
def _clamp01(x):
    return min(max(x, 0.0), 1.0)


@njit(cache=True, nogil=True)
def pair_rows(
    a,
    b,
    radius,
    obs_a,
    obs_b,
    obs_radius,
    exempt,
    ends_jac,
    ends_vel,
    obs_va,
    obs_vb,
    pairs,
    activation,
    margin,
    jac,
    rate,
    gap,
    active,
    pair_own,
    pair_obstacle,
):
    """Fills the first k slots (`jac`, `rate`, `gap`, `active`, `pair_own`,
    `pair_obstacle`) like `DistanceRows._pairs_numpy`; returns (min_distance [m], k).

    Only each own capsule's closest obstacle is kept (its first minimum, as numpy's
    argmin), so a pair is skipped when a lower bound of its distance (centre distance
    minus half-lengths and radii, less 1e-9 m for rounding) already exceeds the row's best
    so far: it could not be the row's minimum, nor the overall one."""
    n = a.shape[0]
    m = obs_a.shape[0]
    if m == 0 or n == 0:
        return np.inf, 0
    best = np.empty(n, dtype=np.int64)
    work = np.empty((3, n))  # the row's best distance and its closest-point parameters
    d_best, s_best, t_best = work[0], work[1], work[2]
    ocx = np.empty((4, m))  # obstacle centres and half-lengths + radii
    for j in range(m):
        hx = 0.5 * (obs_b[j, 0] - obs_a[j, 0])
        hy = 0.5 * (obs_b[j, 1] - obs_a[j, 1])
        hz = 0.5 * (obs_b[j, 2] - obs_a[j, 2])
        ocx[0, j] = obs_a[j, 0] + hx
        ocx[1, j] = obs_a[j, 1] + hy
        ocx[2, j] = obs_a[j, 2] + hz
        ocx[3, j] = np.sqrt(hx * hx + hy * hy + hz * hz) + obs_radius[j]
    d_min = np.inf
    for i in range(n):
        p1x, p1y, p1z = a[i, 0], a[i, 1], a[i, 2]
        d1x, d1y, d1z = b[i, 0] - p1x, b[i, 1] - p1y, b[i, 2] - p1z
        aa = d1x * d1x + d1y * d1y + d1z * d1z
        cx, cy, cz = p1x + 0.5 * d1x, p1y + 0.5 * d1y, p1z + 0.5 * d1z
        reach_i = 0.5 * np.sqrt(aa) + radius[i] + 1e-9
        jb = -1
        db = np.inf
        sb = 0.0
        tb = 0.0
        for j in range(m):
            if jb >= 0:
                reach = db + reach_i + ocx[3, j]
                if reach <= 0.0:  # cannot be closer than the best one
                    continue
                ux, uy, uz = cx - ocx[0, j], cy - ocx[1, j], cz - ocx[2, j]
                if ux * ux + uy * uy + uz * uz > reach * reach:
                    continue
            p2x, p2y, p2z = obs_a[j, 0], obs_a[j, 1], obs_a[j, 2]
            d2x, d2y, d2z = obs_b[j, 0] - p2x, obs_b[j, 1] - p2y, obs_b[j, 2] - p2z
            rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
            e = d2x * d2x + d2y * d2y + d2z * d2z
            f = d2x * rx + d2y * ry + d2z * rz
            c = d1x * rx + d1y * ry + d1z * rz
            bb = d1x * d2x + d1y * d2y + d1z * d2z
            a_safe = max(aa, _EPS)
            e_safe = max(e, _EPS)
            denom = max(aa * e - bb * bb, _EPS)
            s = _clamp01((bb * f - c * e) / denom)
            t = _clamp01((bb * s + f) / e_safe)
            s = _clamp01((bb * t - c) / a_safe)
            dx = (p1x + s * d1x) - (p2x + t * d2x)
            dy = (p1y + s * d1y) - (p2y + t * d2y)
            dz = (p1z + s * d1z) - (p2z + t * d2z)
            d = np.sqrt(dx * dx + dy * dy + dz * dz) - radius[i] - obs_radius[j]
            d += exempt[i, j]
            if jb < 0 or d < db:
                jb, db, sb, tb = j, d, s, t
        best[i] = jb
        d_best[i] = db
        s_best[i] = sb
        t_best[i] = tb
        if db < d_min:
            d_min = db
    # The closest `pairs` rows get the slots, in a stable order (as numpy's argsort).
    k = 0
    taken = 0
    while taken < min(pairs, n):
        i = -1
        for r in range(n):  # the next smallest not yet taken (first on ties)
            if best[r] >= 0 and (i < 0 or d_best[r] < d_best[i]):
                i = r
        j = best[i]
        best[i] = -1 - j  # taken
        taken += 1
        if not d_best[i] < activation:
            continue
        s = s_best[i]
        t = t_best[i]
        nx = (a[i, 0] + s * (b[i, 0] - a[i, 0])) - (obs_a[j, 0] + t * (obs_b[j, 0] - obs_a[j, 0]))
        ny = (a[i, 1] + s * (b[i, 1] - a[i, 1])) - (obs_a[j, 1] + t * (obs_b[j, 1] - obs_a[j, 1]))
        nz = (a[i, 2] + s * (b[i, 2] - a[i, 2])) - (obs_a[j, 2] + t * (obs_b[j, 2] - obs_a[j, 2]))
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        if norm < 1e-9:  # axes intersect: push apart along the segment midpoints
            nx = 0.5 * (a[i, 0] + b[i, 0] - obs_a[j, 0] - obs_b[j, 0])
            ny = 0.5 * (a[i, 1] + b[i, 1] - obs_a[j, 1] - obs_b[j, 1])
            nz = 0.5 * (a[i, 2] + b[i, 2] - obs_a[j, 2] - obs_b[j, 2])
            norm = max(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
        nx, ny, nz = nx / norm, ny / norm, nz / norm
        rt = 0.0
        for r in range(3):
            nr = nx if r == 0 else (ny if r == 1 else nz)
            v_own = (1.0 - s) * ends_vel[i, r] + s * ends_vel[n + i, r]
            v_obs = (1.0 - t) * obs_va[j, r] + t * obs_vb[j, r]
            rt += (v_own - v_obs) * nr
        for col in range(jac.shape[1]):
            jx = (1.0 - s) * ends_jac[i, 0, col] + s * ends_jac[n + i, 0, col]
            jy = (1.0 - s) * ends_jac[i, 1, col] + s * ends_jac[n + i, 1, col]
            jz = (1.0 - s) * ends_jac[i, 2, col] + s * ends_jac[n + i, 2, col]
            jac[k, col] = nx * jx + ny * jy + nz * jz
        rate[k] = rt
        gap[k] = d_best[i] - margin
        active[k] = True
        pair_own[k] = i
        pair_obstacle[k] = j
        k += 1
    return d_min, k


@njit(cache=True, nogil=True)
def capsule_ends_views(oMi, Jw, qd, local, out):
    """`ArmCapsules.update` straight from pinocchio's memory: endpoints p = R p_local + o,
    point Jacobians v − [p]ₓ ω (world axes) and velocities J q̇ (same formulas as the
    numpy path). `oMi` (njoints x 12: R
    column-major, t, `terms.vector_view`), `Jw` = `data.J` (WORLD), `local` (m x 4: the
    endpoint's parent joint, then its position in that joint's frame). Writes `out`, the
    packed `ArmCapsules` arrays: ends (m x 3), ends_vel (m x 3), ends_jac (m x 3 x 7)."""
    m = local.shape[0]
    nv = Jw.shape[1]
    ends = out[: 3 * m].reshape((m, 3))
    ends_vel = out[3 * m : 6 * m].reshape((m, 3))
    ends_jac = out[6 * m :].reshape((m, 3, nv))
    for e in range(m):
        parent = int(local[e, 0])
        Hs = oMi[parent]
        lx, ly, lz = local[e, 1], local[e, 2], local[e, 3]
        for r in range(3):
            ends[e, r] = (Hs[r] * lx + Hs[3 + r] * ly + Hs[6 + r] * lz) + Hs[9 + r]
        px, py, pz = ends[e, 0], ends[e, 1], ends[e, 2]
        for c in range(nv):
            if c < parent:  # joints after the endpoint's parent do not move it
                wx, wy, wz = Jw[3, c], Jw[4, c], Jw[5, c]
                ends_jac[e, 0, c] = Jw[0, c] - (py * wz - pz * wy)
                ends_jac[e, 1, c] = Jw[1, c] - (pz * wx - px * wz)
                ends_jac[e, 2, c] = Jw[2, c] - (px * wy - py * wx)
            else:
                ends_jac[e, 0, c] = 0.0
                ends_jac[e, 1, c] = 0.0
                ends_jac[e, 2, c] = 0.0
        for r in range(3):
            acc = 0.0
            for c in range(nv):
                acc += ends_jac[e, r, c] * qd[c]
            ends_vel[e, r] = acc


@njit(cache=True, nogil=True)
def distance_rows(
    caps_out, obs, obs_radius, exempt, consts, table_ends, rows, active, idx, do_pairs, do_table
):
    """`DistanceRows.update` after its skip test, in one call: clears `active`, fills the
    pair slots with `pair_rows` (if `do_pairs`) and the table slot (index `pairs`, if
    `do_table`; as `DistanceRows._table`). `caps_out`: the packed `ArmCapsules` arrays,
    `obs`: the packed obstacles (a, b, va, vb; m x 3 each), `consts`: table x_lo, x_hi,
    y_lo, y_hi, top [m], then n (capsules), pairs, activation distance, margin [m], the n
    own radii and the table endpoints' radii [m] (one array: numba's dispatch costs
    ~0.1 µs per argument); `rows`:
    the packed jac (slots x 7), rate, gap; `idx`: pair_own, pair_obstacle. Returns
    (min_distance [m], k pairs, table_height [m]; inf where not computed)."""
    n = int(consts[5])
    pairs = int(consts[6])
    activation, margin = consts[7], consts[8]
    r0 = 9  # where the radii start
    m2 = 2 * n
    slots = active.shape[0]
    nv = (caps_out.shape[0] // m2 - 6) // 3
    ends = caps_out[: 3 * m2].reshape((m2, 3))
    ends_vel = caps_out[3 * m2 : 6 * m2].reshape((m2, 3))
    ends_jac = caps_out[6 * m2 :].reshape((m2, 3, nv))
    jac = rows[: slots * nv].reshape((slots, nv))
    rate = rows[slots * nv : slots * (nv + 1)]
    gap = rows[slots * (nv + 1) : slots * (nv + 2)]
    for i in range(slots):
        active[i] = False
    d_min = np.inf
    k = 0
    if do_pairs:
        d_min, k = pair_rows(
            ends[:n],
            ends[n:],
            consts[r0 : r0 + n],
            obs[0],
            obs[1],
            obs_radius,
            exempt,
            ends_jac,
            ends_vel,
            obs[2],
            obs[3],
            pairs,
            activation,
            margin,
            jac,
            rate,
            gap,
            active,
            idx[0],
            idx[1],
        )
    height = np.inf
    t = table_ends.shape[0]
    if do_table and t > 0:
        e = 0
        low = ends[table_ends[0], 2] - consts[r0 + n]
        for q in range(1, t):  # the first lowest, as numpy's argmin
            lq = ends[table_ends[q], 2] - consts[r0 + n + q]
            if lq < low:
                e, low = q, lq
        end = table_ends[e]
        x, y, r = ends[end, 0], ends[end, 1], consts[r0 + n + e]
        if consts[0] - r <= x <= consts[1] + r and consts[2] - r <= y <= consts[3] + r:
            height = low - consts[4]
            for c in range(nv):
                jac[pairs, c] = ends_jac[end, 2, c]
            rate[pairs] = ends_vel[end, 2]
            gap[pairs] = height
            active[pairs] = True
    return d_min, k, height
