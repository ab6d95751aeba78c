"""One OSQP instance per arm: set up once, then values-only updates and warm-started solves.

OSQP is driven through its own C API (`osqp_capi`, ctypes: every call releases the GIL,
the solution is read through views, ~12 µs less per arm and tick than the Python wrapper)
where its struct layout checks out, else through its Python wrapper, which releases the
GIL during `solve()` but holds it during the matrix update (the KKT refactorisation);
`bench/solver.py` measures both. The service solves both arms on the loop thread: one
arm's iterations on a worker thread beside the other arm's work made the tick slower on
the 2-core AMD VM (docs/control.md, "Two arms on two threads"; measured with the wrapper).
"""

from __future__ import annotations

import ctypes
import signal

import numpy as np
import osqp

from cafe.control import osqp_capi
from cafe.control.errors import ControlSetupError
from cafe.control.qp import MpcQP


def _interrupt_probe():
    """OSQP's own `osqp_is_interrupted()` (its SIGINT flag, reset when each solve starts),
    or None where the extension does not export it."""
    try:
        from osqp import ext_builtin

        fn = ctypes.CDLL(ext_builtin.__file__).osqp_is_interrupted
    except (ImportError, OSError, AttributeError):  # pragma: no cover - other OSQP builds
        return None
    fn.restype = ctypes.c_int
    fn.argtypes = []
    return fn


_osqp_interrupted = _interrupt_probe()

OSQP_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
OSQP_TIME_LIMIT_REACHED = int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED)
OSQP_SIGINT = int(osqp.SolverStatus.OSQP_SIGINT)


ALPHA = 1.8
"""OSQP's over-relaxation (its default 1.6). With `CHECK_DUALGAP` off, 1.8 keeps the
unreachable lock-step scenarios' arms farther apart (docs/control.md, "OSQP settings")."""
CHECK_DUALGAP = False
"""OSQP 1.x's duality-gap termination test, on top of the primal and dual residuals (on by
default, new in OSQP 1.0). Off, the replayed closed-loop QPs need 25 / 40 iterations p95 /
p99 instead of 30 / 70 (`bench/osqp_sweep.py`): the residual tests at `eps_abs` /
`eps_rel` are what bound the constraint error, the gap test only the cost."""


class _WrapperCore:
    """OSQP's Python wrapper (its pybind11 solver object) behind the interface of
    `osqp_capi.CApiWorkspace`: where the C API check fails (another OSQP build)."""

    def __init__(self, qp: MpcQP, settings: dict) -> None:
        self._qp = qp
        self._osqp = osqp.OSQP()
        self._osqp.setup(P=qp.P_csc(), q=qp.cost_linear, A=qp.A_csc(), l=qp.l, u=qp.u, **settings)
        self._solver = self._osqp._solver

    # The pybind11 solver object directly: `OSQP.update/solve` add ~25 µs per tick (bound
    # clamping copies, a SimpleNamespace of every info field, derivative caches). Our
    # bounds are finite, so nothing needs clamping.
    def update_vec(self) -> None:
        qp = self._qp
        self._solver.update_data_vec(q=qp.cost_linear, l=qp.l, u=qp.u)

    def update_mat(self) -> None:
        self._solver.update_data_mat(P_x=self._qp.Px, P_i=None, A_x=self._qp.Ax, A_i=None)

    def solve(self) -> None:
        self._solver.solve()

    @property
    def status(self) -> int:
        return int(self._solver.info.status_val)

    @property
    def iterations(self) -> int:
        return int(self._solver.info.iter)

    @property
    def solve_time_s(self) -> float:
        return float(self._solver.info.solve_time)

    @property
    def x(self) -> np.ndarray:
        return self._solver.solution.x

    @property
    def y(self) -> np.ndarray:
        return self._solver.solution.y

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        self._osqp.warm_start(x=x, y=y)

    def update_settings(self, **settings) -> None:
        self._osqp.update_settings(**settings)


INTERFACES = ("auto", "c_api", "wrapper")
"""How `QPSolver` drives OSQP: its C API through ctypes (`osqp_capi`; auto: where its
layout check passes), or its Python wrapper."""


