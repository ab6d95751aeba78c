"""OSQP's own C API through ctypes: the same library and the same solver, without the
pybind11 wrapper's per-call work.

`osqp.ext_builtin` (the shared library behind `osqp.OSQP`) exports OSQP's public C API
(`osqp_setup`, `osqp_update_data_vec`, `osqp_update_data_mat`, `osqp_solve`, ...). Through
the Python wrapper a solve costs ~12 µs more per arm on the AMD VM (argument conversion,
a fresh copy of x, y and the info struct on every read; docs/control.md "Issue 12,
seventh pass"); here the value arrays are passed as fixed pointers, the solution is read
through numpy views onto OSQP's own arrays, and every call releases the GIL (ctypes.CDLL).

The structs are the public ones of `osqp_api_types.h` (OSQP 1.x). Their layout is not
trusted: `CApiWorkspace.available()` checks it once per process by setting up the same
small QP through both interfaces and comparing the defaults, the solution, the iteration
count and the status; any difference (another OSQP build, packed settings, 64-bit
indices) and `QPSolver` keeps the Python wrapper.

**Held scaling** (`CApiWorkspace(..., hold_scaling=True)`): OSQP 1.x redoes its Ruiz
equilibration from scratch on every `osqp_update_data_mat` (unscale, replace, rescale: two
thirds of the update's time). Held, the equilibration OSQP computed at set-up is kept:
the new values are multiplied by the set-up's c·D_i·D_j (P) and E_i·D_j (A) and handed over
with the workspace's `scaling` switched off for that one call, so OSQP takes them as
already scaled; its termination test still runs on the unscaled residuals (the stored D,
E, c). Reading D, E, c needs OSQP's private `OSQPWorkspace` layout: `_held_scaling()`
reads it only for the OSQP version it was written against and checks it (lengths, D·D⁻¹ =
1, c·c⁻¹ = 1) before any use; `held_scaling_available()` also solves a small QP both ways.
"""

from __future__ import annotations

import ctypes
import functools
import math

import numpy as np

_FLOAT = ctypes.c_double
_FLOAT_P = ctypes.POINTER(_FLOAT)

_HELD_SCALING_VERSIONS = ("1.0.0",)
"""OSQP library versions whose private workspace layout `_WORK_SCALING_OFFSET` describes."""
_WORK_SCALING_OFFSET = 29 * 8
"""Byte offset of `OSQPScaling* scaling` in OSQP 1.0's `OSQPWorkspace`
(include/private/types.h, non-embedded build): 29 members of 8 bytes (pointers and
doubles) before it."""


def _int_type():
    from osqp import ext_builtin

    return ctypes.c_longlong if int(ext_builtin.OSQP_USE_LONG) == 1 else ctypes.c_int


_SETTINGS_FIELDS = (  # osqp_api_types.h, OSQPSettings, in order; "i" OSQPInt, "e" enum, "f" float
    ("device", "i"),
    ("linsys_solver", "e"),
    ("allocate_solution", "i"),
    ("verbose", "i"),
    ("profiler_level", "i"),
    ("warm_starting", "i"),
    ("scaling", "i"),
    ("polishing", "i"),
    ("rho", "f"),
    ("rho_is_vec", "i"),
    ("sigma", "f"),
    ("alpha", "f"),
    ("cg_max_iter", "i"),
    ("cg_tol_reduction", "i"),
    ("cg_tol_fraction", "f"),
    ("cg_precond", "e"),
    ("adaptive_rho", "i"),
    ("adaptive_rho_interval", "i"),
    ("adaptive_rho_fraction", "f"),
    ("adaptive_rho_tolerance", "f"),
    ("max_iter", "i"),
    ("eps_abs", "f"),
    ("eps_rel", "f"),
    ("eps_prim_inf", "f"),
    ("eps_dual_inf", "f"),
    ("scaled_termination", "i"),
    ("check_termination", "i"),
    ("check_dualgap", "i"),
    ("time_limit", "f"),
    ("delta", "f"),
    ("polish_refine_iter", "i"),
)


