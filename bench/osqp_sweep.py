"""OSQP settings sweep (issue #12): replay recorded per-tick QPs through each candidate.

Step 1 records, per arm and per tick, the QP that `QPSolver.solve()` pushes into OSQP
(`Px`, `Ax`, `q`, `l`, `u`; the sparsity pattern is fixed, see `cafe.control.qp.MpcQP`),
plus the set-up data of each arm's workspace, from closed-loop MuJoCo runs:

- `lissajous`: bench/solver.py's loop (one `BimanualController`, both arms on the fast
  mirrored Lissajous, shipped config);
- the lock-step limit scenarios of `cafe.teleop.limit_scenarios` (as
  tests/test_control_limits.py runs them: `control_cfg(cfg, feedforward=True)`), in full,
  except the two that force a fallback through OSQP's own settings (`fallback_*`).

Every recording uses OSQP's time limit 0.1 s, so that the QP sequence does not depend on the
machine's load, and the settings `QPSolver` ships (`--record-with base`: those before the
sweep). The recording is cached (`--record-file`, an `.npz`); `--rerecord` redoes it.

Step 2 replays the same sequence (open loop: every variant solves the same data) through
a fresh OSQP workspace per arm and stream, warm-started tick after tick exactly as
`QPSolver` does (`update_data_vec`, `update_data_mat`, `solve` on the pybind `_solver`;
zeros warm start after a status other than solved / time limit, as the controller does).
Per variant: OSQP iterations p50/p95/p99/max over all ticks (and for the limit scenarios
alone), the status counts (max-iteration and other unsolved ticks), and the update+solve
thread CPU time (`time.thread_time_ns`, per tick the minimum over `--repeat` passes, the
variants interleaved in a shuffled order each pass) and wall time (`perf_counter_ns`).
A warm-up replay precedes the measurements. The replay's time limit is 0.1 s as well
(iteration counts then do not depend on the load); `over_0.8ms` counts ticks whose
update+solve thread time exceeded the shipped 0.8 ms limit.

    python bench/osqp_sweep.py --json bench/results/osqp_sweep.json
    python bench/osqp_sweep.py --only base,alpha=1.8 --repeat 5
    python bench/osqp_sweep.py --only shipped+capi=1,shipped+capi=1+held=1 --repeat 5

Two variant keys choose how the replay drives OSQP rather than a setting: `capi=1` through
OSQP's C API as the controller does (`cafe.control.osqp_capi`; otherwise the pybind
`_solver`), `held=1` with the set-up's equilibration held (`control.osqp_hold_scaling`,
through the C API). The shipped controller is `shipped+capi=1+held=1`.

A replay is open loop: it compares iteration counts and cost fairly, but says nothing about
safety or tracking — a winner must pass the closed-loop tests (tests/test_control_limits.py)
and bench/control_steps.py. Timings depend on the machine and its load: this is not a test.
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import time
from pathlib import Path

import numpy as np
from _serve_harness import machine, percentiles, write_report  # bench/ is the script's folder

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import osqp  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from cafe import ARMS  # noqa: E402
from cafe.control import solver as solver_mod  # noqa: E402

SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
TIME_LIMIT = int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED)
MAX_ITER = int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED)

SKIP_SCENARIOS = ("fallback_time_limit", "fallback_max_iter")

# The settings before issue #12's sweep (cafe/control/solver.py + config defaults), which
# every variant starts from ('base'); the replay's time limit is raised (see the
# docstring). 'shipped' is what cafe/control/solver.py sets now.
BASE = {
    "verbose": False,
    "warm_starting": True,
    "polishing": False,
    "time_limit": 0.1,
    "eps_abs": 1e-3,
    "eps_rel": 1e-2,
    "max_iter": 400,
    "check_termination": 5,
    "rho": 0.1,
    "adaptive_rho": 1,
    "adaptive_rho_interval": 25,
    "scaling": 5,
}


def shipped() -> dict:
    """The settings `QPSolver` ships, as overrides of `BASE`."""
    return {"alpha": solver_mod.ALPHA, "check_dualgap": int(solver_mod.CHECK_DUALGAP)}


def default_variants() -> dict[str, dict]:
    """name → settings overriding `BASE` (single-setting sweeps; combinations via --only)."""
    v: dict[str, dict] = {"base": {}, "shipped": shipped()}
    for a in (1.4, 1.7, 1.8, 1.9):
        v[f"alpha={a}"] = {"alpha": a}
    for r in (0.03, 0.3, 1.0):
        v[f"rho={r}"] = {"rho": r}
    for s in (1e-5, 1e-4):
        v[f"sigma={s:g}"] = {"sigma": s}
    for i in (5, 10, 15, 50):
        v[f"interval={i}"] = {"adaptive_rho_interval": i}
    for c in (1, 2, 10):
        v[f"check={c}"] = {"check_termination": c}
    for t in (2.0, 3.0):
        v[f"tolerance={t:g}"] = {"adaptive_rho_tolerance": t}
    v["dualgap=0"] = {"check_dualgap": 0}
    v["adaptive_rho=0"] = {"adaptive_rho": 0}
    for combo in (
        "dualgap=0+alpha=1.7",
        "dualgap=0+alpha=1.8",
        "dualgap=0+rho=0.03",
        "dualgap=0+interval=10",
        "dualgap=0+check=2",
        "dualgap=0+check=10",
        "dualgap=0+tolerance=3",
        "dualgap=0+alpha=1.8+rho=0.03",
    ):
        v[combo] = parse_variant(combo)
    return v


_KEYS = {
    "alpha": ("alpha", float),
    "rho": ("rho", float),
    "sigma": ("sigma", float),
    "interval": ("adaptive_rho_interval", int),
    "check": ("check_termination", int),
    "tolerance": ("adaptive_rho_tolerance", float),
    "dualgap": ("check_dualgap", int),
    "adaptive_rho": ("adaptive_rho", int),
    "scaling": ("scaling", int),
    "fraction": ("adaptive_rho_fraction", float),
    # Not OSQP settings: how the replay drives OSQP (see `replay`).
    "capi": ("c_api", int),
    "held": ("hold_scaling", int),
}
_DRIVE = ("c_api", "hold_scaling")
"""Variant keys that choose the replay's path, not OSQP settings: through OSQP's C API
(`cafe.control.osqp_capi`, as the controller runs it) and with the set-up's equilibration
held (`control.osqp_hold_scaling`; implies the C API)."""


def parse_variant(name: str) -> dict:
    """'alpha=1.8+interval=10' → {'alpha': 1.8, 'adaptive_rho_interval': 10}; 'base' → {};
    'shipped' → `shipped()`, also within a combination ('shipped+capi=1+held=1')."""
    out: dict = {}
    if name == "base":
        return out
    if name == "shipped":
        return shipped()
    for part in name.split("+"):
        if part == "shipped":
            out |= shipped()
            continue
        k, _, val = part.partition("=")
        key, typ = _KEYS[k]
        out[key] = typ(val)
    return out


# ------------------------------------------------------------------------- recording
class _Recorder:
    """Patches `QPSolver` so that each instance keeps its set-up data and every solve's
    value arrays (copies, taken in `push()`, before the solve) and results (`collect()`):
    both the serial `solve()` and the controller's push / run / collect path."""

    def __init__(self) -> None:
        self.solvers: list = []
        self._init = solver_mod.QPSolver.__init__
        self._push = solver_mod.QPSolver.push
        self._collect = solver_mod.QPSolver.collect

    def __enter__(self):
        rec = self
        init, push, collect = self._init, self._push, self._collect

        def patched_init(obj, qp, *a, **k):
            init(obj, qp, *a, **k)
            obj._rec_setup = _snapshot(qp)
            obj._rec_ticks = []
            obj._rec_out = []
            rec.solvers.append(obj)

        def patched_push(obj):
            obj._rec_ticks.append(_snapshot(obj.qp))
            push(obj)

        def patched_collect(obj):
            st = collect(obj)
            obj._rec_out.append((st, obj.iterations))
            return st

        solver_mod.QPSolver.__init__ = patched_init
        solver_mod.QPSolver.push = patched_push
        solver_mod.QPSolver.collect = patched_collect
        return self

    def __exit__(self, *exc):
        solver_mod.QPSolver.__init__ = self._init
        solver_mod.QPSolver.push = self._push
        solver_mod.QPSolver.collect = self._collect


