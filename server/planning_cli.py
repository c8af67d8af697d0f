"""``stewart simulate`` and ``stewart plan``: the planners from the command line (SPEC §7–9).

- ``stewart simulate --case triangle|circle|spiral|all [--planner NAME] [--baud N] [--json]``:
  each study case planned, validated and simulated, our errors next to the report's.
- ``stewart plan PATH.json [--planner NAME] [--param k=v …] [--json] [--commands]``: any path
  spec planned and validated; a refused plan exits 2 with the validation message.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from stewart_core.cases import CASES, Evaluation, evaluate, study_case
from stewart_core.errors import ConfigError
from stewart_core.line import BAUD_RATES, DEFAULT_RESERVE, LineModel
from stewart_core.paths import path_from_dict
from stewart_core.planners import PLANNERS

from .config import ConsoleConfig


def _config(path: str | None) -> ConsoleConfig:
    return ConsoleConfig() if path is None else ConsoleConfig.from_toml(path)


def _line(args: argparse.Namespace, config: ConsoleConfig) -> LineModel:
    return LineModel(args.baud or config.serial.baud, args.reserve)


def parse_param(text: str) -> tuple[str, Any]:
    """``k=v`` with v read as JSON where it can be (numbers, true/false, null), else a string."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise ConfigError(f"--param {text!r}: expected NAME=VALUE")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip(), value


def _planner(args: argparse.Namespace, default: dict[str, Any]) -> dict[str, Any]:
    planner = dict(default)
    if args.planner is not None and args.planner != planner.get("name"):
        planner = {"name": args.planner}
    for item in args.param or ():
        key, value = parse_param(item)
        planner[key] = value
    return planner


