"""Motion control: home, stop, emergency stop, reset (clear a fault or an emergency stop)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, status

from ..schemas import ControlOut, ErrorOut, HomeRequest, StatusOut
from .deps import BODY_ERRORS, ERRORS, PROTECTED, ConsoleDep

router = APIRouter(prefix="/api", tags=["control"], dependencies=PROTECTED, responses=ERRORS)
CONFLICT: dict[int | str, dict[str, Any]] = {
    409: {"model": ErrorOut, "description": "not possible in the current state"}
}


@router.post("/estop", response_model=ControlOut)
async def estop(console: ConsoleDep) -> dict[str, Any]:
    """K on the line at once. Always answers (async: never waits for a worker thread)."""
    return console.estop()


@router.post("/stop", response_model=ControlOut)
async def stop(console: ConsoleDep) -> dict[str, Any]:
    """S on the line: the legs decelerate; harmless when nothing moves."""
    return console.stop()


@router.post(
    "/home",
    response_model=StatusOut,
    status_code=status.HTTP_202_ACCEPTED,
    responses={**BODY_ERRORS, **CONFLICT},
)
def home(console: ConsoleDep, body: HomeRequest | None = None) -> dict[str, Any]:
    """Start homing; the state returns to ``idle`` (homed) when it is done."""
    return console.home((body or HomeRequest()).mode)


@router.post("/reset", response_model=StatusOut, responses=CONFLICT)
def reset(console: ConsoleDep) -> dict[str, Any]:
    """Clear a standing fault or emergency stop (the position may still need homing)."""
    return console.reset()
