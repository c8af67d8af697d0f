"""The stepper indexer: units, ranges, quantization and command text (SPEC §6, PROTOCOL.md).

Units on the line: distance in motor steps, velocity V in rev/s, acceleration A in rev/s².
Units in the planners: the geometry's length unit (inches) and seconds. One step is
``lead / steps_per_rev`` of leg length (0.2 in / 25,000 = 8 µin for the report's machine).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import Section, check_bounds, format_table, load_toml
from .errors import ConfigError

FloatArray = NDArray[np.float64]

#: Signed distance range of the D command (PROTOCOL.md).
DISTANCE_LIMIT = 2_147_483_647


def on_grid(values: ArrayLike, decimals: int) -> NDArray[np.bool_]:
    """Where A or V values are multiples of the resolution 10^−``decimals`` (to 1e-6 of it)."""
    scaled = np.asarray(values, dtype=float) * 10.0**decimals
    result: NDArray[np.bool_] = np.abs(scaled - np.round(scaled)) < 1e-6
    return result


@dataclass(frozen=True)
class IndexerConfig:
    """One indexer model for all six legs.

    Attributes:
        steps_per_rev: microsteps per motor revolution (25,000).
        lead: leg length per revolution of the ballscrew (0.2 in/rev).
        accel_range: (min, max) an A command accepts, rev/s² (0.01–999).
        velocity_range: (min, max) a V command accepts, rev/s (0.01–50).
        decimals: digits after the point that A and V carry (resolution 0.01).
        max_velocity: the configured leg speed limit, rev/s (25 rev/s = 5 in/s).
        max_acceleration: the configured leg acceleration limit, rev/s² (100 = 20 in/s²).
            Both limits are values a V or A command can carry (multiples of the resolution).
    """

    steps_per_rev: int = 25_000
    lead: float = 0.2
    accel_range: tuple[float, float] = (0.01, 999.0)
    velocity_range: tuple[float, float] = (0.01, 50.0)
    decimals: int = 2
    max_velocity: float = 25.0
    max_acceleration: float = 100.0

    def __post_init__(self) -> None:
        if isinstance(self.steps_per_rev, bool) or not isinstance(self.steps_per_rev, int):
            raise ConfigError("indexer.steps_per_rev must be an integer")
        check_bounds("indexer.steps_per_rev", self.steps_per_rev, minval=200, maxval=1_000_000)
        check_bounds("indexer.lead", self.lead, above=0.0)
        check_bounds("indexer.decimals", self.decimals, minval=0, maxval=6)
        for name in ("accel_range", "velocity_range"):
            low, high = getattr(self, name)
            check_bounds(f"indexer.{name}[0]", low, above=0.0)
            check_bounds(f"indexer.{name}[1]", high, above=low)
            object.__setattr__(self, name, (float(low), float(high)))
        check_bounds(
            "indexer.max_velocity", self.max_velocity, above=0.0, maxval=self.velocity_range[1]
        )
        check_bounds(
            "indexer.max_acceleration", self.max_acceleration, above=0.0, maxval=self.accel_range[1]
        )
        for name in ("max_velocity", "max_acceleration"):
            # A move at the limit is sent the limit itself: it must be a value A or V can carry.
            if not on_grid(getattr(self, name), self.decimals):
                raise ConfigError(
                    f"indexer.{name} = {getattr(self, name)!r} must be a multiple of "
                    f"{self.resolution:g} (A and V carry {self.decimals} decimals)"
                )

    # -- units -------------------------------------------------------------------------------

    @property
    def step_length(self) -> float:
        """Leg length of one step."""
        return self.lead / self.steps_per_rev

    @property
    def resolution(self) -> float:
        """Smallest A or V increment (0.01)."""
        return float(10.0**-self.decimals)

    @property
    def max_speed(self) -> float:
        """The configured leg speed limit in length per second."""
        return self.max_velocity * self.lead

    @property
    def max_accel_length(self) -> float:
        """The configured leg acceleration limit in length per second²."""
        return self.max_acceleration * self.lead

    def length_to_steps(self, length: ArrayLike) -> FloatArray:
        """Leg length → (fractional) steps."""
        return np.asarray(length, dtype=float) * (self.steps_per_rev / self.lead)

    def steps_to_length(self, steps: ArrayLike) -> FloatArray:
        return np.asarray(steps, dtype=float) * self.step_length

    def length_to_rev(self, length: ArrayLike) -> FloatArray:
        """Length (or length/s, length/s²) → rev (rev/s, rev/s²)."""
        return np.asarray(length, dtype=float) / self.lead

    def rev_to_length(self, rev: ArrayLike) -> FloatArray:
        return np.asarray(rev, dtype=float) * self.lead

    # -- quantization ------------------------------------------------------------------------

    def quantize(self, value: float) -> float:
        """Round an A or V magnitude to the indexer's resolution (0.01)."""
        return round(round(value / self.resolution) * self.resolution, self.decimals)

    def velocity_in_range(self, v: float) -> bool:
        low, high = self.velocity_range
        return low - 1e-12 <= v <= high + 1e-12

    def accel_in_range(self, a: float) -> bool:
        low, high = self.accel_range
        return low - 1e-12 <= a <= high + 1e-12

    # -- TOML --------------------------------------------------------------------------------

    @classmethod
    def from_section(cls, values: dict[str, Any] | None) -> IndexerConfig:
        d = cls()
        s = Section("indexer", values)
        config = cls(
            steps_per_rev=s.getint("steps_per_rev", d.steps_per_rev, minval=200, maxval=1_000_000),
            lead=s.getfloat("lead", d.lead, above=0.0),
            accel_range=s.getvector("accel_range", d.accel_range, 2),  # type: ignore[arg-type]
            velocity_range=s.getvector("velocity_range", d.velocity_range, 2),  # type: ignore[arg-type]
            decimals=s.getint("decimals", d.decimals, minval=0, maxval=6),
            max_velocity=s.getfloat("max_velocity", d.max_velocity, above=0.0),
            max_acceleration=s.getfloat("max_acceleration", d.max_acceleration, above=0.0),
        )
        s.check_unknown()
        return config

    @classmethod
    def from_toml(cls, path: str | Path) -> IndexerConfig:
        return cls.from_section(load_toml(path).get("indexer"))

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def to_toml(self) -> str:
        return format_table("indexer", self.to_dict())