def _snapshot(qp) -> tuple:
    return (qp.Px.copy(), qp.Ax.copy(), qp.cost_linear.copy(), qp.l.copy(), qp.u.copy())


def _stream(solver_obj) -> dict:
    qp = solver_obj.qp
    P, A = qp.P_csc(), qp.A_csc()
    ticks = solver_obj._rec_ticks
    return {
        "P_indices": P.indices.copy(),
        "P_indptr": P.indptr.copy(),
        "A_indices": A.indices.copy(),
        "A_indptr": A.indptr.copy(),
        "n": qp.n,
        "m": qp.m,
        "setup": solver_obj._rec_setup,
        "Px": np.array([t[0] for t in ticks]),
        "Ax": np.array([t[1] for t in ticks]),
        "q": np.array([t[2] for t in ticks]),
        "l": np.array([t[3] for t in ticks]),
        "u": np.array([t[4] for t in ticks]),
        "rec_status": np.array([o[0] for o in solver_obj._rec_out]),
        "rec_iter": np.array([o[1] for o in solver_obj._rec_out]),
    }


def _arm_of(solver_obj, controllers) -> str:
    for s, c in controllers.items():
        if c.solver is solver_obj:
            return s
    raise RuntimeError("recorded solver not owned by a controller")


def record(
    lissajous_ticks: int, scenarios: list[str] | None, with_settings: dict | None = None
) -> dict[str, dict]:
    """Closed-loop runs → {'stream/arm': stream}; `with_settings` overrides OSQP settings
    of every workspace the controllers set up (None: as shipped)."""
    if with_settings:
        orig_setup = osqp.OSQP.setup

        def setup(self, *a, **k):
            return orig_setup(self, *a, **{**k, **with_settings})

        osqp.OSQP.setup = setup
        # The settings are patched into the Python wrapper's set-up, so record through it
        # (the controller otherwise drives OSQP through its C API: cafe/control/osqp_capi.py).
        capi_available = solver_mod.osqp_capi.available
        solver_mod.osqp_capi.available = lambda: "recording through the Python wrapper"
        try:
            return record(lissajous_ticks, scenarios)
        finally:
            osqp.OSQP.setup = orig_setup
            solver_mod.osqp_capi.available = capi_available
    import pinocchio as pin

    from cafe.config import load_config
    from cafe.control.bimanual import BimanualController
    from cafe.robot.hal import RobotCommand
    from cafe.robot.mujoco_backend import MujocoRobot
    from cafe.robot.panda import load_arm_model
    from cafe.teleop.limit_scenarios import SCENARIOS, BiLockStep, lissajous, run_scenario
    from cafe.teleop.lockstep import control_cfg

    cfg = load_config()
    models = {s: load_arm_model(cfg.robot.arms[s].base.se3()) for s in ARMS}
    robot = MujocoRobot(cfg)
    streams: dict[str, dict] = {}

    # bench/solver.py's loop, shipped config (time limit raised: load-independent data).
    c0 = cfg.model_copy(update={"control": cfg.control.model_copy(update={"time_limit": 0.1})})
    with _Recorder() as rec:
        robot.start()
        bi = BimanualController(models, c0)
        state = robot.read_state()
        home = {}
        for s, c in bi.arms.items():
            c.reset(state.arms[s].q)
            c.terms.update(state.arms[s].q, np.zeros(7))
            home[s] = pin.SE3(c.terms.R_world_ee.copy(), c.terms.p_world_ee.copy())
        cmd = RobotCommand()
        taus = {s: cmd.arms[s].tau for s in ARMS}
        dt = 1.0 / c0.control.rate_hz
        mirror = {"left": 1.0, "right": -1.0}
        for k in range(lissajous_ticks):
            state = robot.read_state()
            tg = {s: lissajous(home[s], k * dt, mirror[s]) for s in ARMS}
            bi.compute(state.arms, tg, taus)
            robot.write_command(cmd)
            robot.advance(dt)
    for so in rec.solvers:
        streams[f"lissajous/{_arm_of(so, bi.arms)}"] = _stream(so)

    names = scenarios or [n for n in SCENARIOS if n not in SKIP_SCENARIOS]
    c1 = control_cfg(cfg, feedforward=True)
    for name in names:
        holder = {}
        orig = BiLockStep.__init__

        def grab(self, *a, _orig=orig, _h=holder, **k):
            _orig(self, *a, **k)
            _h["sim"] = self

        BiLockStep.__init__ = grab
        try:
            with _Recorder() as rec:
                run_scenario(robot, models, c1, SCENARIOS[name])
        finally:
            BiLockStep.__init__ = orig
        ctl = holder["sim"].ctl
        for so in rec.solvers:
            if so._rec_ticks:
                streams[f"{name}/{_arm_of(so, ctl)}"] = _stream(so)
    robot.stop()
    return streams


