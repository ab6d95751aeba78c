"""The compiled observation path of the collision rows (`ArmCapsules` on pinocchio's
memory, `DistanceRows` in one kernel) against the numpy reference, tick by tick."""

from __future__ import annotations

import numpy as np
import pytest

from cafe.control import qp_kernel

pytestmark = pytest.mark.skipif(not qp_kernel.AVAILABLE, reason="numba kernels off")


def _arm(cfg, models, side):
    from cafe.control.collision import ArmCapsules
    from cafe.control.terms import ModelTerms

    terms = ModelTerms(models[side])
    return terms, ArmCapsules(models[side], cfg), np.asarray(cfg.robot.arms[side].home_q)


@pytest.mark.parametrize("seed", [0, 1])
def test_capsules_from_pinocchio_views_match_numpy(cfg, models, seed):
    """Endpoints, velocities and Jacobians (same array objects) equal the numpy path's to
    1e-12 [m, m/s] at random states, also after switching to another `Data`."""
    from cafe.control.collision import ArmCapsules
    from cafe.control.terms import ModelTerms

    rng = np.random.default_rng(seed)
    model = models["right"]
    caps, ref = ArmCapsules(model, cfg), ArmCapsules(model, cfg)
    ref.compiled = False
    held = (caps.ends, caps.ends_vel, caps.ends_jac)
    for terms in (ModelTerms(model), ModelTerms(model)):
        for _ in range(10):
            q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
            qd = rng.uniform(-2.0, 2.0, 7)
            terms.update(q, qd)
            caps.update(terms.data, qd)
            ref.update(terms.data, qd)
            assert caps._bound is terms.data
            for got, want in zip(held, (ref.ends, ref.ends_vel, ref.ends_jac), strict=True):
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_obstacles_are_packed_views(cfg, models):
    """`Obstacles.a/b/va/vb` are views onto `packed`, so in-place writes (as the bimanual
    controller's) reach the kernel."""
    from cafe.control.collision import ArmCapsules, Obstacles

    caps = ArmCapsules(models["left"], cfg)
    obs = Obstacles.join(caps, Obstacles.static(cfg))
    obs.a[:2] = 1.0
    obs.vb[-1] = 2.0
    assert (obs.packed[0, :2] == 1.0).all() and (obs.packed[3, -1] == 2.0).all()
    assert obs.packed.shape == (4, caps.n + 1, 3)


def test_bimanual_obstacles_follow_the_other_arm(cfg, models):
    """`BimanualController.compute` hands each arm the other arm's capsules as they are
    this tick (a, b, va, vb in one copy from `ArmCapsules.ends_ab`, which is the same memory
    as `ends` / `ends_vel`), the static shapes after them unchanged."""
    from types import SimpleNamespace

    import pinocchio as pin

    from cafe.control.bimanual import BimanualController

    bi = BimanualController(models, cfg)
    rng = np.random.default_rng(3)
    taus = {s: np.zeros(7) for s in bi.arms}
    static = {
        s: bi._obstacles[s].packed[:, bi.arms[bi.other[s]].capsules.n :].copy() for s in bi.arms
    }
    for _ in range(3):
        states = {}
        for s in bi.arms:
            q = np.asarray(cfg.robot.arms[s].home_q) + rng.uniform(-0.2, 0.2, 7)
            states[s] = SimpleNamespace(q=q, qd=rng.uniform(-0.5, 0.5, 7))
        bi.observe(states)
        targets = {}
        for s in bi.arms:
            p, R = bi.tcp(s)
            targets[s] = pin.SE3(R.copy(), p + 0.01)
        bi.compute(states, targets, taus)
        for s in bi.arms:
            caps, obs = bi.arms[bi.other[s]].capsules, bi._obstacles[s]
            n = caps.n
            assert np.shares_memory(caps.ends_ab, caps.ends)
            np.testing.assert_array_equal(obs.a[:n], caps.ends[:n])
            np.testing.assert_array_equal(obs.b[:n], caps.ends[n:])
            np.testing.assert_array_equal(obs.va[:n], caps.ends_vel[:n])
            np.testing.assert_array_equal(obs.vb[:n], caps.ends_vel[n:])
            np.testing.assert_array_equal(obs.packed[:, n:], static[s])
            assert np.abs(obs.va[:n]).max() > 0.0  # the other arm was moving


def _far_sphere():
    from cafe.control.collision import Obstacles

    p = np.array([[3.0, 0.0, 1.0]])
    return Obstacles(p, p.copy(), np.zeros((1, 3)), np.zeros((1, 3)), np.array([0.1]))


