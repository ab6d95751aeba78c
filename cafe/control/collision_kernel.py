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
    `pair_obstacle`) like `DistanceRows._pairs_numpy`; returns (min_distance [m], k)."""
    n = a.shape[0]
    m = obs_a.shape[0]
    dist = np.empty((n, m))
    S = np.empty((n, m))
    T = np.empty((n, m))
    d_min = np.inf
    for i in range(n):
        p1x, p1y, p1z = a[i, 0], a[i, 1], a[i, 2]
        d1x, d1y, d1z = b[i, 0] - p1x, b[i, 1] - p1y, b[i, 2] - p1z
        aa = d1x * d1x + d1y * d1y + d1z * d1z
        for j in range(m):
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
            dist[i, j] = d
            S[i, j] = s
            T[i, j] = t
            if d < d_min:
                d_min = d
    # One candidate per own capsule (its closest obstacle), the closest `pairs` get slots.
    best = np.empty(n, dtype=np.int64)
    d_best = np.empty(n)
    for i in range(n):
        jb = 0
        for j in range(1, m):
            if dist[i, j] < dist[i, jb]:
                jb = j
        best[i] = jb
        d_best[i] = dist[i, jb]
    order = np.argsort(d_best, kind="mergesort")  # stable, as numpy's small-array sort
    k = 0
    for q in range(min(pairs, n)):
        i = order[q]
        if not d_best[i] < activation:
            continue
        j = best[i]
        s = S[i, j]
        t = T[i, j]
        diff = np.empty(3)
        for r in range(3):
            p1 = a[i, r] + s * (b[i, r] - a[i, r])
            p2 = obs_a[j, r] + t * (obs_b[j, r] - obs_a[j, r])
            diff[r] = p1 - p2
        norm = np.sqrt(diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2])
        if norm < 1e-9:  # axes intersect: push apart along the segment midpoints
            for r in range(3):
                diff[r] = 0.5 * (a[i, r] + b[i, r] - obs_a[j, r] - obs_b[j, r])
            norm = max(np.sqrt(diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2]), 1e-12)
        rt = 0.0
        for r in range(3):
            nr = diff[r] / norm
            v_own = (1.0 - s) * ends_vel[i, r] + s * ends_vel[n + i, r]
            v_obs = (1.0 - t) * obs_va[j, r] + t * obs_vb[j, r]
            rt += (v_own - v_obs) * nr
            diff[r] = nr
        for col in range(jac.shape[1]):
            acc = 0.0
            for r in range(3):
                acc += diff[r] * ((1.0 - s) * ends_jac[i, r, col] + s * ends_jac[n + i, r, col])
            jac[k, col] = acc
        rate[k] = rt
        gap[k] = d_best[i] - margin
        active[k] = True
        pair_own[k] = i
        pair_obstacle[k] = j
        k += 1
    return d_min, k


@njit(cache=True, nogil=True)
def capsule_ends(H, slot, local, chain, Jw, qd, ends, ends_jac, ends_vel):
    """`ArmCapsules.update` after the joint placements `H` (homogeneous, one per joint)
    are copied: endpoints p = R p_local + o, point Jacobians v − [p]ₓ ω (world axes,
    masked by `chain`) and velocities J q̇ (same formulas as the numpy path)."""
    m = slot.shape[0]
    nv = Jw.shape[1]
    for e in range(m):
        Hs = H[slot[e]]
        for r in range(3):
            ends[e, r] = (
                Hs[r, 0] * local[e, 0] + Hs[r, 1] * local[e, 1] + Hs[r, 2] * local[e, 2]
            ) + Hs[r, 3]
        px, py, pz = ends[e, 0], ends[e, 1], ends[e, 2]
        for c in range(nv):
            wx, wy, wz = Jw[3, c], Jw[4, c], Jw[5, c]
            mask = chain[e, 0, c]
            ends_jac[e, 0, c] = (Jw[0, c] - (py * wz - pz * wy)) * mask
            ends_jac[e, 1, c] = (Jw[1, c] - (pz * wx - px * wz)) * mask
            ends_jac[e, 2, c] = (Jw[2, c] - (px * wy - py * wx)) * mask
        for r in range(3):
            acc = 0.0
            for c in range(nv):
                acc += ends_jac[e, r, c] * qd[c]
            ends_vel[e, r] = acc


@njit(cache=True, nogil=True)
def capsule_ends_views(oMi, Jw, qd, local, out):
    """`capsule_ends` straight from pinocchio's memory: `oMi` (njoints x 12: R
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
    caps_out,
    n,
    obs,
    obs_radius,
    exempt,
    consts,
    table_ends,
    rows,
    active,
    idx,
    pairs,
    activation,
    margin,
    do_pairs,
    do_table,
):
    """`DistanceRows.update` after its skip test, in one call: clears `active`, fills the
    pair slots with `pair_rows` (if `do_pairs`) and the table slot (index `pairs`, if
    `do_table`; as `DistanceRows._table`). `caps_out`: the packed `ArmCapsules` arrays
    (n capsules), `obs`: the packed obstacles (a, b, va, vb; m x 3 each), `consts`: table
    x_lo, x_hi, y_lo, y_hi, top [m], the own radii (n), the table endpoints' radii; `rows`:
    the packed jac (slots x 7), rate, gap; `idx`: pair_own, pair_obstacle. Returns
    (min_distance [m], k pairs, table_height [m]; inf where not computed)."""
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
            consts[5 : 5 + n],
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
        low = ends[table_ends[0], 2] - consts[5 + n]
        for q in range(1, t):  # the first lowest, as numpy's argmin
            lq = ends[table_ends[q], 2] - consts[5 + n + q]
            if lq < low:
                e, low = q, lq
        end = table_ends[e]
        x, y, r = ends[end, 0], ends[end, 1], consts[5 + n + e]
        if consts[0] - r <= x <= consts[1] + r and consts[2] - r <= y <= consts[3] + r:
            height = low - consts[4]
            for c in range(nv):
                jac[pairs, c] = ends_jac[end, 2, c]
            rate[pairs] = ends_vel[end, 2]
            gap[pairs] = height
            active[pairs] = True
    return d_min, k, height