def save(path: Path, streams: dict[str, dict]) -> None:
    flat = {}
    for key, st in streams.items():
        for f, v in st.items():
            if f == "setup":
                for i, a in enumerate(v):
                    flat[f"{key}|setup{i}"] = a
            else:
                flat[f"{key}|{f}"] = np.asarray(v)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **flat)


def load(path: Path) -> dict[str, dict]:
    z = np.load(path)
    streams: dict[str, dict] = {}
    for k in z.files:
        key, f = k.split("|")
        streams.setdefault(key, {})[f] = z[k]
    for st in streams.values():
        st["setup"] = tuple(st.pop(f"setup{i}") for i in range(5))
        st["n"], st["m"] = int(st["n"]), int(st["m"])
    return streams


# ------------------------------------------------------------------------- replay
def replay(st: dict, settings: dict, out_cpu: np.ndarray, out_wall: np.ndarray):
    """One stream through a fresh workspace; (iterations, statuses) arrays; per-tick
    update+solve thread/wall time [ns] written into `out_cpu` / `out_wall`."""
    n, m = st["n"], st["m"]
    Px0, Ax0, q0, l0, u0 = st["setup"]
    P = sp.csc_matrix((Px0, st["P_indices"], st["P_indptr"]), shape=(n, n))
    A = sp.csc_matrix((Ax0, st["A_indices"], st["A_indptr"]), shape=(m, n))
    drive = {k: settings[k] for k in _DRIVE if k in settings}
    if drive.get("c_api") or drive.get("hold_scaling"):
        osqp_settings = {k: v for k, v in settings.items() if k not in _DRIVE}
        driver = _CApiDriver(st, P, A, osqp_settings, bool(drive.get("hold_scaling")))
    else:
        driver = _WrapperDriver(st, P, A, settings)
    return _timed(st, driver, out_cpu, out_wall)


