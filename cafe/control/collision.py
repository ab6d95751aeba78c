"""Capsule shapes of an arm and the linearised distance rows the QP keeps (arm–arm,
arm–torso, gripper–table).

Each arm carries capsules (a segment a–b swept by a sphere of radius r) fixed to frames of
its pinocchio model (`control.collision.capsules` in the YAML; the same list for both
arms). Every tick, at the measured state:

- `ArmCapsules.update` gives the world endpoints, their velocities and point Jacobians
  (LOCAL_WORLD_ALIGNED, linear part) from the joint placements and Jacobians pinocchio
  already computed (`pin.computeAllTerms`);
- `DistanceRows.update` computes the closest points of every own capsule to every
  obstacle capsule (the other arm's, moving with its current velocity, and the static
  ones: the torso) and gives the `pairs` closest pairs within `activation_distance` a row
  of the QP, plus one row for the table top below the gripper.

A row c describes the signed rate of a distance d_c [m] along the unit normal n̂ (from the
obstacle's closest point to the own one):

    ḋ_c(q̇) = a_c q̇ − n̂ᵀ v_obstacle,    a_c = n̂ᵀ J_point(q)   (1 x 7)

and the QP bounds it at each predicted step k, with the distance drifting at today's rate
(d̄_k = d + t_k ḋ_c):

    ḋ_c,k ≥ −(floor_c + sign(g) √(2 a_c |g|)),   g = d̄_k − margin   (arms: signed root,
                                                                     beyond the margin the
                                                                     arms must separate)
    table: g = max(d̄_k, 0), floor = the approach speed allowed at contact.

I.e. the approach slows down so that it can still stop at the margin with a deceleration
a_c — the same braking-distance logic as for the joint limits. Shapes and numbers come from
the YAML; nothing here allocates per tick beyond numpy temporaries of a few dozen floats.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from cafe.config.models import CafeConfig
from cafe.control import collision_kernel, qp_kernel
from cafe.control.errors import ControlSetupError
from cafe.control.terms import NV, SE3_PARTS, vector_view

_EPS = 1e-12


class ArmCapsules:
    """The capsules of one arm: world endpoints `ends` (2n x 3: the a's, then the b's)
    [m], their velocities `ends_vel` [m/s] and point Jacobians `ends_jac` (2n x 3 x 7,
    world axes), and `radius` (n) [m]."""

    def __init__(self, model: pin.Model, cfg: CafeConfig) -> None:
        caps = cfg.control.collision.capsules
        self.names = [c.name for c in caps]
        self.n = len(caps)
        self.radius = np.array([c.radius for c in caps], dtype=float)
        self.vs_static = np.array([c.static for c in caps], dtype=bool)
        """Which capsules are also checked against the static shapes."""
        parents, local = [], []
        for end in [c.a for c in caps] + [c.b for c in caps]:
            if not model.existFrame(end.frame):
                raise ControlSetupError(
                    f"control.collision.capsules: frame '{end.frame}' not in the arm model"
                )
            f = model.frames[model.getFrameId(end.frame)]
            parents.append(int(f.parentJoint))
            local.append(f.placement.act(np.asarray(end.p, dtype=float)))
        self._parent = np.array(parents, dtype=int)
        self._joints = sorted(set(parents))
        """Joints whose placement and Jacobian the endpoints need."""
        self._slot = np.array([self._joints.index(j) for j in parents], dtype=int)
        self._local = np.array(local).reshape(-1, 3)
        m = 2 * self.n
        self._lever = np.zeros((m, 3, 1))
        # Column mask of the point Jacobians: joint c moves an endpoint whose parent joint
        # (pinocchio index, 1-based) is ≥ c + 1 (a serial arm).
        self._chain = (np.arange(NV)[None, None, :] < self._parent[:, None, None]).astype(float)
        self._H = np.zeros((len(self._joints), 4, 4))
        self._R = self._H[:, :3, :3]
        self._o = self._H[:, :3, 3]
        self._out = np.zeros(m * (6 + 3 * NV))
        """`ends`, `ends_vel`, `ends_jac`, packed (`collision_kernel.capsule_ends_views`)."""
        self.ends = self._out[: 3 * m].reshape(m, 3)
        self.ends_vel = self._out[3 * m : 6 * m].reshape(m, 3)
        self.ends_jac = self._out[6 * m :].reshape(m, 3, NV)
        self.ends_ab = self._out[: 6 * m].reshape(4, self.n, 3)
        """The same numbers as (a, b, va, vb) per capsule (n x 3 each): the layout of
        `Obstacles.packed`, so another arm's obstacles take them in one copy."""
        self._parent_local = np.concatenate([self._parent[:, None], self._local], axis=1)
        """Per endpoint: parent joint, position in its frame [m]."""
        self._bound: pin.Data | None = None
        self._views: tuple[np.ndarray, np.ndarray] | None = None
        gen = np.zeros((3, 3, 3))  # [p]ₓ = Σ_k p_k gen[k]
        gen[0, 1, 2], gen[0, 2, 1] = -1.0, 1.0
        gen[1, 0, 2], gen[1, 2, 0] = 1.0, -1.0
        gen[2, 0, 1], gen[2, 1, 0] = -1.0, 1.0
        self._skew_gen = gen.reshape(3, 9)
        self._skew = np.zeros((m, 3, 3))
        self.model = model
        self.compiled = qp_kernel.AVAILABLE
        """`update` runs `collision_kernel.capsule_ends_views` on pinocchio's memory."""

    @property
    def a(self) -> np.ndarray:
        return self.ends[: self.n]

    @property
    def b(self) -> np.ndarray:
        return self.ends[self.n :]

    def update(self, data: pin.Data, qd: np.ndarray) -> None:
        """Endpoints, velocities and Jacobians from `data` (after `computeAllTerms` at the
        state (q, q̇ [rad/s]))."""
        if self.compiled:
            if data is not self._bound:  # pinocchio's memory of this Data, once
                oMi = vector_view(data.oMi, 12, SE3_PARTS)
                self._views = None if oMi is None else (oMi, data.J)
                self._bound = data
            if self._views is not None:
                oMi, Jw = self._views
                collision_kernel.capsule_ends_views(oMi, Jw, qd, self._parent_local, self._out)
                return
        # numpy: the reference, and the path where pinocchio's memory is not one vector
        H, oMi = self._H, data.oMi
        for i, j in enumerate(self._joints):
            H[i] = oMi[j].homogeneous  # one copy per joint instead of two
        sl = self._slot
        np.matmul(self._R[sl], self._local[:, :, None], out=self._lever)
        np.add(self._lever[:, :, 0], self._o[sl], out=self.ends)
        # data.J (WORLD): column c is the twist (v at the world origin, ω) of joint c's
        # motion; a point p on a body after joint j moves with v + ω × p for columns ≤ j.
        Jw = data.J  # 6 x 7, one read instead of a getJointJacobian per joint
        # v_p = v + ω × p = v − [p]ₓ ω: all endpoints' skew matrices in one product with
        # the constant generators, then one batched matmul (4 numpy calls instead of 12).
        J = self.ends_jac
        np.dot(self.ends, self._skew_gen, out=self._skew.reshape(-1, 9))
        np.matmul(self._skew, Jw[3:], out=J)
        np.subtract(Jw[:3], J, out=J)
        J *= self._chain  # joints after the endpoint's parent do not move it
        np.matmul(J, qd, out=self.ends_vel)


