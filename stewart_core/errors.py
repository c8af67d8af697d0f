"""Typed failures of the core; the server maps them to HTTP 422/409."""

from __future__ import annotations


class StewartError(Exception):
    """Base class of every error the core raises on purpose."""


class ConfigError(StewartError, ValueError):
    """A configuration value is missing, of the wrong type, or outside its bound.

    The message names the field and the bound, e.g.
    ``geometry.base_radius = -1.0 must be > 0``.
    """


class WorkspaceError(StewartError):
    """A motion leaves the machine's limits (SPEC §1: stroke, joint cone, speed, acceleration).

    Carries the leg (1-based), the limit's name, the offending value, the bound and the time.
    """

    def __init__(
        self,
        message: str,
        *,
        leg: int | None = None,
        limit: str | None = None,
        value: float | None = None,
        bound: float | None = None,
        time: float | None = None,
    ) -> None:
        super().__init__(message)
        self.leg = leg
        self.limit = limit
        self.value = value
        self.bound = bound
        self.time = time


class ConvergenceError(StewartError):
    """Forward kinematics (Algorithm 1) did not converge to a pose that reproduces the lengths."""
