"""OSQP through its C API (`cafe/control/osqp_capi.py`) against its Python wrapper: the
same library, so the same QP sequence must give bit-identical iterates; and the held
scaling (OSQP's set-up equilibration kept across updates) against OSQP set up afresh."""

import numpy as np
import pinocchio as pin
import pytest
import scipy.sparse as sp

from cafe.control import ArmController, ControlSetupError, osqp_capi
from cafe.control.solver import QPSolver
from cafe.control.terms import NV
from cafe.robot.panda import load_arm_model
from cafe.teleop.lockstep import control_cfg

pytestmark = pytest.mark.skipif(
    osqp_capi.available() is not None, reason=f"OSQP C API: {osqp_capi.available()}"
)


@pytest.fixture(scope="module")
def ctl(cfg):
    model = load_arm_model(cfg.robot.arms["left"].base.se3())
    return ArmController(model, control_cfg(cfg), "left")


def test_the_controller_uses_the_c_api(ctl):
    assert ctl.solver.interface == "c_api"


def test_c_api_and_wrapper_give_identical_solves(ctl):
    """200 QPs of random states and targets, warm-started tick after tick, a cold restart
    and a settings change on the way: status, iterations, x and y equal to the last bit."""
    qp, cc = ctl.qp, ctl.solver.settings
    kw = {k: cc[k] for k in ("time_limit", "eps_abs", "eps_rel", "max_iter", "scaling")}
    kw["time_limit"] = 10.0  # no wall-clock dependence
    kw["hold_scaling"] = False  # the wrapper cannot hold it: OSQP rescales on both paths
    ours, ref = QPSolver(qp, interface="c_api", **kw), QPSolver(qp, interface="wrapper", **kw)
    assert (ours.interface, ref.interface) == ("c_api", "wrapper")
    rng = np.random.default_rng(3)
    T_home = ctl._home_target()
    iterations = []
    for k in range(200):
        q = ctl.q_home + rng.uniform(-0.4, 0.4, NV)
        qd = rng.uniform(-0.8, 0.8, NV)
        p_t = T_home.translation + rng.uniform(-0.15, 0.15, 3)
        R_t = pin.exp3(rng.uniform(-0.4, 0.4, 3)) @ T_home.rotation
        ctl._prepare(q, qd, p_t, R_t)
        if k == 80:
            for s in (ours, ref):
                s.warm_start()
        if k == 120:
            for s in (ours, ref):
                s.update_settings(eps_rel=2e-3, alpha=1.6)
        st_ours, st_ref = ours.solve(), ref.solve()
        assert st_ours == st_ref, k
        assert ours.iterations == ref.iterations, k
        np.testing.assert_array_equal(ours.x, ref.x)
        np.testing.assert_array_equal(ours.y, ref.y)
        iterations.append(ours.iterations)
    assert max(iterations) > min(iterations)  # the solves were not all the same trivial one


def test_interface_choice_is_checked(ctl):
    with pytest.raises(ControlSetupError, match="'auto', 'c_api', 'wrapper'"):
        QPSolver(ctl.qp, time_limit=0.01, interface="cython")


def test_a_settings_layout_that_does_not_match_is_refused(monkeypatch):
    """The layout check is what keeps a different OSQP build on the wrapper: with two
    fields swapped, the defaults read through the struct no longer match the wrapper's."""
    fields = list(osqp_capi._SETTINGS_FIELDS)
    i, j = fields.index(("sigma", "f")), fields.index(("alpha", "f"))
    fields[i], fields[j] = fields[j], fields[i]
    monkeypatch.setattr(osqp_capi, "_SETTINGS_FIELDS", tuple(fields))
    osqp_capi._types.cache_clear()
    try:
        why = osqp_capi.available.__wrapped__()
    finally:
        monkeypatch.undo()
        osqp_capi._types.cache_clear()
    assert why is not None and "settings layout differs at 'alpha'" in why
    assert osqp_capi.available.__wrapped__() is None


# ---- held scaling (`hold_scaling=True`: OSQP's set-up equilibration kept) -----------------


def _random_qp(seed: int, n: int = 8, m: int = 12):
    rng = np.random.default_rng(seed)
    G = rng.standard_normal((n, n))
    P = sp.csc_matrix(np.triu(G @ G.T + n * np.eye(n)))
    A = sp.csc_matrix(rng.standard_normal((m, n)) * rng.uniform(0.01, 10.0, (m, 1)))
    q = rng.standard_normal(n) * 5.0
    lo, hi = -rng.uniform(0.1, 1.0, m), rng.uniform(0.1, 1.0, m)
    return rng, P, A, q, lo, hi


TIGHT = dict(polishing=0, eps_abs=1e-10, eps_rel=1e-10, max_iter=50000, scaling=5)


def _fresh_optimum(P, A, q, lo, hi, Px, Ax):
    """OSQP set up afresh on these values (its own equilibration of them)."""
    P2 = sp.csc_matrix((Px.copy(), P.indices, P.indptr), shape=P.shape)
    A2 = sp.csc_matrix((Ax.copy(), A.indices, A.indptr), shape=A.shape)
    ws = osqp_capi.CApiWorkspace(P2, q, A2, lo, hi, P2.data.copy(), A2.data.copy(), TIGHT)
    ws.solve()
    assert ws.status == 1
    out = ws.x.copy(), ws.y.copy()
    ws.close()
    return out


def _diagonal(P):
    """Positions of the diagonal in the CSC values of an upper triangle."""
    return np.array([P.indptr[j + 1] - 1 for j in range(P.shape[1])])


