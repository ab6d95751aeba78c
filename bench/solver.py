"""Controller benchmark: OSQP build+solve time per arm along a teleoperation trajectory.

Both arms of the MuJoCo simulation are driven in lock-step (no wall-clock pacing) by one
`BimanualController` (each arm's QP with the other arm's capsules as obstacles) while
each end-effector target follows a smooth Lissajous curve around the home TCP (±8/10/6
cm, 0.25-0.4 Hz, with a ±15° orientation wobble), i.e. faster than a typical operator.
After a warm-up, every tick records with `time.perf_counter_ns`:

- `solve`: OSQP update (new values, KKT refactorisation) + solve
  (`ArmController.last_solve_s`) per arm;
- `build`: pinocchio terms + impedance model + QP build (`ArmController.last_build_s`);
- `compute`: the whole `ArmController.compute()` (build, solve, torque, clipping), per arm
  (the shared `observe()` of both arms split evenly);
- `both arms`: the whole `BimanualController.compute()` (both arms, one tick) — the
  figure issue #12's target is about; `both arms CPU` is the same call's thread CPU time
  (`time.thread_time_ns`), which excludes time the thread was descheduled on a busy
  machine (compare it across runs when the wall-clock p50s are noisy); `both arms OSQP`
  the two arms' `solve` of the same tick added (what OSQP alone leaves of a budget);
- OSQP iterations and the status counts (fallbacks).

It also checks whether OSQP releases the GIL: a thread runs long solves while the main
thread counts its own loop iterations and records its longest stall.

    python bench/solver.py --ticks 6000 --json bench/results/solver.json
    python bench/solver.py --rate-hz 1000        # the 1 kHz mode (control.rate_hz: 1000)

Numbers depend on the machine and its load: this is not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
from _host import cpu_times, describe, host_share  # bench/ is the script's folder
from _serve_harness import machine, percentiles

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cafe import ARMS  # noqa: E402
from cafe.config import load_config  # noqa: E402
from cafe.control.bimanual import BimanualController  # noqa: E402
from cafe.robot.hal import RobotCommand  # noqa: E402
from cafe.robot.mujoco_backend import MujocoRobot  # noqa: E402
from cafe.robot.panda import load_arm_model  # noqa: E402


def lissajous_target(T_world_home: pin.SE3, t: float, mirror: float) -> pin.SE3:
    """Target at time `t` [s]: the home TCP pose plus a Lissajous offset (y mirrored for
    the right arm so the two arms move symmetrically)."""
    amp = np.array([0.08, 0.10, 0.06])
    w = 2 * np.pi * np.array([0.25, 0.4, 0.33])
    off = amp * np.sin(w * t + np.array([0.0, 0.5, 1.0]))
    off[1] *= mirror
    rv = np.deg2rad(15.0) * np.sin(2 * np.pi * np.array([0.2, 0.3, 0.15]) * t)
    rv[[0, 2]] *= mirror
    return pin.SE3(pin.exp3(rv) @ T_world_home.rotation, T_world_home.translation + off)


def run(cfg, ticks: int, warmup: int) -> dict:
    dt = 1.0 / cfg.control.rate_hz
    robot = MujocoRobot(cfg)
    robot.start()
    bi = BimanualController({s: load_arm_model(cfg.robot.arms[s].base.se3()) for s in ARMS}, cfg)
    ctl = bi.arms
    state = robot.read_state()
    home = {}
    for s, c in ctl.items():
        c.reset(state.arms[s].q)
        c.terms.update(state.arms[s].q, np.zeros(7))
        home[s] = pin.SE3(c.terms.R_world_ee.copy(), c.terms.p_world_ee.copy())
    cmd = RobotCommand()
    n = ticks
    solve_ns = {s: np.zeros(n) for s in ARMS}
    build_ns = {s: np.zeros(n) for s in ARMS}
    compute_ns = {s: np.zeros(n) for s in ARMS}
    iters = {s: np.zeros(n, dtype=int) for s in ARMS}
    track_err = {s: np.zeros(n) for s in ARMS}
    both_ns = np.zeros(n)
    both_cpu_ns = np.zeros(n)
    mirror = {"left": 1.0, "right": -1.0}
    targets = {}
    taus = {s: cmd.arms[s].tau for s in ARMS}
    for k in range(warmup + n):
        t = k * dt
        state = robot.read_state()
        for s in ARMS:
            targets[s] = lissajous_target(home[s], t, mirror[s])
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        bi.compute(state.arms, targets, taus)
        t1 = time.perf_counter_ns()
        c1 = time.thread_time_ns()
        i = k - warmup
        if i >= 0:
            both_ns[i] = t1 - t0
            both_cpu_ns[i] = c1 - c0
            for s, c in ctl.items():
                # Per arm: its own compute(); the shared observe() of both arms is split
                # evenly (it runs before either arm's compute()).
                compute_ns[s][i] = c.last_compute_s * 1e9 + (
                    (t1 - t0) - sum(x.last_compute_s for x in ctl.values()) * 1e9
                ) / len(ctl)
                solve_ns[s][i] = c.last_solve_s * 1e9
                build_ns[s][i] = c.last_build_s * 1e9
                iters[s][i] = c.last_iterations
                track_err[s][i] = float(np.linalg.norm(c.impedance.e[:3]))
        robot.write_command(cmd)
        robot.advance(dt)
    out = {
        "both_arms": {
            "compute_us": percentiles(both_ns / 1e3),
            "compute_cpu_us": percentiles(both_cpu_ns / 1e3),
            # OSQP's share of the same ticks (both arms' update + solve, per tick): the
            # floor the rest of the controller sits on.
            "solve_us": percentiles(sum(solve_ns.values()) / 1e3),
            "qp_solver": bi.solver_line(),
        }
    }
    for s, c in ctl.items():
        out[s] = {
            "solve_us": percentiles(solve_ns[s] / 1e3),
            "build_us": percentiles(build_ns[s] / 1e3),
            "compute_us": percentiles(compute_ns[s] / 1e3),
            "iterations": percentiles(iters[s]),
            "tracking_error_mm": percentiles(track_err[s] * 1e3),
            "status_counts": {st.value: n_ for st, n_ in c.counts.items()},
            "fallbacks": c.fallbacks,
            "held_back_ticks": c.held_back_ticks,
            "qp_size": {"n": c.qp.n, "m": c.qp.m, "nnz_P": len(c.qp.Px), "nnz_A": len(c.qp.Ax)},
        }
    return out


def gil_check(duration_s: float = 0.05) -> dict:
    """Does `OSQP.solve()` release the GIL? And `OSQP.update(Px=..., Ax=...)`?

    A thread runs one long solve (a random sparse QP, fixed iteration count), or a series
    of matrix updates (each refactorises the KKT system); meanwhile the main thread spins
    and records its longest stall. A stall close to the whole call = the GIL was held."""
    import osqp
    import scipy.sparse as sp

    n, m = 400, 600
    Pd = sp.random(n, n, density=0.05, random_state=1)
    P = sp.triu(Pd @ Pd.T + sp.eye(n)).tocsc()
    A = sp.random(m, n, density=0.05, random_state=2).tocsc()
    rng = np.random.default_rng(0)
    solver = osqp.OSQP()
    solver.setup(
        P=P,
        q=rng.standard_normal(n),
        A=A,
        l=-np.ones(m),
        u=np.ones(m),
        verbose=False,
        warm_starting=False,
        max_iter=400,
        eps_abs=1e-12,
        eps_rel=1e-12,
        adaptive_rho=0,
        check_termination=0,
    )

    def probe(job) -> dict:
        done = threading.Event()
        span = [0.0, 0.0]

        def worker():
            span[0] = time.perf_counter()
            job()
            span[1] = time.perf_counter()
            done.set()

        th = threading.Thread(target=worker)
        th.start()
        last = time.perf_counter()
        stall = 0.0
        spins = 0
        while not done.is_set():
            now = time.perf_counter()
            stall = max(stall, now - last)
            last = now
            spins += 1
        th.join()
        return {
            "call_ms": (span[1] - span[0]) * 1e3,
            "longest_stall_ms": stall * 1e3,
            "main_thread_spins": spins,
        }

    Px, Ax = P.data.copy(), A.data.copy()

    def verdicts(solve: dict, update: dict) -> tuple[dict, dict]:
        update["calls"] = 5
        return (
            solve | {"releases_gil": solve["longest_stall_ms"] < 0.25 * solve["call_ms"]},
            update | {"releases_gil": update["longest_stall_ms"] < 0.25 * update["call_ms"] / 5},
        )

    def updates():
        for _ in range(5):
            solver.update(Px=Px, Ax=Ax)

    out = {}
    out["solve (Python wrapper)"], out["update_matrices (Python wrapper)"] = verdicts(
        probe(lambda: solver.solve(raise_error=False)), probe(updates)
    )
    # What the controller uses where it can (cafe/control/osqp_capi.py): ctypes calls
    # release the GIL for the whole call.
    from cafe.control import osqp_capi

    if osqp_capi.available() is None:
        q, lo, hi = rng.standard_normal(n), -np.ones(m), np.ones(m)
        settings = dict(
            warm_starting=0, max_iter=400, eps_abs=1e-12, eps_rel=1e-12, adaptive_rho=0,
            check_termination=0,
        )  # fmt: skip
        ws = osqp_capi.CApiWorkspace(P, q, A, lo, hi, Px, Ax, settings)

        def c_updates():
            for _ in range(5):
                ws.update_mat()

        out["solve (C API)"], out["update_matrices (C API)"] = verdicts(
            probe(ws.solve), probe(c_updates)
        )
        ws.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=None, help="YAML config (default: configs/curi_sim.yaml)")
    ap.add_argument("--ticks", type=int, default=6000, help="measured ticks (solves per arm)")
    ap.add_argument("--warmup", type=int, default=500, help="ticks before measuring")
    ap.add_argument("--horizon", type=int, default=None, help="override control.horizon")
    ap.add_argument("--horizon-dt", type=float, default=None, help="override control.horizon_dt")
    ap.add_argument("--time-limit", type=float, default=None, help="override control.time_limit")
    ap.add_argument("--rate-hz", type=float, default=None, help="override control.rate_hz")
    ap.add_argument(
        "--rescale",
        action="store_true",
        help="control.osqp_hold_scaling: false (OSQP redoes its equilibration every tick)",
    )
    ap.add_argument("--no-gil", action="store_true", help="skip the GIL check")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)

    cfg = load_config(args.config) if args.config else load_config()
    over = {
        k: v
        for k, v in (
            ("horizon", args.horizon),
            ("horizon_dt", args.horizon_dt),
            ("time_limit", args.time_limit),
            ("rate_hz", args.rate_hz),
            ("osqp_hold_scaling", False if args.rescale else None),
        )
        if v is not None
    }
    if over:
        cfg = cfg.model_copy(update={"control": cfg.control.model_copy(update=over)})

    t0 = time.perf_counter()
    host0 = cpu_times()
    res = run(cfg, args.ticks, args.warmup)
    host = host_share(host0, cpu_times())
    wall = time.perf_counter() - t0
    both = res.pop("both_arms")
    gil = None if args.no_gil else gil_check()

    cc = cfg.control
    print(
        f"cafe controller benchmark: {args.ticks} ticks after {args.warmup} warm-up, "
        f"{cc.rate_hz:.0f} Hz, horizon {cc.horizon} x {cc.horizon_dt * 1e3:.0f} ms, time limit "
        f"{cc.time_limit * 1e3:.2f} ms, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}\n"
        f"{both['qp_solver']}"
    )
    hdr = f"{'arm':6s} {'what':22s} {'p50':>8s} {'p95':>8s} {'p99':>8s} {'max':>9s}"
    print(hdr)
    print("-" * len(hdr))
    for s, r in res.items():
        for key, label in (
            ("solve_us", "OSQP update+solve [us]"),
            ("build_us", "terms+QP build [us]"),
            ("compute_us", "compute [us]"),
            ("iterations", "OSQP iterations"),
            ("tracking_error_mm", "tracking error [mm]"),
        ):
            st = r[key]
            print(
                f"{s:6s} {label:22s} {st['p50']:8.1f} {st['p95']:8.1f} {st['p99']:8.1f} "
                f"{st['max']:9.1f}"
            )
        counts = ", ".join(f"{k} {v}" for k, v in r["status_counts"].items())
        print(f"{s:6s} status: {counts}")
    for key, label in (
        ("compute_us", "both arms [us]"),
        ("compute_cpu_us", "both arms CPU [us]"),
        ("solve_us", "both arms OSQP [us]"),
    ):
        st = both[key]
        print(
            f"{'both':6s} {label:22s} {st['p50']:8.1f} {st['p95']:8.1f} "
            f"{st['p99']:8.1f} {st['max']:9.1f}"
        )
    q = res["left"]["qp_size"]
    print(f"QP: n={q['n']} m={q['m']} nnz(P)={q['nnz_P']} nnz(A)={q['nnz_A']}; wall {wall:.1f} s")
    print(describe(host))
    if gil:
        for k, g in gil.items():
            print(
                f"GIL during OSQP {k}: {'released' if g['releases_gil'] else 'HELD'} "
                f"(call {g['call_ms']:.1f} ms, main-thread longest stall "
                f"{g['longest_stall_ms']:.2f} ms)"
            )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {
            "benchmark": "solver",
            "command": " ".join(["python", "bench/solver.py", *(argv or sys.argv[1:])]),
            "machine": {
                "cpus": os.cpu_count(),
                "load_avg_1min": os.getloadavg()[0],
                "python": platform.python_version(),
                "platform": platform.platform(),
            },
            "cpu": machine()["cpu"],
            "host": host,
            "config": {
                "rate_hz": cc.rate_hz,
                "horizon": cc.horizon,
                "horizon_dt": cc.horizon_dt,
                "time_limit": cc.time_limit,
                "eps_abs": cc.eps_abs,
                "eps_rel": cc.eps_rel,
                "max_iter": cc.max_iter,
                "osqp_hold_scaling": cc.osqp_hold_scaling,
            },
            "ticks": args.ticks,
            "warmup": args.warmup,
            "both_arms": both,
            "arms": res,
            "gil": gil,
            "wall_s": wall,
        }
        args.json.write_text(json.dumps(doc, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