# -- command text (PROTOCOL.md) ---------------------------------------------------------------


def format_number(value: float, decimals: int = 2, *, shortest: bool = False) -> str:
    """An A or V value as the indexer reads it: ``12.50`` (or ``12.5`` with ``shortest``)."""
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"A and V values must be finite and non-negative, got {value!r}")
    text = f"{value:.{decimals}f}"
    if shortest and "." in text:
        text = text.rstrip("0").rstrip(".")
        if text.startswith("0.") and len(text) > 1:
            text = text[1:]
    return text or "0"


def format_distance(steps: int) -> str:
    """A D value with its sign: ``+2500``, ``-120``."""
    if abs(steps) > DISTANCE_LIMIT:
        raise ValueError(f"distance {steps} steps is outside ±{DISTANCE_LIMIT}")
    return f"{steps:+d}"


def command(unit: int | None, letters: str, value: str = "") -> str:
    """One command's text without delimiter: ``command(1, "A", "12.50")`` → ``1A12.50``.

    ``unit`` None addresses every unit whose communication is enabled (broadcast).
    """
    if unit is not None and not 1 <= unit <= 6:
        raise ValueError(f"unit address must be 1–6, got {unit}")
    return f"{'' if unit is None else unit}{letters}{value}"


def preset_move_commands(
    unit: int, accel: float, velocity: float, steps: int, decimals: int = 2
) -> list[str]:
    """Normal-mode (MN) move set-up for one unit: ``1MN 1A12.50 1V3.25 1D+2500``; G follows."""
    return [
        command(unit, "MN"),
        command(unit, "A", format_number(accel, decimals)),
        command(unit, "V", format_number(velocity, decimals)),
        command(unit, "D", format_distance(steps)),
    ]