def _timed(st: dict, driver, out_cpu: np.ndarray, out_wall: np.ndarray):
    """The replay loop both drivers share: warm start cleared first (ArmController.reset())
    and after a status other than solved / time limit, as the controller does."""
    driver.restart()
    T = st["Px"].shape[0]
    it = np.zeros(T, dtype=int)
    status = np.zeros(T, dtype=int)
    tt, pc = time.thread_time_ns, time.perf_counter_ns
    for k in range(T):
        driver.load(k)
        c0, w0 = tt(), pc()
        driver.step(k)
        w1, c1 = pc(), tt()
        out_cpu[k], out_wall[k] = c1 - c0, w1 - w0
        status[k], it[k] = driver.result()
        if status[k] not in (SOLVED, TIME_LIMIT):
            driver.restart()
    driver.close()
    return it, status


class _WrapperDriver:
    """OSQP's pybind `_solver`, handed each tick's recorded values directly."""

    def __init__(self, st, P, A, settings):
        _, _, q0, l0, u0 = st["setup"]
        self.s = osqp.OSQP()
        self.s.setup(P=P, q=q0, A=A, l=l0, u=u0, **settings)
        self.core = self.s._solver
        self.zx, self.zy = np.zeros(st["n"]), np.zeros(st["m"])
        self.Pxs, self.Axs, self.qs, self.ls, self.us = (st[f] for f in ("Px", "Ax", "q", "l", "u"))

    def restart(self):
        self.s.warm_start(x=self.zx, y=self.zy)

    def load(self, k):
        pass

    def step(self, k):
        core = self.core
        core.update_data_vec(q=self.qs[k], l=self.ls[k], u=self.us[k])
        core.update_data_mat(P_x=self.Pxs[k], P_i=None, A_x=self.Axs[k], A_i=None)
        core.solve()

    def result(self):
        info = self.core.info
        return info.status_val, info.iter

    def close(self):
        pass


