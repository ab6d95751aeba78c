"""Command line: `cafe serve`, `cafe calibrate` and `cafe config show`.

Errors that derive from `CafeError` print one line on stderr and exit with code 2
(configuration, calibration) or 1 (anything else) — never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np
import pinocchio as pin

from cafe import ARMS, __version__
from cafe.config import CafeConfig, load_config
from cafe.errors import CafeError, ConfigError
from cafe.robot.frames import derive

EXIT_CONFIG = 2
_CONFIG_HELP = "YAML config (default: configs/curi_sim.yaml; -: read it from standard input)"
_OPERATOR_HELP = "operator profile from `cafe calibrate` (replaces the config's operator)"


def _se3_dict(T: pin.SE3) -> dict[str, Any]:
    q = pin.Quaternion(T.rotation)
    return {
        "p": [round(float(v), 6) for v in T.translation],
        "q_wxyz": [round(float(v), 6) for v in (q.w, q.x, q.y, q.z)],
        "rpy_deg": [round(float(v), 4) for v in np.rad2deg(pin.rpy.matrixToRpy(T.rotation))],
    }


def resolved_config(cfg: CafeConfig) -> dict[str, Any]:
    """The validated config with defaults filled in, plus the derived values."""
    der = derive(cfg)
    out = cfg.model_dump(mode="json")
    out["derived"] = {
        "s": [round(float(v), 6) for v in der.s],
        "r_C": der.r_C,
        "d_C": round(der.d_C, 6),
        "arms": {
            side: {
                "T_world_ab": _se3_dict(der.arms[side].T_world_ab),
                "T_ab_w": _se3_dict(der.arms[side].T_ab_w),
                "T_world_w": _se3_dict(der.arms[side].T_world_w),
            }
            for side in ARMS
        },
    }
    return out


def _cmd_config_show(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, args.operator)
    data = resolved_config(cfg)
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        import yaml

        print(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100), end="")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from cafe.calibrate.profile import CalibrationError
    from cafe.calibrate.udp import run_calibration

    cfg = load_config(args.config, args.operator)
    try:
        return run_calibration(
            cfg,
            args.seconds,
            args.out,
            timeout=args.timeout,
            tolerance=args.tolerance,
            port=args.port,
        )
    except CalibrationError as exc:  # timeout, implausible values: one line, exit 2
        print(f"cafe calibrate: {exc}", file=sys.stderr)
        return EXIT_CONFIG


def _cmd_serve(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, args.operator)
    from cafe.service.app import serve

    if args.record and args.no_view:
        print("cafe serve: --record needs the perception process (drop --no-view)", file=sys.stderr)
        return EXIT_CONFIG
    return serve(
        cfg,
        demo=args.demo,
        viewer=args.viewer,
        duration=args.duration,
        view=not args.no_view,
        record=(args.record, args.task) if args.record else None,
    )


class _Parser(argparse.ArgumentParser):
    """argparse, with usage errors on one line (the usage is in `--help`), exit code 2."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        self.exit(EXIT_CONFIG, f"{self.prog}: {message} (see {self.prog} --help)\n")


def positive_seconds(text: str) -> float:
    """A CLI duration: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds > 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="cafe", description="CaFe-TeleVision teleoperation server for bimanual Franka arms."
    )
    parser.add_argument("--version", action="version", version=f"cafe {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    serve = sub.add_parser("serve", help="run the teleoperation service")
    serve.add_argument("--config", default=None, help=_CONFIG_HELP)
    serve.add_argument("--demo", action="store_true", help="run the built-in scripted operator")
    serve.add_argument("--viewer", action="store_true", help="open the MuJoCo passive viewer")
    serve.add_argument(  # issue #14
        "--no-view",
        action="store_true",
        help="do not start the perception process (camera stream and operator web page)",
    )
    serve.add_argument(
        "--duration", type=positive_seconds, default=None, help="stop after this many seconds [s]"
    )
    serve.add_argument("--operator", default=None, help=_OPERATOR_HELP)
    serve.add_argument(  # issue #15
        "--record",
        default=None,
        metavar="DIR",
        help="record episodes (LeRobotDataset v3.0) into DIR: page buttons, left thumbstick "
        "click; with --demo each engagement is one episode",
    )
    serve.add_argument("--task", default=None, help="task text of recorded episodes")
    serve.set_defaults(func=_cmd_serve)

    cal = sub.add_parser(
        "calibrate", help="measure the operator's arm length and shoulder distance from MVN"
    )
    cal.add_argument("--config", default=None, help=_CONFIG_HELP)
    cal.add_argument("--operator", default=None, help="profile to compare the new scale with")
    cal.add_argument(
        "--seconds", type=float, default=3.0, help="still window, in MVN time [s] (default 3)"
    )
    cal.add_argument(
        "--out", default="operator.yaml", help="profile to write (default operator.yaml)"
    )
    cal.add_argument(
        "--timeout", type=float, default=60.0, help="give up after this much MVN time [s]"
    )
    cal.add_argument(
        "--tolerance", type=float, default=0.03, help="movement that restarts the window [m]"
    )
    cal.add_argument("--port", type=int, default=None, help="UDP port (default network.pose_port)")
    cal.set_defaults(func=_cmd_calibrate)

    config = sub.add_parser("config", help="configuration tools")
    config_sub = config.add_subparsers(dest="config_command", required=True)
    show = config_sub.add_parser("show", help="print the resolved config and derived values")
    show.add_argument("--config", default=None, help=_CONFIG_HELP)
    show.add_argument("--operator", default=None, help=_OPERATOR_HELP)
    show.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    show.set_defaults(func=_cmd_config_show)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"cafe: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except CafeError as exc:
        print(f"cafe: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
