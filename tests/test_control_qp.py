"""The MPC QP builder, the solver wrapper and `ArmController` without a simulation."""

import numpy as np
import pinocchio as pin
import pytest

from cafe.control import ArmController, ControlSetupError, ControlStatus, qp_kernel
from cafe.control.qp import _prediction_coefficients
from cafe.robot.panda import load_arm_model

NV = 7


def control_cfg(cfg, **control):
    """`cfg` with control overrides; a generous OSQP time limit keeps tests independent of
    the machine's speed (the time limit is wall clock)."""
    return cfg.model_copy(
        update={"control": cfg.control.model_copy(update={"time_limit": 0.1, **control})}
    )


@pytest.fixture(scope="module")
def model_left(cfg):
    return load_arm_model(cfg.robot.arms["left"].base.se3())


@pytest.fixture()
def ctl(cfg, model_left):
    return ArmController(model_left, control_cfg(cfg), "left")


def random_state(ctl, rng):
    q = ctl.q_home + rng.uniform(-0.3, 0.3, NV)
    qd = rng.uniform(-0.5, 0.5, NV)
    return q, qd


def reference_qp(ctl, q, qd, tau_cmd_prev, qdd_prev):
    """Dense P, c, A, l, u written directly from the formulas in cafe/control/qp.py."""
    p, t_, imp, dist = ctl.params, ctl.terms, ctl.impedance, ctl.distances
    N, na, C = p.horizon, NV * p.horizon, p.slots
    n, m = 3 * na + C * N, 5 * na - NV + C * N
    dts = np.array([p.dt_control] + [p.dt_horizon] * (N - 1))
    t = np.concatenate([[0.0], np.cumsum(dts)])
    J, M, h, g, B = t_.J_world_ee, t_.M, t_.h, t_.g, imp.B
    P = np.zeros((n, n))
    c = np.zeros(n)
    W = np.diag([p.w_translation] * 3 + [p.w_rotation] * 3)
    e_rate = J @ qd - imp.twist_target

    def dq(k):  # ∂(q_k − q − t_k q̇)/∂q̈, 7 x na
        out = np.zeros((NV, na))
        for j in range(k):
            out[:, j * NV : (j + 1) * NV] = dts[j] * (t[k] - t[j] - dts[j] / 2) * np.eye(NV)
        return out

    def dqd(k):
        out = np.zeros((NV, na))
        for j in range(k):
            out[:, j * NV : (j + 1) * NV] = dts[j] * np.eye(NV)
        return out

    for k in range(N):
        sel = np.zeros((NV, na))
        sel[:, k * NV : (k + 1) * NV] = np.eye(NV)
        # r_k = J q̈_k + J̇q̇ − ẍ_t + B (Ks (e + J (q_k − q) − t_k ẋ_t) + Ds (J q̇_k − ẋ_t))
        Gk = J @ sel + B @ imp.Ks @ J @ dq(k) + B @ imp.Ds @ J @ dqd(k)
        ck = (
            t_.a_world_ee_bias
            - imp.a_target
            + B @ imp.Ks @ (imp.e + t[k] * e_rate)
            + B @ imp.Ds @ e_rate
        )
        P[:na, :na] += Gk.T @ W @ Gk
        c[:na] += Gk.T @ W @ ck
        # posture
        Jp = J.T @ np.linalg.inv(J @ J.T + p.null_damping**2 * np.eye(6))
        Nn = np.eye(NV) - Jp @ J
        a_post = p.posture_stiffness * (p.q_home - q) - 2 * np.sqrt(p.posture_stiffness) * qd
        P[:na, :na] += p.w_posture * sel.T @ Nn.T @ Nn @ sel
        c[:na] -= p.w_posture * sel.T @ Nn.T @ Nn @ a_post
        # smoothness and regularisation
        prev = np.zeros((NV, na))
        if k > 0:
            prev[:, (k - 1) * NV : k * NV] = np.eye(NV)
        D = sel - prev
        P[:na, :na] += p.w_smooth * D.T @ D + p.w_reg * sel.T @ sel
        if k == 0:
            c[:na] -= p.w_smooth * sel.T @ qdd_prev
    P[na : 2 * na, na : 2 * na] = p.w_slack_velocity * np.eye(na)
    P[2 * na : 3 * na, 2 * na : 3 * na] = p.w_slack_position * np.eye(na)
    P[3 * na :, 3 * na :] = np.diag(np.tile(p.w_slack_distance, N))

    A = np.zeros((m, n))
    lo = np.zeros(m)
    hi = np.zeros(m)
    two_a = 2 * p.qdd_brake
    qd_bar = (1 - p.velocity_margin) * p.qd_max
    tau_bar = (1 - p.torque_margin) * p.tau_max
    s_bar = (1 - p.command_step_margin) * p.command_step_max
    for k in range(1, N + 1):
        r = slice((k - 1) * NV, k * NV)
        rv = slice(na + (k - 1) * NV, na + k * NV)
        A[r, :na] = dq(k)
        A[r, 2 * na + (k - 1) * NV : 2 * na + k * NV] = -np.eye(NV)
        drift = q + t[k] * qd
        lo[r], hi[r] = p.q_min - drift, p.q_max - drift
        A[rv, :na] = dqd(k)
        A[rv, na + (k - 1) * NV : na + k * NV] = -np.eye(NV)
        d_hi, d_lo = p.q_max - drift, drift - p.q_min
        v_hi = np.minimum(qd_bar, np.sign(d_hi) * np.sqrt(two_a * np.abs(d_hi)))
        v_lo = np.maximum(-qd_bar, -np.sign(d_lo) * np.sqrt(two_a * np.abs(d_lo)))
        v_hi = np.maximum(v_hi, v_lo)
        lo[rv], hi[rv] = v_lo - qd, v_hi - qd
    for k in range(N):
        r = slice(2 * na + k * NV, 2 * na + (k + 1) * NV)
        A[r, k * NV : (k + 1) * NV] = M
        if k == 0:  # gravity-free command within ±s̄ of the last one, total within ±τ̄
            lo[r] = np.maximum(-tau_bar, tau_cmd_prev + g - s_bar) - h
            hi[r] = np.minimum(tau_bar, tau_cmd_prev + g + s_bar) - h
        else:
            lo[r], hi[r] = -tau_bar - h, tau_bar - h
    for k in range(1, N):
        r = slice(3 * na + (k - 1) * NV, 3 * na + k * NV)
        A[r, k * NV : (k + 1) * NV] = M
        A[r, (k - 1) * NV : k * NV] = -M
        rate = s_bar / p.dt_control * dts[k - 1]
        lo[r], hi[r] = -rate, rate
    for k in range(N):
        r = slice(4 * na - NV + k * NV, 4 * na - NV + (k + 1) * NV)
        A[r, k * NV : (k + 1) * NV] = np.eye(NV)
        hold = np.linalg.solve(M, tau_cmd_prev + g - h)
        lo[r], hi[r] = np.minimum(-p.qdd_max, hold), np.maximum(p.qdd_max, hold)
    for k in range(1, N + 1):
        for ci in range(C):
            r = 5 * na - NV + (k - 1) * C + ci
            A[r, :na] = dist.jac[ci] @ dqd(k)
            A[r, 3 * na + (k - 1) * C + ci] = -1.0
            hi[r] = 1e30
            if not dist.active[ci]:
                lo[r] = -1e30
                continue
            gap = dist.gap[ci] + t[k] * dist.rate[ci]
            if dist.one_sided[ci]:
                gap = max(gap, 0.0)
            allow = dist.floor[ci] + np.sign(gap) * np.sqrt(dist.two_brake[ci] * abs(gap))
            lo[r] = -allow - dist.rate[ci]
    return P, c, A, lo, hi


