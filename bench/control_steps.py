"""Closed-loop numbers of the MPC impedance controller: the scenarios of
tests/test_control_sim.py, measured instead of asserted.

Lock-step MuJoCo simulation (no wall clock), both arms controlled, the arm not under test
holding its home pose:

    python bench/control_steps.py [--json bench/results/control_steps.json]

prints overshoot and settling time of 10 cm steps, settling of 30° orientation steps and
the steady contact force when the target is 10 cm below the table top.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from test_control_sim import LockStep, angle_deg, control_cfg, gripper_table_force  # noqa: E402

from cafe import ARMS  # noqa: E402
from cafe.config import load_config  # noqa: E402
from cafe.robot.mujoco_backend import MujocoRobot  # noqa: E402
from cafe.robot.panda import load_arm_model  # noqa: E402


def settle_time(times: np.ndarray, err: np.ndarray, tol: float) -> float:
    """First time after which `err` stays ≤ `tol` [s]."""
    out = np.flatnonzero(err > tol)
    return 0.0 if out.size == 0 else float(times[min(out[-1] + 1, times.size - 1)])


def translation_step(sim: LockStep, side: str, step: np.ndarray) -> dict:
    """A target step of `step` [m] from home: overshoot and settling."""
    home = sim.home[side]
    target = pin.SE3(home.rotation, home.translation + step)
    sim.target[side] = target
    u = step / np.linalg.norm(step)
    prog, err, ts = [], [], []

    def rec(state, applied, statuses):
        p = sim.tcp(side).translation
        prog.append(float((p - home.translation) @ u))
        err.append(float(np.linalg.norm(p - target.translation)))
        ts.append(state.t)

    sim.run(2.0, rec)
    ts_a, err_a = np.asarray(ts), np.asarray(err)
    size = float(np.linalg.norm(step))
    return {
        "overshoot_pct": max(0.0, (max(prog) - size) / size * 100),
        "settle_5mm_s": settle_time(ts_a, err_a, 0.005),
        "error_after_1_5s_mm": float(err_a[ts_a >= 1.5].max() * 1e3),
        "fallbacks": sim.ctl[side].fallbacks,
    }


def rotation_step(sim: LockStep, side: str, axis: np.ndarray) -> dict:
    """A 30° target rotation about the world `axis`: settling, TCP displacement."""
    home = sim.home[side]
    R = pin.exp3(np.radians(30.0) * axis)
    target = pin.SE3(R @ home.rotation, home.translation)
    sim.target[side] = target
    ang, dev, ts = [], [], []

    def rec(state, applied, statuses):
        T = sim.tcp(side)
        ang.append(angle_deg(T.rotation, target.rotation))
        dev.append(float(np.linalg.norm(T.translation - target.translation)))
        ts.append(state.t)

    sim.run(2.0, rec)
    ts_a, ang_a = np.asarray(ts), np.asarray(ang)
    return {
        "settle_2deg_s": settle_time(ts_a, ang_a, 2.0),
        "angle_after_1_5s_deg": float(ang_a[ts_a >= 1.5].max()),
        "max_tcp_displacement_mm": float(max(dev) * 1e3),
        "fallbacks": sim.ctl[side].fallbacks,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="config file (default: the shipped one)")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()
    cfg = control_cfg(load_config(args.config))
    models = {s: load_arm_model(cfg.robot.arms[s].base.se3()) for s in ARMS}
    robot = MujocoRobot(cfg)
    results: dict[str, dict] = {}

    for name, side, step in (
        ("step_left_+x", "left", [0.10, 0.0, 0.0]),
        ("step_right_-y", "right", [0.0, -0.10, 0.0]),
        ("step_left_-z", "left", [0.0, 0.0, -0.10]),
    ):
        results[name] = translation_step(LockStep(robot, models, cfg), side, np.asarray(step))
    for name, side, axis in (
        ("turn_left_30deg_x", "left", [1.0, 0.0, 0.0]),
        ("turn_right_30deg_z", "right", [0.0, 0.0, 1.0]),
    ):
        results[name] = rotation_step(LockStep(robot, models, cfg), side, np.asarray(axis))

    table = cfg.robot.sim.table
    top = table.center[2] + table.size[2] / 2
    sim = LockStep(robot, models, cfg)
    home = sim.home["left"]
    p = np.array([home.translation[0], home.translation[1], top - 0.10])
    sim.target["left"] = pin.SE3(home.rotation, p)
    forces = []
    sim.run(2.5, lambda *_: forces.append(gripper_table_force(robot, "left")))
    steady = np.linalg.norm(np.asarray(forces)[-250:], axis=1)
    results["push_table_left"] = {
        "steady_force_mean_n": float(steady.mean()),
        "steady_force_max_n": float(steady.max()),
        "bound_n": cfg.control.contact_force_max,
    }
    robot.stop()

    for name, r in results.items():
        print(
            f"{name:22s} "
            + "  ".join(
                f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()
            )
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
