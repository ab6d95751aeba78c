"""Other QP solvers on the controller's own QPs (issue #12): is OSQP the floor?

Replays the closed-loop QP sequences that `bench/osqp_sweep.py` records (per arm and tick:
`Px`, `Ax`, `q`, `l`, `u` of the fixed sparsity pattern; the same `--record-file`) through

- `osqp`: the shipped settings, driven as `QPSolver` drives it (C API, warm start, values
  pushed every tick, scaled with the set-up's held equilibration: refactorisation +
  iterations; the eighth pass's numbers were taken while OSQP still rescaled every tick);
- `daqp`: a dual active-set solver (exact within 1e-6), warm-started with the previous
  tick's active set (`sense` = 1 where its multiplier was non-zero), on the dense data;
- `proxqp`: proxsuite's dense proximal solver (eps_abs 1e-6), warm-started with the
  previous solution;

and reports each one's thread CPU time per solve (`time.thread_time_ns`; the dense matrices
are filled outside the timed call, as a build writing dense values would), its iterations,
how far OSQP's first-step acceleration q̈_0 is from the exact one (daqp's) [rad/s²], and
the largest row violation of each solution (the rows mix units: Nm, rad/s, m/s).

    pip install daqp proxsuite          # not dependencies of cafe: this bench only
    python bench/qp_solvers.py --json bench/results/qp_solvers.json

Open loop: the same QPs for every solver, so the comparison is fair, but it says nothing
about how a solver's answers would steer the closed loop (`bench/horizon.py` does).
Timings depend on the machine and its load: this is not a test.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import osqp_sweep  # bench/ is the script's folder
import scipy.sparse as sp
from _host import cpu_times, describe, host_share
from _serve_harness import machine, percentiles, write_report

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cafe.control import osqp_capi  # noqa: E402

BIG = 1e20
"""|bound| beyond which a row side is open (OSQP's infinity is 1e30)."""
OSQP_SETTINGS = osqp_sweep.BASE | osqp_sweep.shipped()
"""What `QPSolver` ships, time limit raised (the sweep's 'shipped' variant)."""


def replay(st: dict, solvers: list[str]) -> dict:
    """One recorded stream through every solver; per-solver arrays of CPU [µs] etc."""
    import daqp
    from proxsuite import proxqp

    n, m = st["n"], st["m"]
    Px0, Ax0, q0, l0, u0 = st["setup"]
    Pi, Pp, Ai, Ap = st["P_indices"], st["P_indptr"], st["A_indices"], st["A_indptr"]
    Px, Ax, q, l, u = Px0.copy(), Ax0.copy(), q0.copy(), l0.copy(), u0.copy()
    ws = osqp_capi.CApiWorkspace(
        sp.csc_matrix((Px.copy(), Pi, Pp), shape=(n, n)), q,
        sp.csc_matrix((Ax.copy(), Ai, Ap), shape=(m, n)), l, u, Px, Ax, OSQP_SETTINGS,
        hold_scaling=True,  # as the controller holds it (control.osqp_hold_scaling)
    )  # fmt: skip
    P_col = np.repeat(np.arange(n), np.diff(Pp))
    A_col = np.repeat(np.arange(n), np.diff(Ap))
    H, Ad = np.zeros((n, n)), np.zeros((m, n))
    sense = np.zeros(m, dtype=np.int32)
    prox = None
    T = st["Px"].shape[0]
    out = {
        s: {"cpu_us": np.empty(T), "iterations": np.empty(T), "violation": np.empty(T)}
        for s in solvers
    }
    dq = np.empty(T)
    for k in range(T):
        Px[:], Ax[:] = st["Px"][k], st["Ax"][k]
        q[:], l[:], u[:] = st["q"][k], st["l"][k], st["u"][k]
        H[:] = 0.0
        H[Pi, P_col] = Px
        H[P_col, Pi] = Px
        Ad[:] = 0.0
        Ad[Ai, A_col] = Ax
        lo, hi = np.maximum(l, -BIG), np.minimum(u, BIG)
        xs = {}
        for s in solvers:
            if s == "osqp":
                t0 = time.thread_time_ns()
                ws.update_vec()
                ws.update_mat()
                ws.solve()
                t1 = time.thread_time_ns()
                it = ws.iterations
                if ws.status not in (1, 2):  # solved / time limit: else restart, as QPSolver
                    ws.warm_start(np.zeros(n), np.zeros(m))
                x = ws.x.copy()
            elif s == "daqp":
                t0 = time.thread_time_ns()
                x, _, flag, info = daqp.solve(H, q, Ad, hi, lo, sense.copy())
                t1 = time.thread_time_ns()
                it = info["iterations"]
                active = np.abs(np.asarray(info["lam"])) > 0
                sense[:] = np.where(active, 1, 0) if flag >= 1 else 0
                x = np.asarray(x)
            else:
                t0 = time.thread_time_ns()
                if prox is None:
                    prox = proxqp.dense.QP(n, 0, m)
                    prox.settings.eps_abs = 1e-6
                    prox.settings.eps_rel = 0.0
                    prox.settings.initial_guess = (
                        proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
                    )
                    prox.init(H, q, None, None, Ad, lo, hi)
                else:
                    prox.update(H=H, g=q, C=Ad, l=lo, u=hi)
                prox.solve()
                t1 = time.thread_time_ns()
                it = prox.results.info.iter
                x = prox.results.x.copy()
            r = Ad @ x
            o = out[s]
            o["cpu_us"][k] = (t1 - t0) / 1e3
            o["iterations"][k] = it
            o["violation"][k] = max(0.0, float((r - hi).max()), float((lo - r).max()))
            xs[s] = x
        if "osqp" in xs and "daqp" in xs:
            dq[k] = float(np.abs(xs["osqp"][:7] - xs["daqp"][:7]).max())
    if "osqp" in solvers and "daqp" in solvers:
        out["osqp"]["qdd0_error_vs_exact"] = dq
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--record-file", type=Path, default=Path("/tmp/cafe_osqp_sweep_qps.npz"))
    ap.add_argument("--rerecord", action="store_true", help="record again")
    ap.add_argument("--lissajous-ticks", type=int, default=6000)
    ap.add_argument(
        "--scenarios",
        default="unreachable_across_body,lissajous_mirrored",
        help="comma-separated limit scenarios to record (besides the Lissajous run)",
    )
    ap.add_argument("--solvers", default="osqp,daqp,proxqp")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    solvers = args.solvers.split(",")
    try:
        import daqp  # noqa: F401
        from proxsuite import proxqp  # noqa: F401
    except ImportError as exc:
        print(f"bench/qp_solvers.py needs daqp and proxsuite (pip install daqp proxsuite): {exc}")
        return 2
    if args.rerecord or not args.record_file.exists():
        t0 = time.perf_counter()
        streams = osqp_sweep.record(args.lissajous_ticks, args.scenarios.split(","))
        osqp_sweep.save(args.record_file, streams)
        print(f"recorded {len(streams)} streams in {time.perf_counter() - t0:.0f} s")
    streams = osqp_sweep.load(args.record_file)
    host0 = cpu_times()
    res = {key: replay(st, solvers) for key, st in sorted(streams.items())}
    host = host_share(host0, cpu_times())
    print(f"{machine()['cpu']} ({os.cpu_count()} CPUs); {describe(host)}")
    hdr = (
        f"{'stream':32s} {'solver':7s} {'CPU us p50/p99/max':>22s} {'iter p50/p99':>13s} "
        f"{'viol max':>9s}"
    )
    print(hdr)
    print("-" * len(hdr))
    doc = {"streams": {}}
    for key, r in res.items():
        doc["streams"][key] = {}
        for s, o in r.items():
            c, it = percentiles(o["cpu_us"]), percentiles(o["iterations"])
            print(
                f"{key:32s} {s:7s} {c['p50']:6.1f}/{c['p99']:6.1f}/{c['max']:7.1f} "
                f"{it['p50']:5.0f}/{it['p99']:5.0f} {o['violation'].max():9.3f}"
            )
            doc["streams"][key][s] = {
                "cpu_us": c,
                "iterations": it,
                "violation_max": float(o["violation"].max()),
            }
            if "qdd0_error_vs_exact" in o:
                e = percentiles(o["qdd0_error_vs_exact"])
                doc["streams"][key][s]["qdd0_error_vs_exact_rad_s2"] = e
                print(
                    f"{'':32s} {'':7s} |q̈_0 − exact| p50/p99/max "
                    f"{e['p50']:.2f}/{e['p99']:.2f}/{e['max']:.2f} rad/s²"
                )
    if args.json:
        doc |= {
            "benchmark": "qp_solvers",
            "command": " ".join(["python", "bench/qp_solvers.py", *(argv or sys.argv[1:])]),
            "machine": machine(),
            "host": host,
            "osqp_settings": OSQP_SETTINGS,
        }
        write_report(doc, str(args.json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