@dataclass
class Obstacles:
    """Capsules another arm's QP must keep away from, world frame: endpoints `a`, `b`
    (m x 3) [m], endpoint velocities `va`, `vb` [m/s] (zero for static shapes), `radius`
    (m) [m]."""

    a: np.ndarray
    b: np.ndarray
    va: np.ndarray
    vb: np.ndarray
    radius: np.ndarray
    is_static: np.ndarray | None = None
    """Which obstacles are static shapes (None: all of them)."""
    packed: np.ndarray = field(init=False, repr=False)
    """(4 x m x 3): a, b, va, vb, which are views onto it (write them in place)."""

    def __post_init__(self) -> None:
        m = np.asarray(self.radius).size
        self.packed = np.empty((4, m, 3))
        for i, x in enumerate((self.a, self.b, self.va, self.vb)):
            self.packed[i] = np.asarray(x, dtype=float).reshape(m, 3)
        self.a, self.b, self.va, self.vb = self.packed
        self.radius = np.ascontiguousarray(self.radius, dtype=float)

    @staticmethod
    def static(cfg: CafeConfig) -> Obstacles:
        st = cfg.control.collision.static
        a = np.array([s.a for s in st], dtype=float).reshape(-1, 3)
        b = np.array([s.b for s in st], dtype=float).reshape(-1, 3)
        z = np.zeros_like(a)
        radius = np.array([s.radius for s in st], dtype=float)
        return Obstacles(a, b, z, z.copy(), radius, np.ones(radius.size, dtype=bool))

    @staticmethod
    def join(arm: ArmCapsules | None, static: Obstacles) -> Obstacles:
        """The other arm's capsules (moving with their current velocity) plus `static`."""
        if arm is None:
            return static
        n = arm.n
        return Obstacles(
            np.concatenate([arm.ends[:n], static.a]),
            np.concatenate([arm.ends[n:], static.b]),
            np.concatenate([arm.ends_vel[:n], static.va]),
            np.concatenate([arm.ends_vel[n:], static.vb]),
            np.concatenate([arm.radius, static.radius]),
            np.concatenate([np.zeros(n, dtype=bool), np.ones(static.radius.size, dtype=bool)]),
        )


