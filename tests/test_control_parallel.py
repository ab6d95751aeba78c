"""`control.parallel_solve`: one arm's OSQP iterations on a worker thread change nothing
but the timing — the same QP sequence gives the same torques, bit for bit."""

import signal

import numpy as np
import pinocchio as pin
import pytest

from cafe import ARMS
from cafe.control.bimanual import BimanualController
from cafe.robot.hal import RobotState

TICKS = 150


@pytest.fixture
def no_time_limit(cfg):
    """The config with a time limit no solve reaches: OSQP's time limit is wall clock,
    the only thing here that may differ between the two runs."""
    return cfg.model_copy(update={"control": cfg.control.model_copy(update={"time_limit": 10.0})})


def _run(cfg, models, parallel: bool, seed: int):
    """Closed loop on a double integrator per arm (q̈ = M⁻¹(τ − h) from the controller's
    own terms) towards seeded moving targets; returns every tick's torques and statuses."""
    rng = np.random.default_rng(seed)
    bi = BimanualController(dict(models), cfg, parallel=parallel)
    state = RobotState()
    for s in ARMS:
        state.arms[s].q[:] = np.asarray(cfg.robot.arms[s].home_q)
    bi.reset({s: state.arms[s].q for s in ARMS})
    bi.observe(state.arms)
    home = {s: pin.SE3(bi.tcp(s)[1].copy(), bi.tcp(s)[0].copy()) for s in ARMS}
    offset = {s: rng.uniform(-0.08, 0.08, 3) for s in ARMS}
    taus = {s: np.zeros(7) for s in ARMS}
    out = []
    dt = 0.002
    try:
        for k in range(TICKS):
            w = min(1.0, k / 50)
            targets = {
                s: pin.SE3(home[s].rotation, home[s].translation + w * offset[s]) for s in ARMS
            }
            statuses = bi.compute(state.arms, targets, taus)
            out.append((dict(statuses), {s: taus[s].copy() for s in ARMS}))
            for s in ARMS:
                t = bi[s].terms
                qdd = np.linalg.solve(t.M, taus[s] - t.h)
                state.arms[s].qd += dt * qdd
                state.arms[s].q += dt * state.arms[s].qd
    finally:
        bi.close()
    return out


@pytest.mark.parametrize("seed", [pytest.param(s, id=f"seed-{s}") for s in (0, 1)])
def test_parallel_solve_gives_the_same_torques(no_time_limit, models, seed):
    serial = _run(no_time_limit, models, parallel=False, seed=seed)
    parallel = _run(no_time_limit, models, parallel=True, seed=seed)
    for k, ((st_a, tau_a), (st_b, tau_b)) in enumerate(zip(serial, parallel, strict=True)):
        assert st_a == st_b, f"tick {k}"
        for s in ARMS:
            np.testing.assert_array_equal(tau_a[s], tau_b[s], err_msg=f"tick {k} {s}")
    moved = max(np.abs(serial[-1][1][s] - serial[0][1][s]).max() for s in ARMS)
    assert moved > 0.1  # the arms were driven, not held [Nm]


def test_python_sigint_handler_survives_parallel_solves(no_time_limit, models):
    """OSQP saves and restores SIGINT's handler around each solve in one static slot: two
    solves at once could leave its handler installed; the tick puts Python's back."""
    seen = []
    previous = signal.signal(signal.SIGINT, lambda *a: seen.append(a[0]))
    try:
        _run(no_time_limit, models, parallel=True, seed=3)
        signal.raise_signal(signal.SIGINT)
        assert seen == [signal.SIGINT]
    finally:
        signal.signal(signal.SIGINT, previous)