@functools.cache
def _types():
    """(library, Settings, Info, Solution, Solver, Csc) ctypes definitions."""
    from osqp import ext_builtin

    lib = ctypes.CDLL(ext_builtin.__file__)  # CDLL: every call releases the GIL
    c_int_t = _int_type()
    kinds = {"i": c_int_t, "e": ctypes.c_int, "f": _FLOAT}

    class Settings(ctypes.Structure):
        _fields_ = [(name, kinds[k]) for name, k in _SETTINGS_FIELDS]

    class Info(ctypes.Structure):
        _fields_ = [
            ("status", ctypes.c_char * 32),
            ("status_val", c_int_t),
            ("status_polish", c_int_t),
            ("obj_val", _FLOAT),
            ("dual_obj_val", _FLOAT),
            ("prim_res", _FLOAT),
            ("dual_res", _FLOAT),
            ("duality_gap", _FLOAT),
            ("iter", c_int_t),
            ("rho_updates", c_int_t),
            ("rho_estimate", _FLOAT),
            ("setup_time", _FLOAT),
            ("solve_time", _FLOAT),
            ("update_time", _FLOAT),
            ("polish_time", _FLOAT),
            ("run_time", _FLOAT),
            ("primdual_int", _FLOAT),
            ("rel_kkt_error", _FLOAT),
        ]

    class Solution(ctypes.Structure):
        _fields_ = [(n, _FLOAT_P) for n in ("x", "y", "prim_inf_cert", "dual_inf_cert")]

    class Solver(ctypes.Structure):
        _fields_ = [
            ("settings", ctypes.POINTER(Settings)),
            ("solution", ctypes.POINTER(Solution)),
            ("info", ctypes.POINTER(Info)),
            ("work", ctypes.c_void_p),
        ]

    class Csc(ctypes.Structure):
        _fields_ = [
            ("m", c_int_t),
            ("n", c_int_t),
            ("p", ctypes.POINTER(c_int_t)),
            ("i", ctypes.POINTER(c_int_t)),
            ("x", _FLOAT_P),
            ("nzmax", c_int_t),
            ("nz", c_int_t),
            ("owned", c_int_t),
        ]

    vp = ctypes.c_void_p
    lib.osqp_set_default_settings.argtypes = [ctypes.POINTER(Settings)]
    lib.osqp_set_default_settings.restype = None
    lib.osqp_setup.argtypes = [
        ctypes.POINTER(ctypes.POINTER(Solver)),
        ctypes.POINTER(Csc), vp, ctypes.POINTER(Csc), vp, vp, c_int_t, c_int_t,
        ctypes.POINTER(Settings),
    ]  # fmt: skip
    lib.osqp_setup.restype = c_int_t
    for name, args in (
        ("osqp_solve", [vp]),
        ("osqp_cleanup", [vp]),
        ("osqp_update_data_vec", [vp, vp, vp, vp]),
        ("osqp_update_data_mat", [vp, vp, vp, c_int_t, vp, vp, c_int_t]),
        ("osqp_warm_start", [vp, vp, vp]),
        ("osqp_update_settings", [vp, ctypes.POINTER(Settings)]),
    ):
        fn = getattr(lib, name)
        fn.argtypes = args
        fn.restype = c_int_t
    return lib, Settings, Info, Solution, Solver, Csc, c_int_t


