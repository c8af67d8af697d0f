"""The `stewart` command's kinematics and config subcommands, run as a real process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

STEWART = [sys.executable, "-m", "server.cli"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*STEWART, *args], capture_output=True, text=True, timeout=60)


def test_ik_prints_lengths_and_limits() -> None:
    out = run("ik", "0", "0", "20", "0", "0", "0")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["within_limits"] is True and data["violations"] == []
    assert data["lengths"] == pytest.approx([22.98385808] * 6)
    high = json.loads(run("ik", "0", "0", "35", "0", "0", "0").stdout)
    assert high["within_limits"] is False
    assert high["violations"][0]["leg"] == 1 and high["violations"][0]["limit"] == "stroke_max"


def test_fk_round_trip_and_failure_status() -> None:
    lengths = json.loads(run("ik", "1", "-0.5", "21", "5", "-3", "2").stdout)["lengths"]
    out = run("fk", *map(str, lengths))
    assert out.returncode == 0
    pose = json.loads(out.stdout)["pose"]
    assert [pose[k] for k in ("x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg")] == pytest.approx(
        [1, -0.5, 21, 5, -3, 2], abs=1e-9
    )
    warm = run("fk", *map(str, lengths), "--initial", "1", "-0.5", "21", "5", "-3", "2")
    assert json.loads(warm.stdout)["iterations"] <= 2
    bad = run("fk", *["1.0"] * 6)
    assert bad.returncode == 1
    assert json.loads(bad.stdout)["converged"] is False


@pytest.mark.parametrize(
    "args",
    [
        ("ik", "1", "2"),
        ("ik", "0", "0", "x", "0", "0", "0"),
        ("fk", "1", "1", "nan", "1", "1", "1"),
        ("fk", "23", "23", "23", "23", "23", "-23"),
        ("ik", "0", "0", "20", "0", "0", "0", "--geometry", "/nonexistent.toml"),
    ],
)
def test_bad_input_exits_2_with_one_line(args: tuple[str, ...]) -> None:
    out = run(*args)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr
    assert out.stderr.startswith("stewart: error:")


def test_config_default_is_readable_by_geometry(tmp_path: Path) -> None:
    out = run("config", "--print-default")
    assert out.returncode == 0
    assert "[geometry]" in out.stdout and "[indexer]" in out.stdout and "[serial]" in out.stdout
    path = tmp_path / "c.toml"
    path.write_text(out.stdout.replace("base_radius = 29.267", "base_radius = 31.0"))
    moved = json.loads(run("ik", "0", "0", "20", "0", "0", "0", "--geometry", str(path)).stdout)
    default = json.loads(run("ik", "0", "0", "20", "0", "0", "0").stdout)
    assert moved["lengths"][0] != pytest.approx(default["lengths"][0])
    path.write_text("[geometry]\nbase_radius = -2\n")
    bad = run("ik", "0", "0", "20", "0", "0", "0", "--geometry", str(path))
    assert bad.returncode == 2 and "geometry.base_radius = -2" in bad.stderr
