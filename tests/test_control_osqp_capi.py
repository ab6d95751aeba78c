"""OSQP through its C API (`cafe/control/osqp_capi.py`) against its Python wrapper: the
same library, so the same QP sequence must give bit-identical iterates."""

import numpy as np
import pinocchio as pin
import pytest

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
