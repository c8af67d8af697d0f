"""``stewart simulate`` and ``stewart plan`` (server/planning_cli.py)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from server.cli import main

ROW_FIELDS = {
    "case",
    "planner",
    "duration_s",
    "segments",
    "path_error_avg",
    "path_error_max",
    "timing_error_max",
    "report_path_error_avg",
    "report_path_error_max",
    "command_bytes",
    "link_utilization",
}


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = main(list(argv))
    out, err = capsys.readouterr()
    return status, out, err


def test_simulate_all_json(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(capsys, "simulate", "--case", "all", "--json")
    assert status == 0
    rows = json.loads(out)["cases"]
    assert [r["case"] for r in rows] == ["triangle", "circle", "spiral"]
    assert [r["planner"] for r in rows] == ["straight_line", "arbitrary", "gross"]
    for row in rows:
        assert set(row) >= ROW_FIELDS
        assert row["path_error_avg"] <= row["path_error_max"]
        assert 0 <= row["link_utilization"] <= 1
    triangle, circle, spiral = rows
    assert triangle["report_path_error_avg"] == 7.79e-3
    assert circle["report_path_error_max"] == 1.2e-3
    assert spiral["segments"] > 6 and spiral["duration_s"] == pytest.approx(45.25, abs=0.1)
    assert spiral["plane_error_max"] == pytest.approx(0.514, rel=0.02)
    # Algorithm 3's stream for the circle overfills 9600 baud once polls get their share.
    assert circle["accepted"] is False and "line time" in circle["refusal"]


def test_simulate_table_and_planner_choice(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(
        capsys, "simulate", "--case", "circle", "--planner", "adaptive", "--baud", "38400"
    )
    assert status == 0
    lines = out.strip().splitlines()
    assert "38400 baud" in lines[0] and lines[1].split()[:2] == ["case", "planner"]
    assert lines[2].split()[:2] == ["circle", "adaptive"]
    assert not any("refused" in line for line in lines)


def test_simulate_param_and_bad_choices(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(
        capsys, "simulate", "--case", "circle", "--param", "rho=0.3", "--baud", "19200", "--json"
    )
    assert status == 0
    assert json.loads(out)["cases"][0]["segments"] == 100
    status, _, err = run(capsys, "simulate", "--case", "square")
    assert status == 2 and err.startswith("stewart: error:") and len(err.splitlines()) == 1
    status, _, err = run(capsys, "simulate", "--case", "circle", "--param", "warp=9")
    assert status == 2 and "warp" in err and len(err.splitlines()) == 1


def _write(tmp_path: Path, data: Any, name: str = "path.json") -> str:
    file = tmp_path / name
    file.write_text(json.dumps(data))
    return str(file)


def test_plan_summary_and_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, {"type": "line", "start": [0, 0], "end": [1, 1], "duration_s": 3})
    status, out, _ = run(capsys, "plan", path, "--planner", "straight_line", "--commands")
    assert status == 0
    assert out.startswith("straight_line plan of a line path at 9600 baud: accepted")
    stream = [line.split()[-1] for line in out.splitlines() if line.startswith("    ")]
    assert "1MN" in stream and stream[-1].endswith("G") and "G" in stream
    status, out, _ = run(capsys, "plan", path, "--json", "--commands", "--baud", "38400")
    data = json.loads(out)
    assert status == 0 and data["planner"] == "adaptive" and data["baud"] == 38400
    assert data["summary"]["total_bytes"] == sum(c["nbytes"] for c in data["commands"])
    assert len(data["final_steps"]) == 6
    assert data["errors"]["path_error_max"] < 1e-3


def test_plan_file_with_planner(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    request = {
        "path": {"type": "circle", "radius": 1.0, "duration_s": 8},
        "planner": {"name": "gross", "n": 50},
    }
    status, out, _ = run(capsys, "plan", _write(tmp_path, request), "--json")
    assert status == 0 and json.loads(out)["params"] == {
        "name": "gross",
        "n": 50,
        "travel_time_s": None,
        "timing": "path-timed",
    }


@pytest.mark.parametrize(
    ("data", "args", "needle"),
    [
        (
            {"type": "line", "start": [0, 0, 26], "end": [0, 0, 40], "duration_s": 20},
            ["--planner", "straight_line"],
            "stroke max 34.00 in",
        ),
        ({"type": "circle", "radius": -1}, [], "path.circle.radius"),
        ({"type": "circle"}, ["--param", "bogus=1"], "bogus"),
        ({"path": {"type": "circle"}, "extra": 1}, [], "extra"),
        ({"type": "circle"}, ["--planner", "arbitrary", "--param", "n=400"], "line time"),
    ],
)
def test_plan_refusals_exit_2_with_one_line(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    data: Any,
    args: list[str],
    needle: str,
) -> None:
    status, out, err = run(capsys, "plan", _write(tmp_path, data), *args)
    assert status == 2 and out == ""
    assert err.startswith("stewart: error:") and needle in err
    assert len(err.strip().splitlines()) == 1


def test_plan_unreadable_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status, _, err = run(capsys, "plan", str(tmp_path / "missing.json"))
    assert status == 2 and "no such file" in err
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    status, _, err = run(capsys, "plan", str(bad))
    assert status == 2 and "not valid JSON" in err
