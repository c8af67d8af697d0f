"""``GET /api/scene``: where the 3D scene is served and what it holds, read from its handles.

The page embeds the viser viewer from the port given here (viser takes the next free port when
the asked one is taken, so the page must not guess it). The node figures come back from the
scene's own viser handles, so a client can check the platform, the legs and both paths are there.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict

from .deps import PROTECTED, ConsoleDep

router = APIRouter(prefix="/api", tags=["scene"], dependencies=PROTECTED)


class SceneNodes(BaseModel):
    """Counts from the viser handles (segments are line-segment pairs)."""

    model_config = ConfigDict(allow_inf_nan=False)

    grid: bool
    base_segments: int
    payload_segments: int
    gripper_frame: bool
    legs: int
    leg_lengths: list[float]
    leg_colors: list[list[int]]
    planned_segments: int
    actual_points: int
    actual_segments: int
    preview_visible: bool


class SceneOut(BaseModel):
    """``enabled`` false (and nothing else) when the console runs without a scene."""

    model_config = ConfigDict(allow_inf_nan=False)

    enabled: bool
    host: str | None = None
    port: int | None = None
    clients: int | None = None
    mode: str | None = None
    plan_id: int | None = None
    run_id: int | None = None
    nodes: SceneNodes | None = None
    payload_position: list[float] | None = None
    live_frames: int | None = None
    preview_frames: int | None = None
    live_rate_hz: float | None = None


@router.get("/scene", response_model=SceneOut)
def scene(console: ConsoleDep) -> dict[str, Any]:
    """The viser port and the scene's contents (``enabled: false`` without a scene)."""
    describe = getattr(console.scene, "describe", None)
    if describe is None:
        return {"enabled": False}
    result: dict[str, Any] = describe()
    return result
