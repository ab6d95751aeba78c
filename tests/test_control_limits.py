"""The limits a real Franka enforces, on every tick of both arms, lock-step (issue 11).

A Franka stops on any joint-velocity, torque or torque-rate violation, even for one
millisecond, checking the torque rate on the gravity-free command τ − g(q) at 1 kHz. Each
scenario of cafe/teleop/limit_scenarios.py runs both arms under one
`BimanualController` and checks, on every tick — on the QP's own output (τ_qp = M q̈_0 + h
and its predicted q̇ + Δt q̈_0, before the final guard) and on the command after it:
|q̇| < q̇_max, q inside MuJoCo's hard limits, |τ| ≤ τ_max, |Δ(τ − g)| ≤ τ̇_max · 1 ms; the
arms' capsules never closer than the configured margin (5 mm tolerance) and no MuJoCo
contact between the arms. Scenarios are shortened to what shows the behaviour (the bench
runs them in full). OSQP's time limit is raised (wall clock) except where a fallback is
forced on purpose.
"""

from dataclasses import replace

import numpy as np
import pytest

from cafe.teleop.limit_scenarios import SCENARIOS, run_scenario
from cafe.teleop.lockstep import control_cfg

CASES = [
    ("turn_left_30deg_x", 1.0),  # joint 6 ran at 1.01 q̇_max for 94 ms before
    ("lissajous_mirrored", 3.0),  # the hands collided for ~0.7 s before
    ("unreachable_behind_above", 2.0),
    ("unreachable_across_body", 2.0),  # struck the other arm for 1238 ticks before
    ("unreachable_overhead", 1.5),
    ("jump_20cm", 1.0),
    ("fallback_time_limit", 1.0),
    ("fallback_max_iter", 1.0),
]


@pytest.mark.parametrize(("name", "seconds"), [pytest.param(n, s, id=n) for n, s in CASES])
def test_every_limit_on_every_tick(robot, models, cfg, name, seconds):
    c = control_cfg(cfg, feedforward=True)  # the harder case (the service ships it off)
    rec = run_scenario(robot, models, c, replace(SCENARIOS[name], seconds=seconds))
    assert rec.times.size == round(seconds * c.control.rate_hz)
    bad = {k: v for k, v in rec.violations.items() if v}
    assert not bad, f"ticks over a limit: {bad}; margins {rec.margins}"
    assert rec.arm_contacts == 0
    assert rec.min_arm_distance >= c.control.collision.margin - 0.005
    if name.startswith("fallback"):
        assert rec.statuses[SCENARIOS[name].side]["solved"] <= 0.1 * rec.times.size
    if name == "lissajous_mirrored":  # the arms really were held back from each other
        assert min(rec.held_back_ticks.values()) > 0


def test_table_impact_is_bounded(robot, models, cfg):
    """Hitting the table at teleoperation speed: the approach slows down above the top;
    the peak force stays within 2.5x the configured contact force (146 N before) and the
    steady push at the configured force."""
    c = control_cfg(cfg, feedforward=True)  # the harder case (the service ships it off)
    rec = run_scenario(robot, models, c, replace(SCENARIOS["table_push"], seconds=1.5))
    assert not any(rec.violations.values()), rec.violations
    f_max = c.control.contact_force_max
    f = rec.table_force
    assert f[-250:].mean() > 0.5 * f_max, "no steady contact"
    assert f[-250:].max() <= 1.1 * f_max
    assert f.max() <= 2.5 * f_max, f"impact peak {f.max():.1f} N"


def test_fast_lissajous_is_tracked_within_10mm_and_2deg(robot, models, cfg):
    """Target motion fed forward: after the first second (the curve starts 7 cm off home)
    the TCP follows the fast Lissajous within 10 mm RMS and 2° RMS, inside every limit.
    (Feed-forward on explicitly: the shipped service config keeps it off, see its note.)"""
    c = control_cfg(cfg, feedforward=True)
    rec = run_scenario(robot, models, c, replace(SCENARIOS["lissajous_parallel"], seconds=2.5))
    steady = rec.times >= 1.0
    pos_rms = float(np.sqrt(np.mean(rec.pos_err[steady] ** 2)))
    ang_rms = float(np.sqrt(np.mean(rec.ang_err[steady] ** 2)))
    assert pos_rms <= 0.010, f"position RMS {pos_rms * 1e3:.1f} mm"
    assert ang_rms <= 2.0, f"orientation RMS {ang_rms:.2f} deg"
    assert not any(rec.violations.values()), rec.violations


