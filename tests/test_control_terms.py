"""`ModelTerms`: the compiled update (pinocchio's memory read through views) against the
numpy/pinocchio reference, and the views' stability."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cafe.control import qp_kernel

NAMES = (
    "M",
    "M_inv",
    "h",
    "g",
    "J_world_ee",
    "a_world_ee_bias",
    "p_world_ee",
    "R_world_ee",
    "v_world_ee",
)


def _states(model, seed, n):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        yield q, rng.uniform(-2.0, 2.0, 7)


@pytest.mark.skipif(not qp_kernel.AVAILABLE, reason="numba kernels off")
@pytest.mark.parametrize("side", ["left", "right"])
def test_compiled_terms_match_the_pinocchio_reference(models, side):
    """Every public array, written in place (same objects), equals the reference's: M⁻¹
    (Cholesky instead of `computeMinverse`) to 1e-11 of its largest entry, the rest to
    1e-12 (m, rad, N m and their rates)."""
    from cafe.control.terms import ModelTerms

    model = models[side]
    got, ref = ModelTerms(model), ModelTerms(model)
    ref.compiled = False
    assert got.compiled
    held = {n: getattr(got, n) for n in NAMES}
    for q, qd in _states(model, 7, 40):
        got.update(q, qd)
        ref.update(q, qd)
        for n in NAMES:
            assert getattr(got, n) is held[n]
            x, y = getattr(got, n), getattr(ref, n)
            tol = 1e-11 * np.abs(y).max() if n == "M_inv" else 1e-12
            np.testing.assert_allclose(x, y, rtol=0, atol=tol, err_msg=n)
        np.testing.assert_allclose(got.M_inv @ got.M, np.eye(7), atol=1e-9)
        np.testing.assert_array_equal(got.M, got.M.T)


def test_views_stay_on_pinocchio_memory(models):
    """The joint placement/velocity/acceleration views and the matrix views still show
    pinocchio's current values after many updates (its `Data` never reallocates)."""
    from cafe.control.terms import MOTION_PARTS, SE3_PARTS, ModelTerms, vector_view

    model = models["left"]
    terms = ModelTerms(model)
    assert terms.oMi is not None
    d = terms.data
    views = terms._views
    for q, qd in _states(model, 3, 25):
        terms.update(q, qd)
        pin.forwardKinematics(model, d, q + 0.1, qd, qd)  # any later call, too
        dM, dJ, nle, g, oMi, v, a = views
        np.testing.assert_array_equal(dM, d.M)
        np.testing.assert_array_equal(dJ, d.J)
        np.testing.assert_array_equal(nle, d.nle)
        np.testing.assert_array_equal(g, d.g)
        for j in range(model.njoints):
            H = d.oMi[j]
            np.testing.assert_array_equal(oMi[j], np.r_[H.rotation.ravel(order="F"), H.translation])
            np.testing.assert_array_equal(v[j], d.v[j].vector)
            np.testing.assert_array_equal(a[j], d.a[j].vector)
    assert not terms.oMi.flags.writeable
    other = model.createData()  # a view is per Data
    view = vector_view(other.oMi, 12, SE3_PARTS)
    assert view is not None and not np.shares_memory(view, terms.oMi)
    assert vector_view(other.v, 12, MOTION_PARTS) is None  # wrong width: refused


@pytest.mark.skipif(not qp_kernel.AVAILABLE, reason="numba kernels off")
def test_non_positive_definite_inertia_falls_back_to_pinocchio(models):
    """If the Cholesky factor fails (never for a real arm: here a negative M is handed to
    the kernel), `update` fills every term with the reference path instead."""
    from cafe.control.terms import ModelTerms

    model = models["left"]
    terms, ref = ModelTerms(model), ModelTerms(model)
    ref.compiled = False
    terms._views = (-np.eye(7), *terms._views[1:])
    q, qd = next(_states(model, 1, 1))
    terms.update(q, qd)
    ref.update(q, qd)
    for n in NAMES:
        np.testing.assert_array_equal(getattr(terms, n), getattr(ref, n), err_msg=n)