def closest_points(p1, q1, p2, q2) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (s, t) ∈ [0, 1]² of the closest points p1 + s (q1 − p1) and
    p2 + t (q2 − p2) of segments, broadcast over leading axes (Ericson, Real-Time Collision
    Detection §5.1.9, in few array operations: after clamping t, s is recomputed as the
    closest point to p2 + t d2, which covers the clamped, parallel and point cases)."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = (d1 * d1).sum(axis=-1)
    e = (d2 * d2).sum(axis=-1)
    f = (d2 * r).sum(axis=-1)
    c = (d1 * r).sum(axis=-1)
    b = (d1 * d2).sum(axis=-1)
    a_safe = np.maximum(a, _EPS)
    e_safe = np.maximum(e, _EPS)
    denom = np.maximum(a * e - b * b, _EPS)
    s = np.minimum(np.maximum((b * f - c * e) / denom, 0.0), 1.0)
    t = np.minimum(np.maximum((b * s + f) / e_safe, 0.0), 1.0)
    s = np.minimum(np.maximum((b * t - c) / a_safe, 0.0), 1.0)
    return s, t


def capsule_distances(a1, b1, r1, a2, b2, r2):
    """Surface distances (n1 x n2) [m] between capsules (a1, b1, r1) and (a2, b2, r2), and
    the closest-point parameters s (on 1), t (on 2) and points p1, p2."""
    A1, B1 = a1[:, None, :], b1[:, None, :]
    A2, B2 = a2[None, :, :], b2[None, :, :]
    s, t = closest_points(A1, B1, A2, B2)
    p1 = A1 + s[..., None] * (B1 - A1)
    p2 = A2 + t[..., None] * (B2 - A2)
    diff = p1 - p2
    dist = np.sqrt((diff * diff).sum(axis=-1))
    dist -= r1[:, None]
    dist -= r2[None, :]
    return dist, s, t, p1, p2