def test_1khz_mode_keeps_the_limits_and_settles(robot, models, cfg):
    """control.rate_hz 1000: the horizon's first step is the 1 ms period, the command may
    change by τ̇_max · 1 ms per tick; a 10 cm step settles with every limit kept."""
    c = control_cfg(cfg, rate_hz=1000.0)
    sc = replace(SCENARIOS["step_left_+x"], seconds=1.0)
    rec = run_scenario(robot, models, c, sc)
    assert rec.times.size == 1000
    ctl_dt = rec.times[1] - rec.times[0]
    assert ctl_dt == pytest.approx(0.001)
    assert not any(rec.violations.values()), rec.violations
    assert rec.pos_err[rec.times >= 0.8].max() <= 0.005


@pytest.mark.parametrize("seed", [0, 1])
def test_capsule_closest_points_match_a_brute_force_search(seed):
    """Segment closest points (incl. parallel and point-like segments) against a 201 x 201
    grid search: never farther than the grid's best (tolerance 1e-12 m)."""
    from cafe.control.collision import capsule_distances

    rng = np.random.default_rng(seed)
    a1, b1 = rng.normal(size=(2, 6, 3))
    a2, b2 = rng.normal(size=(2, 5, 3))
    b1[0] = a1[0]  # a sphere
    b2[1] = a2[1] + 0.5 * (b1[2] - a1[2])  # parallel to capsule 2
    r1, r2 = rng.uniform(0.01, 0.1, 6), rng.uniform(0.01, 0.1, 5)
    dist, *_ = capsule_distances(a1, b1, r1, a2, b2, r2)
    g = np.linspace(0.0, 1.0, 201)
    for i in range(6):
        for j in range(5):
            P = a1[i] + g[:, None] * (b1[i] - a1[i])
            Q = a2[j] + g[:, None] * (b2[j] - a2[j])
            best = np.linalg.norm(P[:, None] - Q[None], axis=-1).min() - r1[i] - r2[j]
            assert dist[i, j] <= best + 1e-12
            assert dist[i, j] >= best - 0.02  # the grid's spacing bounds its own error


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_pair_search_matches_numpy(cfg, models, seed):
    """`collision_kernel.pair_rows` (the default) fills the same slots as the numpy
    `_pairs_numpy`: random arm states and a moving obstacle near the arm plus the torso."""
    from cafe.control.collision import ArmCapsules, DistanceRows, Obstacles
    from cafe.control.terms import ModelTerms

    rng = np.random.default_rng(seed)
    model = models["left"]
    terms = ModelTerms(model)
    caps = ArmCapsules(model, cfg)
    q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
    qd = rng.uniform(-1.0, 1.0, 7)
    terms.update(q, qd)
    caps.compiled = False  # the endpoints: compiled (default) and numpy agree
    caps.update(terms.data, qd)
    ref_ends = [x.copy() for x in (caps.ends, caps.ends_jac, caps.ends_vel)]
    caps.compiled = True
    caps.update(terms.data, qd)
    for got, ref in zip((caps.ends, caps.ends_jac, caps.ends_vel), ref_ends, strict=True):
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    st = Obstacles.static(cfg)
    mid = caps.ends[rng.integers(caps.ends.shape[0])]
    a = mid + rng.uniform(-0.1, 0.1, (3, 3))
    b = a + rng.uniform(-0.1, 0.1, (3, 3))
    b[0] = a[0]  # a sphere
    v = rng.uniform(-0.5, 0.5, (3, 3))
    obs = Obstacles(
        np.concatenate([a, st.a]),
        np.concatenate([b, st.b]),
        np.concatenate([v, st.va]),
        np.concatenate([-v, st.vb]),
        np.concatenate([rng.uniform(0.02, 0.08, 3), st.radius]),
        np.concatenate([np.zeros(3, dtype=bool), np.ones(st.radius.size, dtype=bool)]),
    )
    rows = {}
    for compiled in (True, False):
        d = DistanceRows(cfg, caps)
        d.compiled = compiled
        d.update(obs)
        rows[compiled] = d
    got, ref = rows[True], rows[False]
    assert ref.active[: ref.pairs].any()
    assert got.min_distance == pytest.approx(ref.min_distance, abs=1e-12)
    np.testing.assert_array_equal(got.active, ref.active)
    np.testing.assert_array_equal(got._pair_own, ref._pair_own)
    np.testing.assert_array_equal(got._pair_obstacle, ref._pair_obstacle)
    for name in ("jac", "rate", "gap"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_guard_matches_numpy(cfg, models, seed):
    """`CommandGuard.apply` compiled (the default) and with its numpy methods give the same
    torque, command and step-1 flag, on commands inside and outside the bounds."""
    from cafe.control.controller import ArmController

    rng = np.random.default_rng(seed)
    ctl = ArmController(models["left"], cfg, "left")
    model, flags = ctl.model, set()
    for _ in range(40):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        qd = rng.uniform(-1.0, 1.0, 7) * rng.choice([0.05, 3.0])
        ctl.terms.update(q, qd)
        tau0 = ctl.terms.h + rng.normal(0.0, 1.0, 7) * rng.choice([0.01, 5.0])
        prev0 = tau0 - ctl.terms.g + rng.normal(0.0, 1.0, 7)
        out = []
        for compiled in (True, False):
            ctl.guard.compiled = compiled
            tau, prev = tau0.copy(), prev0.copy()
            ctl.guard.apply(ctl.terms, q, qd, tau, prev)
            out.append((tau, prev, ctl.guard.velocity_active))
        assert out[0][2] == out[1][2]
        flags.add(out[0][2])
        np.testing.assert_allclose(out[0][0], out[1][0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out[0][1], out[1][1], rtol=1e-12, atol=1e-12)
    assert flags == {True, False}


@pytest.mark.parametrize(("name", "seconds"), [("lissajous_mirrored", 3.0), ("table_push", 1.0)])
def test_one_call_finish_of_a_solved_tick_matches_the_three_kernels(
    robot, models, cfg, monkeypatch, name, seconds
):
    """A solved tick's torque, binding rows and guard run in one compiled call
    (`qp_kernel.solved_tick`); closed loop it gives bit for bit what the three separate
    kernels and `CommandGuard.apply` give (a scenario where the arms are held back from
    each other, one that hits the table)."""
    from cafe.control import qp_kernel
    from cafe.control.controller import ArmController

    if not qp_kernel.AVAILABLE:
        pytest.skip("numba is off")
    c = control_cfg(cfg, feedforward=True)
    scenario = replace(SCENARIOS[name], seconds=seconds)
    fused = run_scenario(robot, models, c, scenario)

    def three_calls(self, x, q, qd, tau):
        if not self._solved_torque(x, qd, tau):
            return False
        self._binding_rows()
        self.guard.apply(self.terms, q, qd, tau, self.tau_cmd_prev)
        return True

    monkeypatch.setattr(ArmController, "_finish_solved", three_calls)
    ref = run_scenario(robot, models, c, scenario)
    for field in ("pos_err", "ang_err", "table_force"):
        np.testing.assert_array_equal(getattr(fused, field), getattr(ref, field), err_msg=field)
    assert fused.held_back_ticks == ref.held_back_ticks
    assert fused.statuses == ref.statuses
    assert fused.margins == ref.margins
    assert fused.min_arm_distance == ref.min_arm_distance
    if name == "lissajous_mirrored":
        assert min(fused.held_back_ticks.values()) > 0
    else:
        assert fused.table_force.max() > 0.0
