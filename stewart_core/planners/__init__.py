"""The trajectory planners (SPEC §7), one module each, loaded by name.

In the manner of Klipper's ``load_kinematics``: :func:`load_planner` imports
``stewart_core.planners.<name>``; every planner module has ``NAME``, a ``Params`` dataclass and
``plan(path, geometry, indexer, params, *, line=None) -> Plan``.

- ``straight_line`` — Algorithm 2 (normal mode, synchronised trapezoids per side)
- ``arbitrary`` — Algorithm 3 (continuous mode, look-ahead at reversals)
- ``gross`` — Algorithm 4 (normal mode, one triangle per leg section, eq 32–34)
- ``adaptive`` — continuous mode, segments sized to a path-error tolerance and the line
"""

from __future__ import annotations

import contextlib
import gc
import importlib
from collections.abc import Iterator, Mapping
from typing import Any, Protocol, cast

from ..errors import ConfigError
from ..geometry import PlatformGeometry
from ..indexer import IndexerConfig
from ..line import LineModel
from ..paths import GripperPath
from ..plan import Plan
from .base import PlannerParams

#: Every planner by name, in the order the report gives them (ours last).
PLANNERS = ("straight_line", "arbitrary", "gross", "adaptive")


class PlannerModule(Protocol):
    """What :func:`load_planner` returns: a planner module's interface."""

    NAME: str
    Params: type[PlannerParams]

    def plan(
        self,
        path: GripperPath,
        geometry: PlatformGeometry,
        indexer: IndexerConfig,
        params: Any = None,
        *,
        line: LineModel | None = None,
    ) -> Plan: ...


def load_planner(name: str) -> PlannerModule:
    """The planner module called ``name`` (one of :data:`PLANNERS`)."""
    if name not in PLANNERS:
        raise ConfigError(f"planner.name = {name!r} must be one of {list(PLANNERS)}")
    return cast(PlannerModule, importlib.import_module(f"{__name__}.{name}"))


def parse_params(data: Mapping[str, Any] | str) -> tuple[PlannerModule, PlannerParams]:
    """A planner and its parameters from ``{"name": ..., field: value...}`` (or just a name)."""
    if isinstance(data, str):
        data = {"name": data}
    if not isinstance(data, Mapping):
        raise ConfigError(f"planner must be an object with a name, got {type(data).__name__}")
    name = data.get("name")
    if not isinstance(name, str):
        raise ConfigError(f"planner.name = {name!r} must be one of {list(PLANNERS)}")
    module = load_planner(name)
    return module, module.Params.from_dict(data)


def make_plan(
    path: GripperPath,
    geometry: PlatformGeometry,
    indexer: IndexerConfig,
    planner: Mapping[str, Any] | str,
    *,
    line: LineModel | None = None,
) -> Plan:
    """Plan ``path`` with the planner and parameters ``planner`` names (not yet validated)."""
    module, params = parse_params(planner)
    with _collector_paused():
        return module.plan(path, geometry, indexer, params, line=line)


@contextlib.contextmanager
def _collector_paused() -> Iterator[None]:
    """Pause CPython's cyclic garbage collector while a plan is built.

    A long plan makes hundreds of thousands of small objects that all live on (moves,
    commands); the collector rescans the whole heap each time it grows by a quarter, a third
    of the time of a 10,000-segment plan. Planning makes no reference cycles, and the pause
    ends with the plan.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


__all__ = [
    "PLANNERS",
    "PlannerModule",
    "PlannerParams",
    "load_planner",
    "make_plan",
    "parse_params",
]