CHANGES = {
    "P three times larger": lambda rng, Px, Ax: (Px * 3.0, Ax),
    "A's rows a tenth": lambda rng, Px, Ax: (Px, Ax * 0.1),
    "every value moved": lambda rng, Px, Ax: (
        Px * rng.uniform(0.3, 3.0, Px.size),
        Ax * rng.uniform(0.3, 3.0, Ax.size),
    ),
}


@pytest.mark.skipif(
    osqp_capi.held_scaling_available() is not None,
    reason=f"held scaling: {osqp_capi.held_scaling_available()}",
)
@pytest.mark.parametrize("change", list(CHANGES), ids=list(CHANGES))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_held_scaling_solves_the_new_values(change, seed):
    """After new P and A values the held workspace finds the optimum of *those* values (as
    OSQP set up afresh on them does, both to 1e-10; x within 1e-6), and OSQP's equilibration
    is the set-up's, bit for bit, while a workspace that rescales has changed its own."""
    rng, P, A, q, lo, hi = _random_qp(seed)
    Px, Ax = P.data.copy(), A.data.copy()
    held = osqp_capi.CApiWorkspace(P, q, A, lo, hi, Px, Ax, TIGHT, hold_scaling=True)
    Pr, Ar = P.data.copy(), A.data.copy()
    rescaled = osqp_capi.CApiWorkspace(P, q, A, lo, hi, Pr, Ar, TIGHT)
    assert held.scaling_held and held.scaling_note is None
    assert not rescaled.scaling_held
    n, m = A.shape[1], A.shape[0]
    c0, D0, E0 = osqp_capi._held_scaling(held._lib, held._solver.contents.work, n, m)
    held.solve()
    newP, newA = CHANGES[change](rng, Px, Ax)
    newP[_diagonal(P)] += 2.0 * n  # P stays positive definite
    Px[:], Ax[:], Pr[:], Ar[:] = newP, newA, newP, newA
    assert held.update_mat() == 0 and rescaled.update_mat() == 0
    held.solve()
    assert held.status == 1
    x_ref, y_ref = _fresh_optimum(P, A, q, lo, hi, Px, Ax)
    np.testing.assert_allclose(held.x, x_ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(held.y, y_ref, rtol=0, atol=1e-6)
    # OSQP's settings are as they were (`scaling` is switched off for the update only).
    assert held._solver.contents.settings.contents.scaling == TIGHT["scaling"]
    c1, D1, E1 = osqp_capi._held_scaling(held._lib, held._solver.contents.work, n, m)
    assert c1 == c0 and np.array_equal(D1, D0) and np.array_equal(E1, E0)
    _, D2, E2 = osqp_capi._held_scaling(rescaled._lib, rescaled._solver.contents.work, n, m)
    assert not (np.array_equal(D2, D0) and np.array_equal(E2, E0))
    held.close()
    rescaled.close()


@pytest.mark.skipif(
    osqp_capi.held_scaling_available() is not None,
    reason=f"held scaling: {osqp_capi.held_scaling_available()}",
)
def test_held_scaling_that_forgot_to_scale_would_be_caught():
    """The check above can fail: values handed over unscaled (factors of one) make OSQP
    solve another QP, far from the optimum of the new values."""
    rng, P, A, q, lo, hi = _random_qp(5)
    Px, Ax = P.data.copy(), A.data.copy()
    held = osqp_capi.CApiWorkspace(P, q, A, lo, hi, Px, Ax, TIGHT, hold_scaling=True)
    held._P_factor[:] = 1.0
    held._A_factor[:] = 1.0
    Px *= 2.0
    held.update_mat()
    held.solve()
    x_ref, _ = _fresh_optimum(P, A, q, lo, hi, Px, Ax)
    assert np.abs(held.x - x_ref).max() > 1e-3
    held.close()


def test_an_unknown_osqp_version_keeps_osqp_rescaling(monkeypatch):
    """Only the OSQP version whose private workspace layout we read gets the held scaling;
    any other rescales as OSQP always does and says why, in one line."""
    monkeypatch.setattr(osqp_capi, "_HELD_SCALING_VERSIONS", ("0.0.0",))
    osqp_capi.held_scaling_available.cache_clear()
    try:
        why = osqp_capi.held_scaling_available()
        _, P, A, q, lo, hi = _random_qp(0)
        ws = osqp_capi.CApiWorkspace(
            P, q, A, lo, hi, P.data.copy(), A.data.copy(), TIGHT, hold_scaling=True
        )
        ws.solve()
        assert ws.status == 1 and not ws.scaling_held
        ws.close()
    finally:
        monkeypatch.undo()
        osqp_capi.held_scaling_available.cache_clear()
    assert why is not None and "workspace layout is not known (known: 0.0.0)" in why
    assert ws.scaling_note == why and "\n" not in why


def test_the_controller_holds_the_scaling_as_configured(cfg):
    """Shipped: held (where this OSQP allows it); `control.osqp_hold_scaling: false`:
    OSQP rescales on every update, and says it was not asked to."""
    model = load_arm_model(cfg.robot.arms["left"].base.se3())
    shipped = ArmController(model, control_cfg(cfg), "left")
    assert shipped.solver.scaling_held == (osqp_capi.held_scaling_available() is None)
    off = ArmController(model, control_cfg(cfg, osqp_hold_scaling=False), "left")
    assert not off.solver.scaling_held
    assert off.solver.scaling_note == "not asked for: control.osqp_hold_scaling is false"


def test_the_wrapper_cannot_hold_the_scaling(ctl):
    s = QPSolver(ctl.qp, time_limit=0.01, interface="wrapper")
    assert not s.scaling_held
    assert s.scaling_note == "needs OSQP's C API: asked for the wrapper"
