"""``GET /api/planners``: every planner's parameters with type, default, bounds and choices.

Read from the planners' own ``Params`` dataclasses (the bounds stated where each field is
declared), so the page's editor offers exactly what the planners accept.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, Literal

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict

from stewart_core.planners import PLANNERS, load_planner

from ..planning import MAX_SEGMENTS
from .deps import PROTECTED

router = APIRouter(prefix="/api", tags=["plans"], dependencies=PROTECTED)

BOUNDS = ("above", "below", "minval", "maxval")


class ParamOut(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False)

    name: str
    type: Literal["int", "float", "str"]
    optional: bool
    default: int | float | str | None
    above: float | None = None
    below: float | None = None
    minval: float | None = None
    maxval: float | None = None
    choices: list[str] | None = None


class PlannerOut(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False)

    name: str
    description: str
    params: list[ParamOut]


def _kind(annotation: str) -> str:
    if "str" in annotation:
        return "str"
    if "int" in annotation and "float" not in annotation:
        return "int"
    return "float"


def describe_planner(name: str) -> dict[str, Any]:
    """One planner's parameters as the editor needs them."""
    params_cls = load_planner(name).Params
    params = []
    for f in dataclasses.fields(params_cls):
        annotation = str(f.type)
        choices = f.metadata.get("choices")
        bounds = {k: float(f.metadata[k]) for k in BOUNDS if k in f.metadata}
        if f.name == "n":
            # The service plans fewer segments than the core allows (see server.planning).
            bounds["maxval"] = min(bounds.get("maxval", MAX_SEGMENTS), float(MAX_SEGMENTS))
        params.append(
            {
                "name": f.name,
                "type": _kind(annotation),
                "optional": "None" in annotation,
                "default": None if f.default is dataclasses.MISSING else f.default,
                **bounds,
                "choices": None if choices is None else [str(c) for c in choices],
            }
        )
    return {
        "name": name,
        "description": inspect.cleandoc(params_cls.__doc__ or ""),
        "params": params,
    }


def available_planners() -> list[str]:
    """The planners that import (one still being written is left out, not an error)."""
    names = []
    for name in PLANNERS:
        try:
            load_planner(name)
        except ImportError:
            continue
        names.append(name)
    return names


@router.get("/planners", response_model=list[PlannerOut])
def planners() -> list[dict[str, Any]]:
    """Each planner and its parameters, in the report's order (ours last)."""
    return [describe_planner(name) for name in available_planners()]