def _near_obstacles(ctl, rng):
    """A moving capsule a few cm from the TCP and the torso: some distance rows active."""
    from cafe.control.collision import Obstacles

    p = ctl.terms.p_world_ee
    a = (p + rng.uniform(-0.15, 0.15, 3))[None, :]
    b = a + rng.uniform(-0.1, 0.1, 3)
    v = rng.uniform(-0.3, 0.3, (1, 3))
    own = Obstacles(a, b, v, v.copy(), np.array([0.05]))
    st = ctl.static_obstacles
    return Obstacles(
        np.concatenate([own.a, st.a]),
        np.concatenate([own.b, st.b]),
        np.concatenate([own.va, st.va]),
        np.concatenate([own.vb, st.vb]),
        np.concatenate([own.radius, st.radius]),
    )


@pytest.mark.parametrize("horizon", [None, 4], ids=["shipped_horizon", "horizon_4"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_builder_matches_the_written_formulation(cfg, model_left, seed, horizon):
    # The shipped horizon has two steps; four also exercise what couples later steps
    # (their torque-rate and smoothness rows, the prediction over several 30 ms steps).
    ctl = ArmController(
        model_left,
        control_cfg(cfg) if horizon is None else control_cfg(cfg, horizon=horizon),
        "left",
    )
    rng = np.random.default_rng(seed)
    q, qd = random_state(ctl, rng)
    target = pin.SE3(
        pin.exp3(rng.uniform(-0.5, 0.5, 3)), rng.uniform([0.3, 0, 0.8], [0.7, 0.4, 1.2])
    )
    tau_cmd_prev = rng.uniform(-3, 3, NV)
    qdd_prev = rng.uniform(-1, 1, NV)
    twist = rng.uniform(-0.3, 0.3, 6)
    ctl.tau_cmd_prev[:] = tau_cmd_prev
    ctl.qdd_prev[:] = qdd_prev
    ctl.observe(q, qd)
    obstacles = _near_obstacles(ctl, rng)
    ctl._prepare(q, qd, target.translation, target.rotation, twist, obstacles)
    assert ctl.distances.active[: ctl.distances.pairs].any()
    P, c, A, lo, hi = reference_qp(ctl, q, qd, tau_cmd_prev, qdd_prev)
    qp = ctl.qp
    np.testing.assert_allclose(qp.P_csc().toarray(), np.triu(P), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(qp.cost_linear, c, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(qp.A_csc().toarray(), A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qp.l, lo, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qp.u, hi, rtol=1e-12, atol=1e-12)
    assert np.all(qp.l <= qp.u)
    # The compiled build (`qp_kernel`, the default with numba) and the numpy methods agree.
    qp.compiled = True
    qp.build(ctl.terms, ctl.impedance, q, qd, tau_cmd_prev, qdd_prev, ctl.distances)
    compiled = [a.copy() for a in (qp.Px, qp.Ax, qp.cost_linear, qp.l, qp.u, qp.N_null)]
    qp.build_numpy(ctl.terms, ctl.impedance, q, qd, tau_cmd_prev, qdd_prev, ctl.distances)
    for got, ref in zip(
        compiled, (qp.Px, qp.Ax, qp.cost_linear, qp.l, qp.u, qp.N_null), strict=True
    ):
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_sparsity_pattern_is_fixed(ctl):
    """The CSC structure is built once: every build writes the same number of values into
    the same pattern (the pattern OSQP was set up with)."""
    qp = ctl.qp
    P0, A0 = qp.P_csc(), qp.A_csc()
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qd = random_state(ctl, rng)
        ctl._prepare(q, qd, rng.uniform(0.3, 0.7, 3), pin.exp3(rng.uniform(-1, 1, 3)))
        P1, A1 = qp.P_csc(), qp.A_csc()
        for X0, X1 in ((P0, P1), (A0, A1)):
            assert X1.nnz == X0.nnz
            np.testing.assert_array_equal(X1.indices, X0.indices)
            np.testing.assert_array_equal(X1.indptr, X0.indptr)
    assert len(qp.Px) == P0.nnz and len(qp.Ax) == A0.nnz


def test_prediction_coefficients_are_a_double_integrator():
    from cafe.control.qp import MpcParams

    z = np.zeros(NV)
    p = MpcParams(
        horizon=4,
        dt_control=0.002,
        dt_horizon=0.02,
        q_min=z,
        q_max=z,
        qd_max=z,
        tau_max=z,
        qdd_max=z,
        command_step_max=1.0,
        q_home=z,
        posture_stiffness=1.0,
        qdd_brake=z,
    )
    t, alpha, beta = _prediction_coefficients(p)
    rng = np.random.default_rng(0)
    a = rng.standard_normal(4)
    q, v = 0.3, -0.2
    dts = [0.002, 0.02, 0.02, 0.02]
    qs, vs = [q], [v]
    for k in range(4):  # exact integration of piecewise-constant accelerations
        q = q + dts[k] * v + 0.5 * dts[k] ** 2 * a[k]
        v = v + dts[k] * a[k]
        qs.append(q)
        vs.append(v)
    for k in range(5):
        assert qs[k] == pytest.approx(0.3 + t[k] * -0.2 + alpha[k] @ a, abs=1e-14)
        assert vs[k] == pytest.approx(-0.2 + beta[k] @ a, abs=1e-14)


def test_unconstrained_solution_follows_the_impedance(ctl):
    """Near home with a small target offset nothing binds: the first planned acceleration
    gives the impedance's desired TCP acceleration."""
    q = ctl.q_home.copy()
    ctl.reset(q)
    ctl.terms.update(q, np.zeros(NV))
    target = pin.SE3(ctl.terms.R_world_ee.copy(), ctl.terms.p_world_ee + [0.01, 0.0, 0.0])
    tau = np.zeros(NV)
    for _ in range(50):  # same state: τ ramps (rate-limited) from gravity to the plan's
        status = ctl.compute(q, np.zeros(NV), target, tau)
    assert status is ControlStatus.SOLVED
    a0 = ctl.solver.x[:NV]
    xdd = ctl.terms.J_world_ee @ a0 + ctl.terms.a_world_ee_bias
    imp = ctl.impedance
    des = imp.a_target - imp.B @ imp.F_clipped
    assert np.linalg.norm(xdd - des) < 0.05 * np.linalg.norm(des)
    # τ = M q̈_0 + h
    np.testing.assert_allclose(tau, ctl.terms.M @ a0 + ctl.terms.h, atol=1e-9)


def test_impedance_force_is_clipped(ctl):
    q = ctl.q_home.copy()
    ctl.terms.update(q, np.zeros(NV))
    imp = ctl.impedance
    far = ctl.terms.p_world_ee + [0.0, 0.0, -0.5]  # 400 N/m x 0.5 m = 200 N unclipped
    imp.update(ctl.terms, far, pin.exp3(np.array([1.0, 0, 0])) @ ctl.terms.R_world_ee)
    assert np.linalg.norm(imp.F[:3]) == pytest.approx(200.0, rel=1e-6)
    assert np.linalg.norm(imp.F_clipped[:3]) == pytest.approx(imp.force_max, rel=1e-9)
    assert np.linalg.norm(imp.F_clipped[3:]) == pytest.approx(imp.torque_max, rel=1e-9)
    # critical damping: D symmetric positive definite
    np.testing.assert_allclose(imp.D, imp.D.T, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(imp.D) > 0)


def test_reset_starts_from_gravity_and_compute_lazily_resets(cfg, model_left):
    c = ArmController(model_left, control_cfg(cfg), "left")
    q = c.q_home.copy()
    tau = np.zeros(NV)
    c.compute(q, np.zeros(NV), c._home_target(), tau)
    g = c.terms.gravity(q)
    # first tick: within one torque-rate step of gravity
    assert np.all(np.abs(tau - g) <= c.command_step_max + 1e-9)
    c.reset(q)
    np.testing.assert_allclose(c.tau_prev, np.clip(g, -c.tau_max, c.tau_max))
    with pytest.raises(ControlSetupError):
        c.reset(np.full(NV, np.nan))


def test_non_finite_input_holds_the_last_torque(ctl):
    q = ctl.q_home.copy()
    ctl.reset(q)
    target = ctl._home_target()
    tau = np.zeros(NV)
    assert ctl.compute(q, np.zeros(NV), target, tau) is ControlStatus.SOLVED
    last = tau.copy()
    bad = q.copy()
    bad[3] = np.nan
    assert ctl.compute(bad, np.zeros(NV), target, tau) is ControlStatus.FALLBACK_NAN
    np.testing.assert_array_equal(tau, last)
    nan_target = pin.SE3(target.rotation, np.array([np.nan, 0.0, 1.0]))
    assert ctl.compute(q, np.zeros(NV), nan_target, tau) is ControlStatus.FALLBACK_NAN
    assert np.isfinite(tau).all()
    assert ctl.compute(q, np.zeros(NV), target, tau) is ControlStatus.SOLVED
    assert ctl.counts[ControlStatus.FALLBACK_NAN] == 2 and ctl.fallbacks == 2


@pytest.mark.parametrize(
    "where",
    ["q_observed", "qd_observed", "target_rotation", "target_translation_inf"],
)
def test_non_finite_input_through_observe_and_the_target_holds(ctl, where):
    """The checks `observe` and `compute` run on their owned copies (the compiled
    `all_finite`): a NaN/inf in the observed state or anywhere in the target pose holds the
    last torque, and the model terms keep the last finite state."""
    q, qd = ctl.q_home.copy(), np.zeros(NV)
    ctl.reset(q)
    target = ctl._home_target()
    tau = np.zeros(NV)
    assert ctl.observe(q, qd)
    assert ctl.compute(q, qd, target, tau, observed=True) is ControlStatus.SOLVED
    last, M_last = tau.copy(), ctl.terms.M.copy()
    bad_q, bad_qd = q.copy(), qd.copy()
    if where == "q_observed":
        bad_q[6] = np.nan
    elif where == "qd_observed":
        bad_qd[0] = -np.inf
    elif where == "target_rotation":
        R = target.rotation.copy()
        R[2, 1] = np.nan
        target = pin.SE3(R, target.translation)
    else:
        target = pin.SE3(target.rotation, np.array([0.3, np.inf, 1.0]))
    observed = ctl.observe(bad_q, bad_qd)
    assert observed == where.startswith("target")
    assert ctl.compute(bad_q, bad_qd, target, tau, observed=observed) is ControlStatus.FALLBACK_NAN
    np.testing.assert_array_equal(tau, last)
    if not observed:
        np.testing.assert_array_equal(ctl.terms.M, M_last)


@pytest.mark.skipif(not qp_kernel.AVAILABLE, reason="numba kernels off")
@pytest.mark.parametrize(
    "a, b, expected",
    [
        pytest.param(np.zeros(7), np.ones(7), True, id="finite-vectors"),
        pytest.param(np.zeros(3), np.eye(3), True, id="finite-pose"),
        pytest.param(np.array([0.0, np.nan, 0.0]), np.eye(3), False, id="nan-first"),
        pytest.param(np.zeros(3), np.diag([1.0, np.inf, 1.0]), False, id="inf-in-matrix"),
        pytest.param(np.zeros(7), np.full(7, -np.inf), False, id="minus-inf"),
        pytest.param(np.full(7, 1e308), np.full(7, 1e308), True, id="huge-but-finite"),
    ],
)
def test_all_finite_kernel(a, b, expected):
    assert qp_kernel.all_finite(a, b) is expected


def test_stats_and_setup_errors(cfg, model_left):
    c = ArmController(model_left, control_cfg(cfg), "left")
    s = c.stats()
    assert {"solved", "fallback_status", "fallback_time", "fallback_nan", "fallbacks"} <= set(s)
    with pytest.raises(ControlSetupError):
        ArmController(model_left, cfg, "middle")
    full = pin.buildModelFromUrdf(
        str(__import__("cafe.robot.panda", fromlist=["x"]).panda_urdf_path())
    )
    with pytest.raises(ControlSetupError):
        ArmController(full, cfg, "left")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_impedance_matches_numpy(ctl, seed):
    """`ImpedanceModel.update` compiled (the default) and in numpy agree, clipped (far
    target) or not (near one)."""
    rng = np.random.default_rng(seed)
    q, qd = random_state(ctl, rng)
    ctl.terms.update(q, qd)
    imp = ctl.impedance
    for offset in (0.002, 0.5):
        p_t = ctl.terms.p_world_ee + rng.uniform(-offset, offset, 3)
        R_t = pin.exp3(rng.uniform(-offset, offset, 3)) @ ctl.terms.R_world_ee
        twist = rng.uniform(-0.2, 0.2, 6)
        out = []
        for compiled in (True, False):
            imp.compiled = compiled
            imp.update(ctl.terms, p_t, R_t, twist)
            arrays = (imp.e, imp.e_rate, imp.B, imp.D, imp.F, imp.Ks, imp.Ds, imp.F_clipped)
            out.append([a.copy() for a in arrays])
        for got, ref in zip(*out, strict=True):
            np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
    assert imp.scale.min() < 1.0  # the far target was clipped


def _rotations_for_log3(rng):
    """(name, R_a, R_b) cases: random pairs, angles near 0 and near π, exactly π about
    coordinate and random axes, identical rotations."""
    from scipy.spatial.transform import Rotation

    cases = []
    Rb = Rotation.random(400, random_state=rng).as_matrix()
    Ra = Rotation.random(400, random_state=rng).as_matrix()
    cases += [("random", a, b) for a, b in zip(Ra, Rb, strict=True)]
    for angle in (0.0, 1e-12, 1e-9, 1e-6, 6e-6, 1e-4, 1e-2, 1.0, 3.0, np.pi - 1e-2,
                  np.pi - 1e-4, np.pi - 1e-6, np.pi - 1e-8, np.pi):  # fmt: skip
        for axis in (*np.eye(3), *rng.standard_normal((4, 3))):
            w = angle * axis / np.linalg.norm(axis)
            b = Rotation.random(random_state=rng).as_matrix()
            cases.append((f"angle {angle:.3g}", pin.exp3(w) @ b, b))
    return cases


def test_compiled_rotation_error_matches_pin_log3():
    """`qp_kernel.rotation_error` (the impedance kernel's e[3:]) is `pin.log3(R_a R_bᵀ)`:
    below θ = π − 1e-3 within 1e-13 rad (beyond π/2: 1e-13 / sin θ, the product's rounding
    grows with 1/sin θ there in both); closer to π (where log3 is only defined up to the
    axis' sign and both use the square-root-precise singular form) the same rotation and
    angle within 1e-7."""
    if not qp_kernel.AVAILABLE:
        pytest.skip("numba is off")
    rng = np.random.default_rng(12)
    out = np.zeros(6)
    for name, Ra, Rb in _rotations_for_log3(rng):
        qp_kernel.rotation_error(np.ascontiguousarray(Ra), np.ascontiguousarray(Rb), out, 3)
        got, ref = out[3:], pin.log3(Ra @ Rb.T)
        theta = np.linalg.norm(ref)
        assert np.isfinite(got).all(), name
        if theta < np.pi - 1e-3:
            tol = 1e-13 if theta < np.pi / 2 else 1e-13 / np.sin(theta)
            assert np.abs(got - ref).max() < tol, (name, got, ref)
        else:
            assert abs(np.linalg.norm(got) - theta) < 1e-7, (name, got, ref)
            np.testing.assert_allclose(pin.exp3(got), Ra @ Rb.T, atol=1e-7, err_msg=name)
        assert out[:3].tolist() == [0.0, 0.0, 0.0]  # only out[3:6] written


def test_ctrl_c_during_a_solve_reaches_the_process(ctl):
    """OSQP catches SIGINT while it solves and only stops the solve ("Solver
    interrupted"); `QPSolver` hands it on, so a service's Ctrl-C/shutdown handler still runs."""
    import os
    import signal
    import threading

    solver = ctl.solver
    solver.update_settings(eps_abs=1e-300, eps_rel=0.0, max_iter=10**8, time_limit=1e3)
    solver.warm_start()
    seen = []
    old = signal.signal(signal.SIGINT, lambda *_: seen.append(True))
    try:
        killer = threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT))
        killer.start()
        status = solver.solve()
        killer.join()
    finally:
        signal.signal(signal.SIGINT, old)
    assert status == int(osqp_status("OSQP_SIGINT"))
    assert seen == [True]


def osqp_status(name):
    import osqp

    return getattr(osqp.SolverStatus, name)


@pytest.mark.parametrize("bad", [None, "nan", "inf"])
def test_solved_torque_compiled_matches_numpy(ctl, bad):
    """τ = M q̈_0 + h and the bookkeeping after a solve: the compiled kernel and the numpy
    path give the same numbers; a non-finite solution changes nothing but τ."""
    rng = np.random.default_rng(7)
    q, qd = random_state(ctl, rng)
    ctl.terms.update(q, qd)
    x = rng.standard_normal(ctl.qp.n)
    if bad:
        x[3] = np.nan if bad == "nan" else np.inf
    out = {}
    for compiled in (True, False):
        ctl.qp.compiled = compiled
        ctl.qdd_prev[:] = 1.0
        ctl.tau_qp[:] = 2.0
        ctl.qd_next_qp[:] = 3.0
        tau = np.zeros(NV)
        ok = ctl._solved_torque(x, qd, tau)
        out[compiled] = (ok, tau, ctl.qdd_prev.copy(), ctl.tau_qp.copy(), ctl.qd_next_qp.copy())
    ctl.qp.compiled = True
    assert out[True][0] == out[False][0] == (bad is None)
    for a, b in zip(out[True][1:], out[False][1:], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    if bad is None:
        np.testing.assert_allclose(out[True][1], ctl.terms.M @ x[:NV] + ctl.terms.h, atol=1e-12)
        np.testing.assert_allclose(out[True][4], qd + ctl.dt * x[:NV], atol=1e-15)
    else:
        np.testing.assert_array_equal(out[True][2], np.ones(NV))  # untouched


@pytest.mark.parametrize("seed", range(5))
def test_binding_rows_compiled_matches_numpy(ctl, seed):
    """held_back / impact_limited from the duals: compiled and numpy agree, for random
    duals (some binding, some not) and random active slots, the table slot included."""
    rng = np.random.default_rng(seed)
    dist, qp = ctl.distances, ctl.qp
    for _ in range(50):
        ctl.solver.y[:] = 0.0
        ys = ctl.solver.y[qp.r_dist]
        ys[:] = rng.choice([0.0, -1e-7, -1e-3, 1e-3], size=ys.size)
        ctl.solver.y[qp.r_dist] = ys
        dist.active[:] = rng.random(dist.active.size) < 0.5
        flags = {}
        for compiled in (True, False):
            qp.compiled = compiled
            ctl.held_back = ctl.impact_limited = False
            ctl._binding_rows()
            flags[compiled] = (ctl.held_back, ctl.impact_limited)
        qp.compiled = True
        assert flags[True] == flags[False]
    dist.active[:] = False


def test_ctrl_c_caught_by_osqp_after_its_last_check_still_reaches_the_process(ctl):
    """A SIGINT that OSQP's handler takes after its last look at its flag: the solve still
    reports "solved", but `QPSolver` reads OSQP's flag and hands the signal on."""
    import ctypes
    import os
    import signal

    from osqp import ext_builtin

    lib = ctypes.CDLL(ext_builtin.__file__)
    solver = ctl.solver
    core = solver._core
    real_solve = core.solve

    class LateSigint:
        """OSQP's solver object, whose solve ends with a SIGINT caught by OSQP's handler."""

        def __getattr__(self, name):
            return getattr(core, name)

        def solve(self):
            real_solve()
            # What OSQP does around a solve, with the signal arriving at its very end.
            lib.osqp_start_interrupt_listener()
            os.kill(os.getpid(), signal.SIGINT)
            lib.osqp_end_interrupt_listener()

    seen = []
    old = signal.signal(signal.SIGINT, lambda *_: seen.append(True))
    try:
        solver._core = LateSigint()
        status = solver.solve()
        solver._core = core
        status_after = solver.solve()  # the next solve resets OSQP's flag: no second signal
    finally:
        solver._core = core
        signal.signal(signal.SIGINT, old)
    assert status == int(osqp_status("OSQP_SOLVED"))
    assert status_after == int(osqp_status("OSQP_SOLVED"))
    assert seen == [True]


def _sym_cases():
    rng = np.random.default_rng(11)
    full = rng.standard_normal((6, 6))
    block = rng.standard_normal((6, 6))
    block[:3, 3:] = 0.0
    block[3:, :3] = 0.0
    q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    repeated = q @ np.diag([2.0, 2.0, 2.0, 1e-9, 5.0, 5.0]) @ q.T  # repeated and tiny
    stiff = np.diag([1e4, 1e4, 1e4, 3e1, 3e1, 3e1]) @ (full @ full.T) * 1e-3
    return {
        "full": full + full.T,
        "block_diagonal": block + block.T,
        "repeated_eigenvalues": repeated,
        "diagonal": np.diag([3.0, -1.0, 0.0, 7.0, 7.0, 1e-6]),
        "identity": np.eye(6),
        "zero": np.zeros((6, 6)),
        "badly_scaled": 0.5 * (stiff + stiff.T),
    }


@pytest.mark.parametrize("name", list(_sym_cases()))
def test_sym_eig_matches_lapack(name):
    """The impedance's Jacobi eigen-solver (`qp_kernel.sym_eig`): eigenvalues equal to
    LAPACK's to 1e-12 of ‖A‖, orthonormal eigenvectors (1e-13), A = V diag(w) Vᵀ (1e-12 ‖A‖),
    block-diagonal input keeps block-diagonal eigenvectors."""
    from cafe.control import qp_kernel

    A = _sym_cases()[name]
    scale = max(np.abs(A).max(), 1e-300)
    w, V = np.zeros(6), np.zeros((6, 6))
    qp_kernel.sym_eig(A.copy(), w, V)
    np.testing.assert_allclose(np.sort(w), np.linalg.eigvalsh(A), atol=1e-12 * scale, rtol=0)
    np.testing.assert_allclose(V.T @ V, np.eye(6), atol=1e-13)
    np.testing.assert_allclose(V @ np.diag(w) @ V.T, A, atol=1e-12 * scale, rtol=0)
    if name == "block_diagonal":
        assert np.abs(V[:3, 3:]).max() == 0.0 and np.abs(V[3:, :3]).max() == 0.0
