"""The ``stewart`` command: kinematics, configuration and (later) planning, emulator and service.

Every failure of the user's input exits 2 with one line on stderr naming what is wrong.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import numpy as np

from stewart_core import PlatformGeometry, check_limits, forward_kinematics, inverse_kinematics
from stewart_core.errors import StewartError

from .config import ConsoleConfig


class UsageError(Exception):
    """Bad input from the command line: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _load_config(path: str | None) -> ConsoleConfig:
    return ConsoleConfig() if path is None else ConsoleConfig.from_toml(path)


def _geometry(args: argparse.Namespace) -> PlatformGeometry:
    return _load_config(getattr(args, "geometry", None)).geometry


def pose_to_dict(pose: Sequence[float]) -> dict[str, float]:
    x, y, z, a, b, g = (float(v) for v in pose)
    return {
        "x": x,
        "y": y,
        "z": z,
        "roll_deg": math.degrees(a),
        "pitch_deg": math.degrees(b),
        "yaw_deg": math.degrees(g),
    }


def _pose_from_degrees(values: Sequence[float]) -> np.ndarray:
    x, y, z, roll, pitch, yaw = values
    return np.array([x, y, z, math.radians(roll), math.radians(pitch), math.radians(yaw)])


def cmd_ik(args: argparse.Namespace) -> int:
    geometry = _geometry(args)
    pose = _pose_from_degrees(args.pose)
    lengths = inverse_kinematics(geometry, pose)
    report = check_limits(geometry, pose)
    violations = report.violations()
    out = {
        "lengths": [float(v) for v in lengths],
        "within_limits": bool(report.within_limits[0]),
        "violations": [{**v.to_dict(), "message": v.describe(geometry.unit)} for v in violations],
    }
    print(json.dumps(out))
    return 0


def cmd_fk(args: argparse.Namespace) -> int:
    geometry = _geometry(args)
    if any(v <= 0 for v in args.lengths):
        raise UsageError("leg lengths must be positive")
    initial = None if args.initial is None else _pose_from_degrees(args.initial)
    result = forward_kinematics(geometry, np.array(args.lengths), initial=initial)
    converged = bool(result.converged[0])
    out = {
        "pose": pose_to_dict(result.poses[0]) if converged else None,
        "converged": converged,
        "iterations": int(result.iterations[0]),
        "residual": float(result.residual[0]) if math.isfinite(result.residual[0]) else None,
    }
    print(json.dumps(out))
    return 0 if converged else 1


def cmd_config(args: argparse.Namespace) -> int:
    if args.print_default:
        print(ConsoleConfig().to_toml(), end="")
        return 0
    if args.check:
        config = ConsoleConfig.from_toml(args.check)
        print(json.dumps(config.to_dict()))
        return 0
    raise UsageError("config: give --print-default or --check FILE.toml")


Command = Callable[[argparse.Namespace], int]
_EXTRA_COMMANDS: list[Callable[[Any], None]] = []


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="stewart", description="Stewart-platform operator console")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    ik = sub.add_parser("ik", help="leg lengths of a payload pose (eq 16)")
    ik.add_argument("pose", nargs=6, type=_finite_float, metavar="X Y Z ROLL_DEG PITCH_DEG YAW_DEG")
    ik.add_argument("--geometry", metavar="FILE.toml")
    ik.set_defaults(func=cmd_ik)

    fk = sub.add_parser("fk", help="payload pose of six leg lengths (Algorithm 1)")
    fk.add_argument("lengths", nargs=6, type=_finite_float, metavar="L")
    fk.add_argument("--initial", nargs=6, type=_finite_float, metavar="V")
    fk.add_argument("--geometry", metavar="FILE.toml")
    fk.set_defaults(func=cmd_fk)

    config = sub.add_parser("config", help="print or check the console's TOML configuration")
    config.add_argument("--print-default", action="store_true")
    config.add_argument("--check", metavar="FILE.toml")
    config.set_defaults(func=cmd_config)

    from .serve import register_serve_command

    register_serve_command(sub)
    from .emulator import register_emulator_command

    register_emulator_command(sub)
    from .planning_cli import register_planning_commands

    register_planning_commands(sub)
    for register in _EXTRA_COMMANDS:
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        status: int = args.func(args)
        return status
    except (UsageError, StewartError, ValueError, OSError) as exc:
        print(f"stewart: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