class _CApiDriver:
    """OSQP's C API as `QPSolver` drives it (`osqp_capi.CApiWorkspace`, with `hold` its
    held scaling): the recorded values are copied into the arrays the workspace reads
    before each tick's timing starts (`load`)."""

    def __init__(self, st, P, A, settings, hold):
        from cafe.control import osqp_capi

        if osqp_capi.available() is not None:
            raise SystemExit(f"OSQP's C API is not usable here: {osqp_capi.available()}")
        Px0, Ax0, q0, l0, u0 = st["setup"]
        self.arrays = tuple(np.array(a, dtype=np.float64) for a in (Px0, Ax0, q0, l0, u0))
        Px, Ax, q, lo, hi = self.arrays
        self.ws = osqp_capi.CApiWorkspace(P, q, A, lo, hi, Px, Ax, settings, hold_scaling=hold)
        if hold and not self.ws.scaling_held:
            raise SystemExit(f"the held scaling is not available here: {self.ws.scaling_note}")
        self.zx, self.zy = np.zeros(st["n"]), np.zeros(st["m"])
        self.recorded = tuple(st[f] for f in ("Px", "Ax", "q", "l", "u"))

    def restart(self):
        self.ws.warm_start(self.zx, self.zy)

    def load(self, k):
        for dst, src in zip(self.arrays, self.recorded, strict=True):
            dst[:] = src[k]

    def step(self, k):
        ws = self.ws
        ws.update_vec()
        ws.update_mat()
        ws.solve()

    def result(self):
        return self.ws.status, self.ws.iterations

    def close(self):
        self.ws.close()


