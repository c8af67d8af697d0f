"""Geometry and configuration: defaults, validation naming field and bound, TOML round trip."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from server.config import ConsoleConfig
from stewart_core import ConfigError, PlatformGeometry
from stewart_core.indexer import IndexerConfig


def test_defaults_are_the_report_machine() -> None:
    g = PlatformGeometry()
    assert (g.base_radius, g.base_pair_angle_deg) == (29.267, 52.14)
    assert (g.payload_radius, g.payload_pair_angle_deg) == (22.238, 12.05)
    assert g.gripper_radius == 8.06
    assert g.home_pose[2] == 20.0 and g.gripper_offset == (0.0, 0.0, 6.0)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("base_radius", -1.0, "geometry.base_radius = -1.0 must be > 0.0"),
        ("payload_radius", 0.0, "geometry.payload_radius = 0.0 must be > 0.0"),
        ("base_pair_angle_deg", 120.0, "geometry.base_pair_angle_deg = 120.0 must be < 120.0"),
        ("payload_pair_angle_deg", 0.0, "must be > 0.0"),
        ("leg_max", 10.0, "geometry.leg_max = 10.0 must be > 16.0"),
        ("base_radius", math.nan, "must be finite"),
        ("joint_cone_deg", 95.0, "must be < 90.0"),
    ],
)
def test_invalid_geometry_names_field_and_bound(field: str, value: float, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        PlatformGeometry(**{field: value})  # type: ignore[arg-type]


def test_toml_round_trip_and_errors(tmp_path: Path) -> None:
    config = ConsoleConfig(
        geometry=PlatformGeometry(base_radius=30.0, home_pose=(0, 0, 21.0, 0.1, 0, 0)),
        indexer=IndexerConfig(max_velocity=20.0),
    )
    path = tmp_path / "c.toml"
    path.write_text(config.to_toml())
    loaded = ConsoleConfig.from_toml(path)
    # Angles travel through degrees: equal up to rounding.
    assert loaded.geometry.home_pose == pytest.approx(config.geometry.home_pose, abs=1e-15)
    assert loaded.geometry.to_dict() == config.geometry.to_dict()
    assert loaded.indexer == config.indexer
    assert PlatformGeometry.from_toml(path).base_radius == 30.0

    path.write_text("[geometry]\nbase_radius = 'big'\n")
    with pytest.raises(
        ConfigError, match=re.escape("geometry.base_radius = 'big' must be a number")
    ):
        PlatformGeometry.from_toml(path)
    path.write_text("[geometry]\nbase_raduis = 3.0\n")
    with pytest.raises(ConfigError, match="unknown field"):
        PlatformGeometry.from_toml(path)
    path.write_text("[geometry\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        ConsoleConfig.from_toml(path)
    with pytest.raises(ConfigError, match="no such file"):
        ConsoleConfig.from_toml(tmp_path / "missing.toml")
    path.write_text("[indexer]\nmax_velocity = 60.0\n")
    with pytest.raises(ConfigError, match=re.escape("indexer.max_velocity = 60.0 must be <= 50.0")):
        ConsoleConfig.from_toml(path)
    path.write_text("[indexer]\nmax_acceleration = 12.345\n")
    with pytest.raises(
        ConfigError, match=re.escape("indexer.max_acceleration = 12.345 must be a multiple of 0.01")
    ):
        ConsoleConfig.from_toml(path)
    path.write_text("[serial]\nbaud = 9601\n")
    with pytest.raises(ConfigError, match=re.escape("serial.baud")):
        ConsoleConfig.from_toml(path)
