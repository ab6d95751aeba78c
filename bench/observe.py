"""Per-arm cost of the controller's observation path: `ModelTerms.update`,
`ArmCapsules.update` and `DistanceRows.update` (the other arm's capsules + the torso as
obstacles), at a static and a moving state of the home pose.

    python bench/observe.py [--n 20000] [--json]

Prints p50/p99 [µs] per piece and for the three together, with the CPU and load.
Numbers depend on the machine and its load: this is not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from _serve_harness import machine  # bench/ is the script's folder

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cafe.config import load_config  # noqa: E402
from cafe.control.collision import ArmCapsules, DistanceRows, Obstacles  # noqa: E402
from cafe.control.terms import ModelTerms  # noqa: E402
from cafe.robot.panda import load_arm_model  # noqa: E402


def _pcts(ns: list[int]) -> dict[str, float]:
    a = np.asarray(ns, dtype=float) / 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="timed ticks per case")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    cfg = load_config()
    arms = {}
    for s in ("left", "right"):
        model = load_arm_model(cfg.robot.arms[s].base.se3())
        terms = ModelTerms(model)
        caps = ArmCapsules(model, cfg)
        arms[s] = (terms, caps, DistanceRows(cfg, caps), np.asarray(cfg.robot.arms[s].home_q))
    static = Obstacles.static(cfg)
    obstacles = Obstacles.join(arms["right"][1], static)
    terms_r, caps_r, _, q_r = arms["right"]
    terms_r.update(q_r, np.zeros(7))
    caps_r.update(terms_r.data, np.zeros(7))
    n = caps_r.n
    obstacles.a[:n], obstacles.b[:n] = caps_r.ends[:n], caps_r.ends[n:]
    terms, caps, dist, q0 = arms["left"]
    rng = np.random.default_rng(0)
    out = {"machine": machine(), "load": os.getloadavg()[0], "cases": {}}
    pc = time.perf_counter_ns
    for case, speed in (("static", 0.0), ("moving", 0.5)):
        qs = q0 + 0.05 * rng.standard_normal((64, 7))
        qds = speed * rng.standard_normal((64, 7))
        t_terms, t_caps, t_dist, t_all = [], [], [], []
        for it in range(args.n + 2000):
            q = q0 if speed == 0.0 else qs[it % 64]
            qd = qds[it % 64]
            t0 = pc()
            terms.update(q, qd)
            t1 = pc()
            caps.update(terms.data, qd)
            t2 = pc()
            dist.update(obstacles)
            t3 = pc()
            if it >= 2000:
                t_terms.append(t1 - t0)
                t_caps.append(t2 - t1)
                t_dist.append(t3 - t2)
                t_all.append(t3 - t0)
        out["cases"][case] = {
            "terms": _pcts(t_terms),
            "capsules": _pcts(t_caps),
            "distances": _pcts(t_dist),
            "total": _pcts(t_all),
        }
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"{out['machine']}, load {out['load']:.2f}, {args.n} ticks per case [µs]")
    print(f"{'case':8s} {'piece':10s} {'p50':>7s} {'p99':>7s}")
    for case, pieces in out["cases"].items():
        for piece, p in pieces.items():
            print(f"{case:8s} {piece:10s} {p['p50']:7.1f} {p['p99']:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