@pytest.mark.parametrize("scene", ["other_arm_and_torso", "far_sphere", "none"])
def test_compiled_distance_rows_match_numpy_tick_by_tick(cfg, models, scene):
    """200 ticks of both arms swinging in towards each other and down to the table: every
    slot (`active`, `jac`, `rate`, `gap`), `min_distance`, `table_height` and the pair
    names equal the numpy path's (1e-12), through the search-skipping ticks too."""
    from cafe.control.collision import DistanceRows, Obstacles

    left, right = _arm(cfg, models, "left"), _arm(cfg, models, "right")
    rows = {}
    for compiled in (True, False):
        rows[compiled] = DistanceRows(cfg, left[1])
        rows[compiled].compiled = compiled
    static = Obstacles.static(cfg)
    obstacles = {
        "other_arm_and_torso": Obstacles.join(right[1], static),
        "far_sphere": _far_sphere(),
        "none": None,
    }[scene]
    n = left[1].n
    seen = {"pairs": 0, "skipped": 0, "table": 0}
    dt = 1.0 / cfg.control.rate_hz
    prev = np.inf
    for tick in range(200):
        t = tick * dt
        # Shoulder/elbow swing towards the middle and the hand towards the table.
        amp = np.array([0.9, 0.7, 0.5, -0.8, 0.4, 0.9, 0.3])  # [rad]
        wave = amp * np.sin(3 * np.pi * t)
        dwave = amp * 3 * np.pi * np.cos(3 * np.pi * t)
        for terms, caps, home in (left, right):
            s = 1.0 if caps is left[1] else -1.0  # mirrored: towards each other
            terms.update(home + s * wave, s * dwave)
            caps.update(terms.data, s * dwave)
        if scene == "other_arm_and_torso":
            obstacles.a[:n], obstacles.b[:n] = right[1].ends[:n], right[1].ends[n:]
            obstacles.va[:n], obstacles.vb[:n] = right[1].ends_vel[:n], right[1].ends_vel[n:]
        for d in rows.values():
            d.update(obstacles)
        got, ref = rows[True], rows[False]
        np.testing.assert_array_equal(got.active, ref.active)
        for name in ("jac", "rate", "gap"):
            np.testing.assert_allclose(getattr(got, name), getattr(ref, name), atol=1e-12)
        assert got.min_distance == pytest.approx(ref.min_distance, abs=1e-12)
        assert got.table_height == pytest.approx(ref.table_height, abs=1e-12)
        assert got.pair_names == ref.pair_names
        seen["pairs"] += bool(got.active[: got.pairs].any())
        # A skipped search: the bound only shrank by the per-tick step.
        seen["skipped"] += bool(prev - got.min_distance == pytest.approx(got._shrink_per_tick))
        prev = got.min_distance
        seen["table"] += bool(got.active[-1])
    assert seen["table"] > 0
    if scene == "other_arm_and_torso":
        assert seen["pairs"] > 0
    else:
        assert seen["pairs"] == 0
    if scene != "none":
        assert seen["skipped"] > 0  # both branches of the search test were compared


def test_pair_search_matches_numpy_on_random_capsule_clouds(cfg, models):
    """The compiled search (with its skip bound) against `_pairs_numpy` on 200 random
    clouds of own and obstacle capsules, dense enough for ties of the best obstacle,
    crossing axes and many active pairs: same slots, numbers to 1e-12."""
    from cafe.control.collision import ArmCapsules, DistanceRows, Obstacles

    rng = np.random.default_rng(11)
    caps = ArmCapsules(models["left"], cfg)
    n = caps.n
    for trial in range(200):
        scale = 0.3 if trial % 2 else 1.0
        caps.ends[:] = rng.uniform(-scale, scale, caps.ends.shape)
        caps.ends_vel[:] = rng.normal(size=caps.ends_vel.shape)
        caps.ends_jac[:] = rng.normal(size=caps.ends_jac.shape)
        m = int(rng.integers(1, 12))
        a = rng.uniform(-scale, scale, (m, 3))
        b = a + rng.uniform(-0.5, 0.5, (m, 3)) * (rng.random((m, 1)) < 0.8)  # some spheres
        if trial % 5 == 0:
            caps.ends[n + 1] = caps.ends[1]  # an own sphere on an obstacle's axis
            a[0], b[0] = caps.ends[1] - 0.1, caps.ends[1] + 0.1
        obs = Obstacles(
            a,
            b,
            rng.normal(size=(m, 3)),
            rng.normal(size=(m, 3)),
            rng.uniform(0.01, 0.1, m),
            rng.random(m) < 0.3,
        )
        got, ref = DistanceRows(cfg, caps), DistanceRows(cfg, caps)
        got.update(obs)
        ref.compiled = False
        ref.update(obs)
        np.testing.assert_array_equal(got.active, ref.active)
        assert got.pair_names == ref.pair_names
        assert got.min_distance == pytest.approx(ref.min_distance, abs=1e-12)
        for name in ("jac", "rate", "gap"):
            np.testing.assert_allclose(getattr(got, name), getattr(ref, name), atol=1e-12)