def _number(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else value


def case_row(name: str, evaluation: Evaluation, line: LineModel) -> dict[str, Any]:
    """One row of ``stewart simulate --json`` (lengths in the geometry's unit)."""
    case = study_case(name)
    plan, errors = evaluation.plan, evaluation.errors
    return {
        "case": name,
        "planner": plan.planner,
        "duration_s": plan.duration,
        "segments": plan.summary.segments,
        "path_error_avg": errors.path_error_avg,
        "path_error_max": errors.path_error_max,
        "timing_error_max": errors.timing_error_max,
        "report_path_error_avg": case.report_error_avg,
        "report_path_error_max": case.report_error_max,
        "command_bytes": plan.summary.total_bytes,
        "link_utilization": plan.summary.peak_line_utilization,
        "plane_error_avg": _number(errors.plane_error_avg),
        "plane_error_max": _number(errors.plane_error_max),
        "baud": line.baud,
        "reserve": line.reserve,
        "accepted": evaluation.accepted,
        "refusal": None if evaluation.refusal is None else str(evaluation.refusal),
    }


def cmd_simulate(args: argparse.Namespace) -> int:
    config = _config(args.config)
    line = _line(args, config)
    names = list(CASES) if args.case == "all" else [args.case]
    rows = []
    for name in names:
        planner = _planner(args, dict(study_case(name).planner))
        evaluation = evaluate(
            study_case(name).path,
            config.geometry,
            config.indexer,
            planner,
            line=line,
            plane_errors=True,
        )
        rows.append(case_row(name, evaluation, line))
    if args.json:
        print(json.dumps({"cases": rows}))
        return 0
    unit = config.geometry.unit
    print(
        f"study cases at {line.baud} baud ({line.reserve:.0%} of the line kept for polls); "
        f"errors ({unit}): path = 3-D distance to the path (SPEC §9), x–y = in the plane of "
        "the report's figures"
    )
    header = (
        f"{'case':9} {'planner':13} {'time s':>7} {'segs':>5} {'path avg':>9} {'path max':>9} "
        f"{'x-y avg':>9} {'x-y max':>9} {'report avg':>10} {'report max':>10} "
        f"{'timing max':>10} {'bytes':>6} {'line':>5}"
    )
    print(header)
    for row in rows:
        print(
            f"{row['case']:9} {row['planner']:13} {row['duration_s']:7.2f} {row['segments']:5d} "
            f"{row['path_error_avg']:9.3g} {row['path_error_max']:9.3g} "
            f"{row['plane_error_avg']:9.3g} {row['plane_error_max']:9.3g} "
            f"{row['report_path_error_avg']:10.3g} {row['report_path_error_max']:10.3g} "
            f"{row['timing_error_max']:10.3g} {row['command_bytes']:6d} "
            f"{row['link_utilization']:5.0%}"
        )
        if row["refusal"]:
            print(f"  refused: {row['refusal']}")
    return 0


def load_request(path: str) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """A path spec file: the path itself, or ``{"path": {...}, "planner": {...}}``."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object")
    if "path" in data:
        unknown = sorted(set(data) - {"path", "planner"})
        if unknown:
            raise ConfigError(f"{path}: unknown field(s): {', '.join(unknown)}")
        planner = data.get("planner")
        if planner is not None and not isinstance(planner, dict):
            raise ConfigError(f"{path}: planner must be an object")
        return data["path"], planner
    return data, None


def cmd_plan(args: argparse.Namespace) -> int:
    config = _config(args.config)
    line = _line(args, config)
    spec, planner_spec = load_request(args.path)
    path = path_from_dict(spec)
    planner = _planner(args, planner_spec or {"name": "adaptive"})
    evaluation = evaluate(path, config.geometry, config.indexer, planner, line=line)
    if evaluation.refusal is not None:
        raise evaluation.refusal
    plan = evaluation.plan
    commands = [
        {"due": c.due, "after": c.after, "text": c.text, "go": c.go, "nbytes": c.nbytes}
        for c in plan.commands
    ]
    if args.json:
        out: dict[str, Any] = {
            "planner": plan.planner,
            "params": plan.params,
            "path": plan.path,
            "baud": line.baud,
            "path_start": plan.path_start,
            "start_lengths": list(plan.start_lengths),
            "final_steps": list(plan.final_steps),
            "summary": plan.summary.to_dict(),
            "errors": evaluation.errors.to_dict(),
        }
        if args.commands:
            out["commands"] = commands
        print(json.dumps(out))
        return 0
    s, e, unit = plan.summary, evaluation.errors, config.geometry.unit
    print(f"{plan.planner} plan of a {path.type} path at {line.baud} baud: accepted")
    print(
        f"  duration {s.duration_s:.3f} s (path starts at {plan.path_start:.3f} s), "
        f"{s.segments} segments, {len(plan.commands)} commands, {s.total_bytes} bytes, "
        f"peak line use {s.peak_line_utilization:.0%}"
    )
    for leg in range(6):
        print(
            f"  leg {leg + 1}: {s.leg_min[leg]:.4f}–{s.leg_max[leg]:.4f} {unit}, "
            f"peak {s.peak_speed[leg]:.4f} {unit}/s, {s.peak_accel[leg]:.4f} {unit}/s², "
            f"net {plan.final_steps[leg]:+d} steps"
        )
    print(
        f"  predicted path error avg {e.path_error_avg:.3g} max {e.path_error_max:.3g} {unit}; "
        f"timing error max {e.timing_error_max:.3g} {unit}"
    )
    if args.commands:
        for c in commands:
            print(f"  {c['due']:10.4f} {c['after']:10.4f} {c['text']}")
    return 0


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", choices=PLANNERS, help="planner (default: see above)")
    parser.add_argument(
        "--param", action="append", metavar="NAME=VALUE", help="a planner parameter (repeatable)"
    )
    parser.add_argument("--baud", type=int, choices=BAUD_RATES, help="overrides serial.baud")
    parser.add_argument(
        "--reserve",
        type=float,
        default=DEFAULT_RESERVE,
        help=f"share of the line kept free for position polls (default {DEFAULT_RESERVE})",
    )
    parser.add_argument("--config", metavar="FILE.toml", help="console configuration")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def register_planning_commands(sub: Any) -> None:
    """Add ``stewart simulate`` and ``stewart plan`` to the CLI's sub-command parsers."""
    simulate = sub.add_parser(
        "simulate", help="the report's study cases: our simulated errors next to the report's"
    )
    simulate.add_argument("--case", choices=[*CASES, "all"], default="all")
    _common(simulate)
    simulate.set_defaults(func=cmd_simulate)

    plan = sub.add_parser("plan", help="plan and validate a path spec (JSON); print the summary")
    plan.add_argument("path", metavar="PATH.json")
    plan.add_argument("--commands", action="store_true", help="also print the command stream")
    _common(plan)
    plan.set_defaults(func=cmd_plan)


__all__: Sequence[str] = ["register_planning_commands"]