class CApiWorkspace:
    """One OSQP workspace set up and driven through the C API.

    `P` (upper triangle) and `A` are scipy CSC matrices whose pattern never changes; `q`,
    `l`, `u`, `Px`, `Ax` are the caller's float64 arrays, kept by reference: `update_vec()`
    / `update_mat()` hand OSQP their *current* values. `x`, `y` are read-only views onto
    OSQP's solution (valid until the next solve); `status`, `iterations`, `solve_time_s`
    are read from OSQP's info struct.
    """

    def __init__(self, P, q, A, l, u, Px, Ax, settings: dict, hold_scaling: bool = False) -> None:
        lib, Settings, _, _, Solver, Csc, c_int_t = _types()
        self._lib = lib
        self._settings = Settings()
        lib.osqp_set_default_settings(ctypes.byref(self._settings))
        self._settings.verbose = 0
        self._set(settings)
        self._keep = []  # arrays OSQP's set-up reads (it copies them, but keep them alive)

        def csc(M):
            itype = np.int64 if c_int_t is ctypes.c_longlong else np.int32
            ip = np.ascontiguousarray(M.indptr, dtype=itype)
            ii = np.ascontiguousarray(M.indices, dtype=ip.dtype)
            xx = np.ascontiguousarray(M.data, dtype=np.float64)
            self._keep += [ip, ii, xx]
            return Csc(
                M.shape[0], M.shape[1],
                ip.ctypes.data_as(ctypes.POINTER(c_int_t)),
                ii.ctypes.data_as(ctypes.POINTER(c_int_t)),
                xx.ctypes.data_as(_FLOAT_P), M.nnz, -1, 0,
            )  # fmt: skip

        self._P, self._A = csc(P), csc(A)
        m, n = A.shape
        self._solver = ctypes.POINTER(Solver)()
        for arr in (q, l, u, Px, Ax):
            if arr.dtype != np.float64 or not arr.flags.c_contiguous:
                raise ValueError("OSQP value arrays must be contiguous float64")
        self._arrays = (q, l, u, Px, Ax)  # referenced: their pointers are fixed below
        rc = lib.osqp_setup(
            ctypes.byref(self._solver), ctypes.byref(self._P), q.ctypes.data,
            ctypes.byref(self._A), l.ctypes.data, u.ctypes.data, m, n,
            ctypes.byref(self._settings),
        )  # fmt: skip
        if rc != 0 or not self._solver:
            raise RuntimeError(f"osqp_setup returned {rc}")
        self._ptr = ctypes.cast(self._solver, ctypes.c_void_p).value
        self._q, self._l, self._u = q.ctypes.data, l.ctypes.data, u.ctypes.data
        self._Px, self._Ax = Px.ctypes.data, Ax.ctypes.data
        self._nP, self._nA = len(Px), len(Ax)
        solver = self._solver.contents
        self._info = solver.info.contents
        sol = solver.solution.contents
        self.x = np.ctypeslib.as_array(sol.x, shape=(n,))
        self.y = np.ctypeslib.as_array(sol.y, shape=(m,))
        self.x.flags.writeable = False
        self.y.flags.writeable = False
        # Bound methods and pointers looked up once: the hot path is three C calls.
        self._vec = lib.osqp_update_data_vec
        self._mat = lib.osqp_update_data_mat
        self._solve = lib.osqp_solve
        self.scaling_held = False
        """`update_mat` scales with the set-up's equilibration (see the module docstring)."""
        self.scaling_note = "not asked for: control.osqp_hold_scaling is false"
        """Why the scaling is not held, one line (None when it is)."""
        if hold_scaling:
            self._hold_scaling(P, A, Px, Ax)

    def _hold_scaling(self, P, A, Px, Ax, check: bool = True) -> None:
        """Switch `update_mat` to the held scaling if OSQP's workspace can be read here."""
        passes = int(self._solver.contents.settings.contents.scaling)
        if passes == 0:
            self.scaling_note = "nothing to hold: control.osqp_scaling is 0"
            return
        why_not = held_scaling_available() if check else None
        if why_not is not None:
            self.scaling_note = why_not
            return
        found = _held_scaling(self._lib, self._solver.contents.work, A.shape[1], A.shape[0])
        if isinstance(found, str):
            self.scaling_note = found
            return
        c, D, E = found

        def cols(M):
            return np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))

        # The set-up's scaling, per value: OSQP's scaled P is c D P D, its scaled A is E A D.
        self._P_factor = c * D[P.indices] * D[cols(P)]
        self._A_factor = E[A.indices] * D[cols(A)]
        self._Px_new, self._Ax_new = Px, Ax
        self._Px_scaled = np.empty_like(self._P_factor)
        self._Ax_scaled = np.empty_like(self._A_factor)
        self._Px_scaled_p = self._Px_scaled.ctypes.data
        self._Ax_scaled_p = self._Ax_scaled.ctypes.data
        self._osqp_settings = self._solver.contents.settings.contents  # OSQP's own copy
        self._passes = passes
        self.scaling_held = True
        self.scaling_note = None

    def update_vec(self) -> None:
        """q, l, u ← the caller's arrays (OSQP scales them)."""
        self._vec(self._ptr, self._q, self._l, self._u)

    def update_mat(self) -> int:
        """P, A values ← the caller's Px, Ax (OSQP rescales, or the held scaling is applied,
        and refactorises)."""
        if self.scaling_held:
            return self._update_mat_held()
        return self._mat(self._ptr, self._Px, None, self._nP, self._Ax, None, self._nA)

    def _update_mat_held(self) -> int:
        """P, A values ← the caller's Px, Ax scaled with the set-up's equilibration (OSQP
        refactorises; its D, E, c stay)."""
        np.multiply(self._Px_new, self._P_factor, out=self._Px_scaled)
        np.multiply(self._Ax_new, self._A_factor, out=self._Ax_scaled)
        settings = self._osqp_settings
        settings.scaling = 0  # for this call only: OSQP then takes the values as scaled
        try:
            return self._mat(
                self._ptr, self._Px_scaled_p, None, self._nP, self._Ax_scaled_p, None, self._nA
            )
        finally:
            settings.scaling = self._passes

    def solve(self) -> None:
        self._solve(self._ptr)

    @property
    def status(self) -> int:
        return self._info.status_val

    @property
    def iterations(self) -> int:
        return self._info.iter

    @property
    def solve_time_s(self) -> float:
        return self._info.solve_time

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        x = np.ascontiguousarray(x, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        self._lib.osqp_warm_start(self._ptr, x.ctypes.data, y.ctypes.data)

    def update_settings(self, **settings) -> None:
        """`osqp_update_settings` with these fields changed (those OSQP allows after
        set-up; it ignores the others, as the wrapper does)."""
        self._set(settings)
        rc = self._lib.osqp_update_settings(self._ptr, ctypes.byref(self._settings))
        if rc != 0:
            raise ValueError(f"osqp_update_settings returned {rc} for {settings}")

    def _set(self, settings: dict) -> None:
        """Write settings into our struct (booleans as OSQP's integers)."""
        for key, value in settings.items():
            setattr(self._settings, key, int(value) if isinstance(value, bool) else value)

    def close(self) -> None:
        if getattr(self, "_ptr", None):
            self._lib.osqp_cleanup(self._ptr)
            self._ptr = None

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order
        try:
            self.close()
        except Exception:
            pass


def _small_qp(seed) -> tuple:
    """(P upper triangle, A, q, l, u) of a small strictly convex QP with box rows (6
    variables, 9 rows), from a seed or a numpy Generator: the start-up checks' test case."""
    import scipy.sparse as sp

    rng = np.random.default_rng(seed)
    n, m = 6, 9
    G = rng.standard_normal((n, n))
    P = sp.csc_matrix(np.triu(G @ G.T + n * np.eye(n)))
    A = sp.csc_matrix(rng.standard_normal((m, n)))
    return P, A, rng.standard_normal(n), -np.ones(m), np.ones(m)


@functools.cache
def available() -> str | None:
    """None if the C API path can be used here, else why not (one line). Checked once per
    process: OSQP's default settings as read through our struct against the wrapper's,
    then one small QP solved through both interfaces, compared exactly."""
    try:
        import osqp
        from osqp import ext_builtin

        lib, Settings, *_ = _types()
        ours = Settings()
        lib.osqp_set_default_settings(ctypes.byref(ours))
        theirs = ext_builtin.OSQPSettings()
        ext_builtin.osqp_set_default_settings(theirs)
        for name, kind in _SETTINGS_FIELDS:
            if hasattr(theirs, name):
                value = getattr(theirs, name)
                if getattr(ours, name) != (float(value) if kind == "f" else int(value)):
                    return f"OSQP's settings layout differs at '{name}'"
        if ours.allocate_solution != 1:
            return "OSQP's settings layout differs at 'allocate_solution'"
        P, A, q, lo, hi = _small_qp(0)
        st = dict(warm_starting=1, polishing=0, eps_abs=1e-5, eps_rel=1e-5, max_iter=500)
        ref = osqp.OSQP()
        ref.setup(P=P, q=q, A=A, l=lo, u=hi, verbose=False, **st)
        r = ref.solve(raise_error=False)
        Px, Ax = P.data.copy(), A.data.copy()
        ws = CApiWorkspace(P, q, A, lo, hi, Px, Ax, st)
        ws.solve()
        same = (
            ws.status == int(r.info.status_val)
            and ws.iterations == int(r.info.iter)
            and np.array_equal(ws.x, r.x)
            and np.array_equal(ws.y, r.y)
        )
        ws.close()
        return None if same else "OSQP's C API gave another result than its Python wrapper"
    except Exception as exc:  # any surprise: keep the wrapper
        return f"OSQP's C API is not usable here ({type(exc).__name__}: {exc})"


def _version(lib) -> str:
    fn = lib.osqp_version
    fn.argtypes, fn.restype = [], ctypes.c_char_p
    return fn().decode()


def _held_scaling(
    lib, work: int | None, n: int, m: int
) -> tuple[float, np.ndarray, np.ndarray] | str:
    """(c, D, E) of the equilibration in OSQP's workspace (copies: held, it never changes),
    or why it cannot be read here (one line). Each pointer is followed only after what it
    came with looked right, so a layout we do not know is refused, not dereferenced."""
    version = _version(lib)
    if version not in _HELD_SCALING_VERSIONS:
        known = ", ".join(_HELD_SCALING_VERSIONS)
        return f"OSQP {version}'s workspace layout is not known (known: {known})"
    if not work:
        return "OSQP's workspace is missing"
    *_, c_int_t = _types()

    class Vector(ctypes.Structure):  # OSQPVectorf (algebra/builtin/algebra_impl.h)
        _fields_ = [("values", _FLOAT_P), ("length", c_int_t)]

    class Scaling(ctypes.Structure):  # OSQPScaling (include/private/types.h)
        _fields_ = [
            ("c", _FLOAT),
            ("D", ctypes.POINTER(Vector)),
            ("E", ctypes.POINTER(Vector)),
            ("cinv", _FLOAT),
            ("Dinv", ctypes.POINTER(Vector)),
            ("Einv", ctypes.POINTER(Vector)),
        ]

    layout = f"OSQP {version}'s workspace does not look as expected"
    address = ctypes.c_void_p.from_address(work + _WORK_SCALING_OFFSET).value
    if not address:
        return layout
    s = Scaling.from_address(address)
    if not (
        math.isfinite(s.c) and math.isfinite(s.cinv) and s.c > 0 and abs(s.c * s.cinv - 1) < 1e-12
    ):
        return layout
    vectors = (s.D, s.E, s.Dinv, s.Einv)
    if not all(vectors) or len({ctypes.cast(v, ctypes.c_void_p).value for v in vectors}) != 4:
        return layout
    if tuple(v.contents.length for v in vectors) != (n, m, n, m):
        return layout
    D, E, Dinv, Einv = (
        np.ctypeslib.as_array(v.contents.values, shape=(v.contents.length,)).copy() for v in vectors
    )
    for X, Xinv in ((D, Dinv), (E, Einv)):
        if not (np.all(X > 0) and np.allclose(X * Xinv, 1.0, rtol=0.0, atol=1e-12)):
            return layout
    return float(s.c), D, E


@functools.cache
def held_scaling_available() -> str | None:
    """None if `hold_scaling` works here, else why not (one line). Checked once per
    process: after new P and A values, a workspace with the held scaling must find the
    same optimum as OSQP set up afresh on those values (both solved to 1e-10)."""
    try:
        import scipy.sparse as sp

        if available() is not None:
            return available()
        rng = np.random.default_rng(1)
        P, A, q, lo, hi = _small_qp(rng)
        n = A.shape[1]
        st = dict(polishing=0, eps_abs=1e-10, eps_rel=1e-10, max_iter=20000, scaling=10)
        Px, Ax = P.data.copy(), A.data.copy()
        held = CApiWorkspace(P, q, A, lo, hi, Px, Ax, st)
        held._hold_scaling(P, A, Px, Ax, check=False)
        if not held.scaling_held:
            return held.scaling_note
        held.solve()
        # New values, a few times larger or smaller than those the scaling was made for.
        Px *= rng.uniform(0.3, 3.0, Px.size)
        Px[P.indptr[1:] - 1] += 2.0 * n  # each column's last entry, the diagonal: P stays definite
        Ax *= rng.uniform(0.3, 3.0, Ax.size)
        held.update_mat()
        held.solve()
        P2 = sp.csc_matrix((Px.copy(), P.indices, P.indptr), shape=P.shape)
        A2 = sp.csc_matrix((Ax.copy(), A.indices, A.indptr), shape=A.shape)
        fresh = CApiWorkspace(P2, q, A2, lo, hi, P2.data.copy(), A2.data.copy(), st)
        fresh.solve()
        same = (
            held.status == fresh.status == 1
            and np.allclose(held.x, fresh.x, rtol=0.0, atol=1e-7)
            and np.allclose(held.y, fresh.y, rtol=0.0, atol=1e-7)
        )
        held.close()
        fresh.close()
        return None if same else "OSQP with the held scaling found another optimum"
    except Exception as exc:  # any surprise: OSQP rescales as it always does
        return f"OSQP's scaling cannot be held here ({type(exc).__name__}: {exc})"