class QPSolver:
    """Owns the OSQP workspace of one `MpcQP`.

    `solve()` pushes the builder's current value arrays (`Px`, `Ax`, `q`, `l`, `u`) into
    OSQP (pattern unchanged), solves from the previous solution (warm start) and returns
    OSQP's integer status; the primal solution is copied into `x`. `interface`: see
    `INTERFACES`; `self.interface` says which one runs. `hold_scaling`: keep the Ruiz
    equilibration OSQP computed at set-up instead of its redoing it on every push (C API
    only, `osqp_capi` "Held scaling"; `control.osqp_hold_scaling`); `scaling_held` says
    whether it is, `scaling_note` why not.
    """

    def __init__(
        self,
        qp: MpcQP,
        time_limit: float,
        eps_abs: float = 1e-3,
        eps_rel: float = 1e-3,
        max_iter: int = 200,
        check_termination: int = 5,
        rho: float = 0.1,
        adaptive_rho_interval: int = 25,
        scaling: int = 5,
        alpha: float = ALPHA,
        check_dualgap: bool = CHECK_DUALGAP,
        interface: str = "auto",
        hold_scaling: bool = True,
    ) -> None:
        if interface not in INTERFACES:
            raise ControlSetupError(f"interface must be one of {INTERFACES}, got {interface!r}")
        self.qp = qp
        self.settings = dict(
            warm_starting=True,
            polishing=False,
            time_limit=float(time_limit),
            eps_abs=float(eps_abs),
            eps_rel=float(eps_rel),
            max_iter=int(max_iter),
            check_termination=int(check_termination),
            rho=float(rho),
            adaptive_rho=1,  # iteration-based: deterministic, unlike the time-based mode
            adaptive_rho_interval=int(adaptive_rho_interval),
            scaling=int(scaling),  # Ruiz passes (`control.osqp_scaling`)
            alpha=float(alpha),
            check_dualgap=int(bool(check_dualgap)),
        )
        why_not = osqp_capi.available() if interface != "wrapper" else "asked for the wrapper"
        if interface == "c_api" and why_not is not None:
            raise ControlSetupError(f"OSQP's C API cannot be used: {why_not}")
        try:
            if why_not is None:
                self._core = osqp_capi.CApiWorkspace(
                    qp.P_csc(), qp.cost_linear, qp.A_csc(), qp.l, qp.u, qp.Px, qp.Ax,
                    self.settings, hold_scaling=hold_scaling,
                )  # fmt: skip
                self.interface = "c_api"
                self.scaling_held = self._core.scaling_held
                self.scaling_note = self._core.scaling_note
            else:
                self._core = _WrapperCore(qp, dict(verbose=False, **self.settings))
                self.interface = "wrapper"
                self.scaling_held = False
                self.scaling_note = (
                    f"needs OSQP's C API: {why_not}"
                    if hold_scaling
                    else "not asked for: control.osqp_hold_scaling is false"
                )
        except Exception as exc:  # pragma: no cover - depends on OSQP internals
            raise ControlSetupError(f"OSQP set-up failed: {exc}") from exc
        self.x = np.zeros(qp.n)
        """Primal solution of the last solve."""
        self.y = np.zeros(qp.m)
        """Dual solution of the last solve."""
        self.status = 0
        """OSQP status value of the last solve (`osqp.SolverStatus`)."""
        self.iterations = 0
        self.solve_time_s = 0.0
        """OSQP's own solve time of the last solve [s]."""

    def solve(self) -> int:
        """Push the builder's values, solve warm-started, copy the solution; OSQP status."""
        self.push()
        self.run()
        return self.collect()

    # `solve()` in three parts: what holds the GIL with the wrapper (push, collect) and what
    # does not (run); bench/osqp_sweep.py records the QPs at push() and the results at
    # collect().
    def push(self) -> None:
        """Hand the builder's current values to OSQP (scaling + KKT refactorisation)."""
        self._core.update_vec()
        self._core.update_mat()

    def run(self) -> None:
        """OSQP's iterations from the previous solution (the GIL is released meanwhile)."""
        self._core.solve()

    def collect(self) -> int:
        """Read the status, iterations and solution of `run()`; returns OSQP's status.
        Call on the main thread: it hands on a SIGINT that OSQP's handler took."""
        core = self._core
        self.status = core.status
        if self.status == OSQP_SIGINT or (_osqp_interrupted is not None and _osqp_interrupted()):
            # OSQP catches SIGINT during a solve (its own handler, restored afterwards) and
            # only stops the solve: hand the signal on to the process (e.g. the service's
            # shutdown handler), which would otherwise never see this Ctrl-C. A SIGINT that
            # lands after OSQP's last check of its flag leaves the status "solved" but the
            # flag set: without the probe that Ctrl-C was lost and the service never
            # stopped (seen once in the suite: `cafe serve` ignored SIGINT for 30 s).
            signal.raise_signal(signal.SIGINT)
        self.iterations = core.iterations
        self.solve_time_s = core.solve_time_s
        self.x[:] = core.x
        self.y[:] = core.y
        return self.status

    def warm_start(self, x: np.ndarray | None = None, y: np.ndarray | None = None) -> None:
        """Restart from (x, y) (zeros when None), e.g. after a non-finite solution."""
        self._core.warm_start(
            np.zeros(self.qp.n) if x is None else x, np.zeros(self.qp.m) if y is None else y
        )

    def set_time_limit(self, time_limit: float) -> None:
        """Change OSQP's time limit [s] (set-up path, not per tick)."""
        self.update_settings(time_limit=float(time_limit))

    def update_settings(self, **settings) -> None:
        """Change OSQP settings that may change after set-up (`osqp_update_settings`:
        tolerances, limits, alpha, ...; set-up path, not per tick)."""
        self.settings.update(settings)
        self._core.update_settings(**settings)
