"""The machine's geometry: SPEC §1, eq 1–4.

Defaults are the report's end-effector (lengths in inches); every value the report does not give
(home pose, stroke, gripper offset, joint cone) is a SPEC §1 **[default]** and configurable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .config import Section, check_bounds, format_table, load_toml
from .errors import ConfigError

FloatArray = NDArray[np.float64]


def attachment_angles(pair_angle_deg: float) -> FloatArray:
    """Attachment angles in degrees for i = 1…6, eq 1–2.

    Λ_i = 60·i − θ/2 for i = 1, 3, 5 and Λ_i = Λ_{i−1} + θ for i = 2, 4, 6.
    """
    angles = np.empty(6)
    for i in (1, 3, 5):
        angles[i - 1] = 60.0 * i - pair_angle_deg / 2.0
        angles[i] = angles[i - 1] + pair_angle_deg
    return angles


def attachment_points(radius: float, pair_angle_deg: float) -> FloatArray:
    """Attachment points (6, 3) on a circle of ``radius`` in the platform's plane, eq 3–4."""
    angles = np.radians(attachment_angles(pair_angle_deg))
    points = np.zeros((6, 3))
    points[:, 0] = radius * np.cos(angles)
    points[:, 1] = radius * np.sin(angles)
    return points


@dataclass(frozen=True)
class PlatformGeometry:
    """Every SPEC §1 parameter of the machine, validated on construction.

    Attributes:
        base_radius: r_B, radius of the base attachment circle.
        base_pair_angle_deg: θ_B, angle between the two legs of a base pair, in (0°, 120°).
        payload_radius: r_P, radius of the payload attachment circle.
        payload_pair_angle_deg: θ_P, in (0°, 120°).
        gripper_radius: radius of the compliant/gripper platform (drawing only).
        gripper_offset: translation ᴾT_G of the gripper point in {P} (no rotation), eq 35.
        home_pose: the payload pose [x, y, z, α, β, γ] (radians) the machine is homed to.
        leg_min, leg_max: the leg stroke.
        joint_cone_deg: largest angle between a leg's axis and its platform's normal, both ends.

    ``base_points`` (ᴮb_i) and ``payload_points`` (ᴾp_i) are the (6, 3) arrays of eq 3–4.
    """

    base_radius: float = 29.267
    base_pair_angle_deg: float = 52.14
    payload_radius: float = 22.238
    payload_pair_angle_deg: float = 12.05
    gripper_radius: float = 8.06
    gripper_offset: tuple[float, float, float] = (0.0, 0.0, 6.0)
    home_pose: tuple[float, float, float, float, float, float] = (0.0, 0.0, 20.0, 0.0, 0.0, 0.0)
    leg_min: float = 16.0
    leg_max: float = 34.0
    joint_cone_deg: float = 55.0
    unit: str = "in"
    base_points: FloatArray = field(init=False, repr=False, compare=False)
    payload_points: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("base_radius", "payload_radius", "gripper_radius"):
            check_bounds(f"geometry.{name}", getattr(self, name), above=0.0)
        for name in ("base_pair_angle_deg", "payload_pair_angle_deg"):
            check_bounds(f"geometry.{name}", getattr(self, name), above=0.0, below=120.0)
        if len(self.gripper_offset) != 3:
            raise ConfigError("geometry.gripper_offset must be a list of 3 numbers")
        if len(self.home_pose) != 6:
            raise ConfigError("geometry.home_pose must be a list of 6 numbers")
        for i, v in enumerate(self.gripper_offset):
            check_bounds(f"geometry.gripper_offset[{i}]", v)
        for i, v in enumerate(self.home_pose):
            check_bounds(f"geometry.home_pose[{i}]", v)
        check_bounds("geometry.home_pose[2] (z)", self.home_pose[2], above=0.0)
        check_bounds("geometry.leg_min", self.leg_min, above=0.0)
        check_bounds("geometry.leg_max", self.leg_max, above=self.leg_min)
        check_bounds("geometry.joint_cone_deg", self.joint_cone_deg, above=0.0, below=90.0)
        if not isinstance(self.unit, str) or not self.unit:
            raise ConfigError("geometry.unit must be a non-empty string")
        object.__setattr__(self, "gripper_offset", tuple(float(v) for v in self.gripper_offset))
        object.__setattr__(self, "home_pose", tuple(float(v) for v in self.home_pose))
        base = attachment_points(self.base_radius, self.base_pair_angle_deg)
        payload = attachment_points(self.payload_radius, self.payload_pair_angle_deg)
        base.setflags(write=False)
        payload.setflags(write=False)
        object.__setattr__(self, "base_points", base)
        object.__setattr__(self, "payload_points", payload)

    @property
    def home(self) -> FloatArray:
        """The home pose as a (6,) array."""
        return np.array(self.home_pose, dtype=float)

    # -- TOML -------------------------------------------------------------------------------

    @classmethod
    def from_section(cls, values: dict[str, Any] | None) -> PlatformGeometry:
        """Build from a ``[geometry]`` table; missing fields take the report's defaults.

        ``home_pose`` is written in the file as [x, y, z, roll_deg, pitch_deg, yaw_deg].
        """
        d = cls()
        s = Section("geometry", values)
        home = s.getvector("home_pose", d._home_pose_deg(), 6)
        geometry = cls(
            base_radius=s.getfloat("base_radius", d.base_radius, above=0.0),
            base_pair_angle_deg=s.getfloat(
                "base_pair_angle_deg", d.base_pair_angle_deg, above=0.0, below=120.0
            ),
            payload_radius=s.getfloat("payload_radius", d.payload_radius, above=0.0),
            payload_pair_angle_deg=s.getfloat(
                "payload_pair_angle_deg", d.payload_pair_angle_deg, above=0.0, below=120.0
            ),
            gripper_radius=s.getfloat("gripper_radius", d.gripper_radius, above=0.0),
            gripper_offset=s.getvector("gripper_offset", d.gripper_offset, 3),  # type: ignore[arg-type]
            home_pose=(*home[:3], *(math.radians(a) for a in home[3:])),  # type: ignore[arg-type]
            leg_min=s.getfloat("leg_min", d.leg_min, above=0.0),
            leg_max=s.getfloat("leg_max", d.leg_max, above=0.0),
            joint_cone_deg=s.getfloat("joint_cone_deg", d.joint_cone_deg, above=0.0, below=90.0),
            unit=s.getstr("unit", d.unit),
        )
        s.check_unknown()
        return geometry

    @classmethod
    def from_toml(cls, path: str | Path) -> PlatformGeometry:
        """Read the ``[geometry]`` table of a console TOML file (other tables are ignored)."""
        return cls.from_section(load_toml(path).get("geometry"))

    def _home_pose_deg(self) -> tuple[float, ...]:
        x, y, z, a, b, g = self.home_pose
        return (x, y, z, math.degrees(a), math.degrees(b), math.degrees(g))

    def to_dict(self) -> dict[str, Any]:
        """The ``[geometry]`` table as written in TOML (angles in degrees)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if not f.init:
                continue
            value = getattr(self, f.name)
            if f.name == "home_pose":
                value = list(self._home_pose_deg())
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    def to_toml(self) -> str:
        return format_table("geometry", self.to_dict())
