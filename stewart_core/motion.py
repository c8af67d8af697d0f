"""Motion profiles an indexer runs (SPEC §6), shared by the planners' simulation and the emulator.

Everything here is in motor units: revolutions, rev/s, rev/s², seconds from the move's G.
Both the simulation and the emulator integrate motion with these functions, so a plan's
predicted leg motion and the emulated one agree exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PresetProfile:
    """Normal mode (MN): from rest, travel ``distance`` rev with accel A and top speed V.

    A trapezoid when |distance| ≥ V²/A, else a triangle peaking at √(A·|distance|);
    acceleration time equals deceleration time (SPEC §6).
    """

    distance: float
    accel: float
    velocity: float

    @property
    def peak_velocity(self) -> float:
        d = abs(self.distance)
        return min(self.velocity, math.sqrt(self.accel * d))

    @property
    def accel_time(self) -> float:
        return self.peak_velocity / self.accel

    @property
    def cruise_time(self) -> float:
        peak = self.peak_velocity
        if peak <= 0.0:
            return 0.0
        return max(abs(self.distance) / peak - peak / self.accel, 0.0)

    @property
    def duration(self) -> float:
        return 2.0 * self.accel_time + self.cruise_time

    def position(self, t: ArrayLike) -> FloatArray:
        """Signed revolutions travelled at times t (clamped to [0, duration])."""
        tt = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        a, vp, ta, tc = self.accel, self.peak_velocity, self.accel_time, self.cruise_time
        d = abs(self.distance)
        up = 0.5 * a * tt**2
        cruise = 0.5 * a * ta**2 + vp * (tt - ta)
        left = self.duration - tt
        down = d - 0.5 * a * left**2
        s = np.where(tt < ta, up, np.where(tt < ta + tc, cruise, down))
        result: FloatArray = math.copysign(1.0, self.distance) * s
        return result

    def velocity_at(self, t: ArrayLike) -> FloatArray:
        """Signed rev/s at times t (0 outside the move)."""
        tt = np.asarray(t, dtype=float)
        a, vp, ta, tc = self.accel, self.peak_velocity, self.accel_time, self.cruise_time
        v = np.where(tt < ta, a * tt, np.where(tt < ta + tc, vp, a * (self.duration - tt)))
        v = np.where((tt < 0.0) | (tt > self.duration), 0.0, v)
        result: FloatArray = math.copysign(1.0, self.distance) * v
        return result


@dataclass(frozen=True)
class RampProfile:
    """Continuous mode (MC): from signed speed ``v0`` ramp at ``accel`` to signed ``v1``, hold.

    Ramp time τ = |v1 − v0| / A; position v0·t + ½·(±A)·t² during the ramp, then v1 per second.
    """

    v0: float
    v1: float
    accel: float

    @property
    def ramp_time(self) -> float:
        return abs(self.v1 - self.v0) / self.accel if self.accel > 0 else 0.0

    def position(self, t: ArrayLike) -> FloatArray:
        """Signed revolutions travelled t seconds after G (t ≥ 0)."""
        tt = np.maximum(np.asarray(t, dtype=float), 0.0)
        tau = self.ramp_time
        signed_a = math.copysign(self.accel, self.v1 - self.v0)
        ramp = self.v0 * tt + 0.5 * signed_a * tt**2
        ramp_end = self.v0 * tau + 0.5 * signed_a * tau**2
        result: FloatArray = np.where(tt < tau, ramp, ramp_end + self.v1 * (tt - tau))
        return result

    def velocity_at(self, t: ArrayLike) -> FloatArray:
        tt = np.maximum(np.asarray(t, dtype=float), 0.0)
        tau = self.ramp_time
        signed_a = math.copysign(self.accel, self.v1 - self.v0)
        result: FloatArray = np.where(tt < tau, self.v0 + signed_a * tt, self.v1)
        return result


def whole_steps(position_steps: ArrayLike) -> NDArray[np.int64]:
    """Steps a motor has actually taken for a continuous position in steps (toward zero).

    A tiny tolerance keeps 2499.9999999998 (rounding of an exact 2500) from losing a step.
    """
    x = np.asarray(position_steps, dtype=float)
    steps: NDArray[np.int64] = np.fix(x + np.copysign(1e-6, x)).astype(np.int64)
    return steps