def sweep(streams: dict[str, dict], variants: dict[str, dict], repeat: int, seed: int) -> dict:
    keys = sorted(streams)
    # Contiguous copies, so that the replay hands OSQP views without conversions.
    for st in streams.values():
        for f in ("Px", "Ax", "q", "l", "u"):
            st[f] = np.ascontiguousarray(st[f], dtype=np.float64)
    total = sum(streams[k]["Px"].shape[0] for k in keys)
    cpu = {v: np.full((repeat, total), np.inf) for v in variants}
    wall = {v: np.full((repeat, total), np.inf) for v in variants}
    its: dict[str, np.ndarray] = {}
    stats: dict[str, np.ndarray] = {}
    limit_mask = np.concatenate(
        [np.full(streams[k]["Px"].shape[0], not k.startswith("lissajous/")) for k in keys]
    )
    # Warm-up: the first stream once with the base settings (imports, caches, allocator).
    w = streams[keys[0]]
    tmp = np.zeros(w["Px"].shape[0])
    replay(w, {**BASE}, tmp, tmp.copy())
    rng = random.Random(seed)
    for r in range(repeat):
        order = list(variants)
        rng.shuffle(order)
        for v in order:
            settings = {**BASE, **variants[v]}
            i0 = 0
            it_all, st_all = [], []
            for k in keys:
                T = streams[k]["Px"].shape[0]
                it, stt = replay(
                    streams[k], settings, cpu[v][r, i0 : i0 + T], wall[v][r, i0 : i0 + T]
                )
                it_all.append(it)
                st_all.append(stt)
                i0 += T
            it_cat, st_cat = np.concatenate(it_all), np.concatenate(st_all)
            if v in its and not (np.array_equal(its[v], it_cat)):
                print(f"note: {v}: iterations differ between passes", file=sys.stderr)
            its[v], stats[v] = it_cat, st_cat
    rec_it = np.concatenate([streams[k]["rec_iter"] for k in keys])
    res = {}
    per_stream_bounds = {}
    i0 = 0
    for k in keys:
        T = streams[k]["Px"].shape[0]
        per_stream_bounds[k] = (i0, i0 + T)
        i0 += T
    for v in variants:
        c = cpu[v].min(axis=0) / 1e3
        wl = wall[v].min(axis=0) / 1e3
        it, stt = its[v], stats[v]
        vals, counts = np.unique(stt, return_counts=True)
        names = {int(x): osqp.SolverStatus(int(x)).name.removeprefix("OSQP_") for x in vals}
        res[v] = {
            "settings": variants[v],
            "iterations": percentiles(it),
            "iterations_limit_scenarios": percentiles(it[limit_mask]),
            "iterations_lissajous": percentiles(it[~limit_mask]),
            "status_counts": {names[int(x)]: int(n) for x, n in zip(vals, counts, strict=True)},
            "unsolved": int(np.sum(stt != SOLVED)),
            # The replay's fidelity: 1.0 for the variant the recording ran with.
            "same_iterations_as_recorded": float(np.mean(it == rec_it)),
            "update_solve_cpu_us": percentiles(c),
            "update_solve_wall_us": percentiles(wl),
            "over_0.8ms": int(np.sum(c > 800.0)),
            "worst_streams_p99_iter": sorted(
                ((k, float(np.percentile(it[a:b], 99))) for k, (a, b) in per_stream_bounds.items()),
                key=lambda x: -x[1],
            )[:3],
        }
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--record-file",
        type=Path,
        default=Path("/tmp/cafe_osqp_sweep_qps.npz"),
        help="cached recording (.npz; made when missing or with --rerecord)",
    )
    ap.add_argument("--rerecord", action="store_true", help="record again")
    ap.add_argument(
        "--record-with",
        choices=("shipped", "base"),
        default="shipped",
        help="OSQP settings of the recorded closed loop (base: those before the sweep)",
    )
    ap.add_argument("--lissajous-ticks", type=int, default=4500, help="ticks of the Lissajous run")
    ap.add_argument("--scenarios", default=None, help="comma-separated scenario names")
    ap.add_argument("--only", default=None, help="comma-separated variants, e.g. base,alpha=1.8")
    ap.add_argument("--add", default=None, help="comma-separated variants added to the default set")
    ap.add_argument("--repeat", type=int, default=3, help="timed passes (min per tick)")
    ap.add_argument("--seed", type=int, default=0, help="variant order shuffle seed")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    if args.rerecord or not args.record_file.exists():
        scen = args.scenarios.split(",") if args.scenarios else None
        # 'base': what BASE leaves at OSQP's defaults, set where QPSolver now differs.
        before = {"alpha": 1.6, "check_dualgap": 1}
        streams = record(args.lissajous_ticks, scen, before if args.record_with == "base" else None)
        save(args.record_file, streams)
        print(f"recorded {len(streams)} streams in {time.perf_counter() - t0:.0f} s")
    streams = load(args.record_file)
    if args.only:
        variants = {v: parse_variant(v) for v in args.only.split(",")}
    else:
        variants = default_variants()
    if args.add:
        variants |= {v: parse_variant(v) for v in args.add.split(",")}
    total = sum(s["Px"].shape[0] for s in streams.values())
    t1 = time.perf_counter()
    res = sweep(streams, variants, args.repeat, args.seed)
    print(
        f"OSQP {osqp.__version__} replay: {len(streams)} streams, {total} QPs, "
        f"{len(variants)} variants x {args.repeat} passes in {time.perf_counter() - t1:.0f} s, "
        f"{machine()['cpu']} ({os.cpu_count()} CPUs), load {os.getloadavg()[0]:.2f}"
    )
    hdr = (
        f"{'variant':28s} {'iter p50/p95/p99/max':>21s} {'limits p95/p99/max':>19s} "
        f"{'unsolved':>8s} {'cpu us p50/p95/p99/max':>24s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for v, r in res.items():
        i, il, c = r["iterations"], r["iterations_limit_scenarios"], r["update_solve_cpu_us"]
        print(
            f"{v:28s} {i['p50']:4.0f}/{i['p95']:4.0f}/{i['p99']:4.0f}/{i['max']:4.0f}      "
            f"{il['p95']:4.0f}/{il['p99']:4.0f}/{il['max']:4.0f}     {r['unsolved']:8d} "
            f"{c['p50']:5.0f}/{c['p95']:5.0f}/{c['p99']:5.0f}/{c['max']:6.0f}"
        )
    if args.json:
        doc = {
            "benchmark": "osqp_sweep",
            "command": " ".join(["python", "bench/osqp_sweep.py", *(argv or sys.argv[1:])]),
            "osqp": osqp.__version__,
            "machine": machine(),
            "base_settings": BASE,
            "shipped_settings": shipped(),
            "streams": {k: int(s["Px"].shape[0]) for k, s in sorted(streams.items())},
            "repeat": args.repeat,
            "variants": res,
        }
        write_report(doc, str(args.json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