class DistanceRows:
    """The distance rows of one arm's QP (`slots` = collision pairs + 1 table row), refilled
    every tick. Arrays per slot: `jac` (a_c, 1 x 7 each), `rate` (ḋ_c now [m/s]), `gap`
    (d_c − margin [m]), `two_brake` (2 a_c [m/s²]), `floor` [m/s], `one_sided` (gap
    clipped at 0), `active`. `min_distance`: smallest surface distance to any obstacle
    capsule this tick [m] (inf without obstacles); `table_height` of the lowest gripper
    capsule above the table top [m] (inf when not above the table)."""

    def __init__(self, cfg: CafeConfig, capsules: ArmCapsules) -> None:
        cc = cfg.control
        col, imp = cc.collision, cc.impact
        self.caps = capsules
        self.collision_enabled = bool(col.enabled) and capsules.n > 0
        self.impact_enabled = bool(imp.enabled) and capsules.n > 0
        self.pairs = int(col.pairs)
        self.slots = self.pairs + 1
        self.margin = float(col.margin)
        self.activation = float(col.activation_distance)
        self._shrink_per_tick = float(col.max_closing_speed) / float(cc.rate_hz)
        """How much any distance can shrink per tick, at most [m]."""
        self._lower_bound = -np.inf
        """A lower bound of this tick's smallest distance, from the last computed one."""
        self._last_obstacles: Obstacles | None = None
        k = self.slots
        self._rows = np.zeros(k * (NV + 2))
        """`jac`, `rate`, `gap`, packed (`collision_kernel.distance_rows`)."""
        self.jac = self._rows[: k * NV].reshape(k, NV)
        self.rate = self._rows[k * NV : k * (NV + 1)]
        self.gap = self._rows[k * (NV + 1) :]
        self.two_brake = np.zeros(k)
        self.two_brake[: self.pairs] = 2.0 * col.brake_acceleration
        self.two_brake[-1] = 2.0 * imp.brake_acceleration
        self.floor = np.zeros(k)
        self.floor[-1] = imp.approach_speed
        self.one_sided = np.zeros(k, dtype=bool)
        self.one_sided[-1] = True
        self.active = np.zeros(k, dtype=bool)
        self.slack_weight = np.full(k, col.slack_weight)
        self.slack_weight[-1] = imp.slack_weight
        self._pair_own = np.zeros(0, dtype=int)
        self._pair_obstacle = np.zeros(0, dtype=int)
        self._idx = np.zeros((2, self.pairs), dtype=np.int64)
        self._own_buf, self._obstacle_buf = self._idx
        self._idx_k = [(self._own_buf[:k], self._obstacle_buf[:k]) for k in range(self.pairs + 1)]
        """(pair_own, pair_obstacle) views of the first k slots, for every k."""
        self.compiled = qp_kernel.AVAILABLE
        """The pair search runs `collision_kernel.pair_rows` (else `_pairs_numpy`)."""
        self._exempt_key: tuple | None = None
        self._exempt_src: object = self  # the `is_static` array last seen (none yet)
        self._exempt_add: np.ndarray | None = None
        self.min_distance = np.inf
        self.table_height = np.inf
        table = cfg.robot.sim.table
        self.table_top = table.center[2] + table.size[2] / 2
        half = np.asarray(table.size[:2], dtype=float) / 2
        self._table_lo = np.asarray(table.center[:2]) - half
        self._table_hi = np.asarray(table.center[:2]) + half
        names = capsules.names
        missing = [n for n in imp.capsules if n not in names]
        if missing and self.impact_enabled:
            raise ControlSetupError(
                f"control.impact.capsules: {missing} not in control.collision.capsules"
            )
        self._table_caps = np.array([names.index(n) for n in imp.capsules if n in names], dtype=int)
        self._table_ends = np.concatenate([self._table_caps, self._table_caps + capsules.n])
        """Endpoint rows (of `ArmCapsules.ends`) checked against the table."""
        self._table_radius = np.concatenate([capsules.radius[self._table_caps]] * 2)
        self._x_lo, self._y_lo = (float(v) for v in self._table_lo)
        self._x_hi, self._y_hi = (float(v) for v in self._table_hi)
        self._consts = np.concatenate(
            [
                [self._x_lo, self._x_hi, self._y_lo, self._y_hi, self.table_top],
                [capsules.n, self.pairs, self.activation, self.margin],
                capsules.radius,
                self._table_radius,
            ]
        )
        """The compiled kernel's constants: table bounds and top [m], capsules, pairs,
        activation distance and margin [m], own and table radii [m]."""
        self._table_ends_i = self._table_ends.astype(np.int64)
        self._no_obstacles = Obstacles(*np.zeros((4, 1, 3)), np.zeros(1))
        """A placeholder for ticks without a pair search (the kernel's types stay fixed)."""
        self._no_exempt = np.zeros((capsules.n, 1))

    def invalidate(self) -> None:
        """Forget the distance history (after a reset: the arms may have jumped)."""
        self._lower_bound = -np.inf
        self._last_obstacles = None

    def clear(self) -> None:
        self.active[:] = False
        self._pair_own = self._pair_obstacle = np.zeros(0, dtype=int)
        self.min_distance = np.inf
        self.table_height = np.inf

    def update(self, obstacles: Obstacles | None) -> None:
        """Fill the rows from the own capsules (already updated) and `obstacles`."""
        if self.compiled:
            self._update_compiled(obstacles)
            return
        self.clear()
        caps = self.caps
        search, lower = self._search_needed(obstacles)
        if search:
            self._pairs(caps, obstacles)
            self._lower_bound = self.min_distance
        elif lower < np.inf:
            self.min_distance = lower
        if self.impact_enabled:
            self._table(caps)

    def _search_needed(self, obstacles: Obstacles | None) -> tuple[bool, float]:
        """Whether the pair search must run this tick, and the lower bound on the distance
        it would find (inf: collision rows off or no obstacles). Far from everything, no
        pair can have come within the activation distance since the last search: skipped
        (rows inactive)."""
        if not (self.collision_enabled and obstacles is not None and obstacles.radius.size):
            return False, np.inf
        if obstacles is not self._last_obstacles:  # another set: nothing is known
            self._lower_bound = -np.inf
            self._last_obstacles = obstacles
        self._lower_bound -= self._shrink_per_tick
        return self._lower_bound < self.activation, self._lower_bound

    def _update_compiled(self, obstacles: Obstacles | None) -> None:
        """`update` in one `collision_kernel.distance_rows` call (same skip test, slots and
        numbers as the numpy path: `clear`, `_pairs_numpy`, `_table`)."""
        search, lower = self._search_needed(obstacles)
        if search:
            d_min, _, height = self._kernel(obstacles, True, self.impact_enabled)
            self.min_distance = self._lower_bound = d_min
        else:
            _, _, height = self._kernel(self._no_obstacles, False, self.impact_enabled)
            self.min_distance = lower
        self.table_height = height

    def _kernel(self, obs: Obstacles, search: bool, table: bool) -> tuple[float, int, float]:
        """One `collision_kernel.distance_rows` call (`obs`: searched if `search`)."""
        caps = self.caps
        exempt = self._exempt(caps, obs) if search else self._no_exempt
        d_min, k, height = collision_kernel.distance_rows(
            caps._out,
            obs.packed,
            obs.radius,
            exempt,
            self._consts,
            self._table_ends_i,
            self._rows,
            self.active,
            self._idx,
            search,
            table,
        )
        self._pair_own, self._pair_obstacle = self._idx_k[k]
        return d_min, k, height

    def _pairs(self, caps: ArmCapsules, obs: Obstacles) -> None:
        """The pair slots against `obs` (the table slot cleared)."""
        if not self.compiled:
            self._pairs_numpy(caps, obs)
            return
        if caps is self.caps:  # the tick's kernel (so the controller's warm-up compiles it)
            self.min_distance = float(self._kernel(obs, True, False)[0])
            return
        d_min, k = collision_kernel.pair_rows(
            caps.a,
            caps.b,
            caps.radius,
            obs.a,
            obs.b,
            obs.radius,
            self._exempt(caps, obs),
            caps.ends_jac,
            caps.ends_vel,
            obs.va,
            obs.vb,
            self.pairs,
            self.activation,
            self.margin,
            self.jac,
            self.rate,
            self.gap,
            self.active,
            self._own_buf,
            self._obstacle_buf,
        )
        self.min_distance = float(d_min)
        self._pair_own = self._own_buf[:k]
        self._pair_obstacle = self._obstacle_buf[:k]

    def _pairs_numpy(self, caps: ArmCapsules, obs: Obstacles) -> None:
        """`_pairs` with numpy (the reference of the compiled `pair_rows`)."""
        n = caps.n
        dist, s, t, p1, p2 = capsule_distances(
            caps.a, caps.b, caps.radius, obs.a, obs.b, obs.radius
        )
        dist += self._exempt(caps, obs)
        self.min_distance = float(dist.min())
        # One candidate per own capsule (its closest obstacle), the closest `pairs` of
        # those get the slots: no capsule is left out because another one is closer.
        rows = np.arange(n)
        best = np.argmin(dist, axis=1)
        d_best = dist[rows, best]
        order = np.argsort(d_best)[: self.pairs]
        order = order[d_best[order] < self.activation]
        k = order.size
        self._pair_own = order
        self._pair_obstacle = best[order]
        if k == 0:
            return
        i, j = order, best[order]
        diff = p1[i, j] - p2[i, j]
        norm = np.sqrt((diff * diff).sum(axis=1))
        degenerate = norm < 1e-9
        if degenerate.any():  # axes intersect: push apart along the segment midpoints
            mid = 0.5 * (caps.a[i] + caps.b[i] - obs.a[j] - obs.b[j])
            diff[degenerate] = mid[degenerate]
            norm = np.maximum(np.sqrt((diff * diff).sum(axis=1)), 1e-12)
        nrm = diff / norm[:, None]
        si, tj = s[i, j][:, None], t[i, j][:, None]
        J = (1.0 - si[:, :, None]) * caps.ends_jac[i] + si[:, :, None] * caps.ends_jac[n + i]
        v_own = (1.0 - si) * caps.ends_vel[i] + si * caps.ends_vel[n + i]
        v_obs = (1.0 - tj) * obs.va[j] + tj * obs.vb[j]
        self.jac[:k] = np.matmul(nrm[:, None, :], J)[:, 0]
        self.rate[:k] = ((v_own - v_obs) * nrm).sum(axis=1)
        self.gap[:k] = d_best[order] - self.margin
        self.active[:k] = True

    def _exempt(self, caps: ArmCapsules, obs: Obstacles) -> np.ndarray:
        """0 or inf per (own capsule, obstacle): capsules with `static: false` ignore the
        static obstacles (cached per obstacle layout)."""
        if obs.is_static is self._exempt_src and self._exempt_add is not None:
            if self._exempt_add.shape[1] == obs.radius.size:  # the layout of last tick
                return self._exempt_add
        st_key = None if obs.is_static is None else obs.is_static.tobytes()
        key = (st_key, obs.radius.size)
        self._exempt_src = obs.is_static
        if key != self._exempt_key or self._exempt_add is None:
            st = np.ones(obs.radius.size, dtype=bool) if obs.is_static is None else obs.is_static
            add = np.zeros((caps.n, obs.radius.size))
            add[np.ix_(~caps.vs_static, st)] = np.inf
            self._exempt_key, self._exempt_add = key, add
        return self._exempt_add

    @property
    def pair_names(self) -> list[tuple[str, int]]:
        """(own capsule name, obstacle index) of each active pair slot of the last tick."""
        names = self.caps.names
        return [
            (names[int(i)], int(j))
            for i, j in zip(self._pair_own, self._pair_obstacle, strict=True)
        ]

    def _table(self, caps: ArmCapsules) -> None:
        ends = caps.ends[self._table_ends]
        low = ends[:, 2] - self._table_radius
        e = int(low.argmin())
        x, y = float(ends[e, 0]), float(ends[e, 1])
        r = float(self._table_radius[e])
        if not (self._x_lo - r <= x <= self._x_hi + r and self._y_lo - r <= y <= self._y_hi + r):
            return
        h = float(low[e]) - self.table_top
        self.table_height = h
        slot = self.pairs
        end = int(self._table_ends[e])
        self.jac[slot] = caps.ends_jac[end, 2]
        self.rate[slot] = float(caps.ends_vel[end, 2])
        self.gap[slot] = h
        self.active[slot] = True
