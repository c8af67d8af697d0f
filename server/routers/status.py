"""``GET /api/status``: state, pose, leg lengths, link statistics and the active run."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ..schemas import StatusOut
from .deps import ERRORS, PROTECTED, ConsoleDep

router = APIRouter(tags=["status"], dependencies=PROTECTED, responses=ERRORS)


@router.get("/api/status", response_model=StatusOut)
async def status(console: ConsoleDep) -> dict[str, Any]:
    """From memory only, so it answers at once under any load (async: no thread hop)."""
    return console.status()
