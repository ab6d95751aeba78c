"""Closed-loop comparison of MPC horizons (issue 12, seventh pass): is a shorter one as safe?

For each variant `NxDT` (`control.horizon` = N steps, the later ones `control.horizon_dt`
= DT seconds), lock-step MuJoCo, no wall clock, feed-forward on (the harder case, as in
bench/control_steps.py):

- every scenario of cafe/teleop/limit_scenarios.py except the two that force a fallback
  (`fallback_*`), in full: ticks over any limit (on the QP's own output and after the
  guard), smallest capsule distance between the arms, arm contacts, fallbacks, tracking
  (RMS after the first second of the Lissajous curves), the table's peak force;
- `unreachable_across_body` again under small changes of the solver's accuracy (`eps_rel`
  × 0.9 / 0.95 / 1.05 / 1.1, `eps_abs` × 0.95 / 1.05): that scenario presses one arm
  against the other for 1.5 s and its smallest distance is chaotic in the solver's
  iterates (docs/control.md, "OSQP settings"), so one nominal run proves little. A run
  "fails" as tests/test_control_limits.py would: any tick over a limit or a capsule
  distance under the margin − 5 mm.

    python bench/horizon.py                      # 3x0.02 (before), 2x0.03 (shipped), 2x0.04
    python bench/horizon.py --variants 2x0.03 --json bench/results/horizon.json

Cost per variant: `python bench/solver.py --horizon N --horizon-dt DT` (wall clock, so run
the variants interleaved on one machine). This script measures behaviour only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from _serve_harness import write_report  # bench/ is the script's folder
from control_steps import metrics

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cafe import ARMS  # noqa: E402
from cafe.config import load_config  # noqa: E402
from cafe.robot.mujoco_backend import MujocoRobot  # noqa: E402
from cafe.robot.panda import load_arm_model  # noqa: E402
from cafe.teleop.limit_scenarios import SCENARIOS, run_scenario  # noqa: E402
from cafe.teleop.lockstep import control_cfg  # noqa: E402

PERTURBED = "unreachable_across_body"
PERTURBATIONS = (
    ("eps_rel", 0.9),
    ("eps_rel", 0.95),
    ("eps_rel", 1.05),
    ("eps_rel", 1.1),
    ("eps_abs", 0.95),
    ("eps_abs", 1.05),
)


def parse_variant(text: str) -> tuple[int, float]:
    """'2x0.03' → (2, 0.03)."""
    try:
        n, dt = text.lower().split("x")
        return int(n), float(dt)
    except ValueError:
        raise SystemExit(f"--variants: expected NxDT such as 2x0.03, got '{text}'") from None


def fails(rec, margin: float) -> bool:
    """What tests/test_control_limits.py rejects."""
    over = any(v for k, v in rec.violations.items() if k != "arm_distance")
    return over or rec.arm_contacts > 0 or rec.min_arm_distance < margin - 0.005


def run_variant(robot, models, base, horizon: int, dt: float) -> dict:
    cfg = control_cfg(base, horizon=horizon, horizon_dt=dt)
    margin = cfg.control.collision.margin
    scenarios = {}
    for name in SCENARIOS:
        if name.startswith("fallback"):
            continue
        rec = run_scenario(robot, models, cfg, SCENARIOS[name])
        scenarios[name] = metrics(name, rec, cfg.control.contact_force_max)
        scenarios[name]["fails"] = fails(rec, margin)
    perturbed = []
    for key, factor in PERTURBATIONS:
        value = getattr(cfg.control, key) * factor
        c = cfg.model_copy(update={"control": cfg.control.model_copy(update={key: value})})
        rec = run_scenario(robot, models, c, SCENARIOS[PERTURBED])
        r = metrics(PERTURBED, rec, c.control.contact_force_max)
        perturbed.append(
            {
                "setting": f"{key} x {factor}",
                "min_arm_distance_mm": r["min_arm_distance_mm"],
                "ticks_over_limits": r["ticks_over_limits"],
                "fails": fails(rec, margin),
            }
        )
    return {"horizon": horizon, "horizon_dt": dt, "scenarios": scenarios, "perturbed": perturbed}


def summary_row(label: str, r: dict) -> str:
    sc = r["scenarios"]
    par, mir = sc["lissajous_parallel"], sc["lissajous_mirrored"]
    d_pert = [p["min_arm_distance_mm"] for p in r["perturbed"]] + [
        sc[PERTURBED]["min_arm_distance_mm"]
    ]
    return (
        f"{label:8s} {sum(s['ticks_over_limits'] for s in sc.values()):5d} "
        f"{sum(s['fails'] for s in sc.values()):5d} "
        f"{min(s['min_arm_distance_mm'] for s in sc.values()):7.2f} "
        f"{min(d_pert):6.2f}-{max(d_pert):5.2f} {sum(p['fails'] for p in r['perturbed']):4d} "
        f"{par['pos_rms_mm']:6.2f} {par['ang_rms_deg']:5.2f} "
        f"{mir['pos_rms_mm']:6.2f} {mir['ang_rms_deg']:5.2f} "
        f"{sc['table_push']['contact_peak_n']:5.1f} "
        f"{sum(s['fallback_ticks'] for s in sc.values()):4d}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default="3x0.02,2x0.03,2x0.04", help="NxDT, comma-separated")
    ap.add_argument("--config", default=None, help="config file (default: the shipped one)")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    base = control_cfg(load_config(args.config), feedforward=True)
    models = {s: load_arm_model(base.robot.arms[s].base.se3()) for s in ARMS}
    robot = MujocoRobot(base)
    results = {}
    for text in args.variants.split(","):
        n, dt = parse_variant(text.strip())
        results[f"{n}x{dt:g}"] = run_variant(robot, models, base, n, dt)
    robot.stop()
    print(
        "variant   over fails  d_min  d_min perturbed fails  paral. rms  mirror. rms  F pk   fb\n"
        "         ticks scen.   [mm]     [mm]        (of 6) [mm]  [deg] [mm]  [deg]  [N]"
    )
    for label, r in results.items():
        print(summary_row(label, r))
    print(
        f"over: ticks over any limit, all scenarios; d_min perturbed: {PERTURBED} nominal and "
        f"under {len(PERTURBATIONS)} accuracy changes (fails: as the limits test would); "
        "rms: position / orientation after the first second."
    )
    report = {"benchmark": "horizon", "command": " ".join(sys.argv), "variants": results}
    write_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
