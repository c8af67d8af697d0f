"""``GET /api/status``: state, pose, leg lengths, link statistics and the active run."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import Response

from ..schemas import StatusOut
from .deps import ERRORS, PROTECTED, ConsoleDep

router = APIRouter(tags=["status"], dependencies=PROTECTED, responses=ERRORS)


@router.get("/api/status", response_model=StatusOut)
async def status(console: ConsoleDep) -> Response:
    """From memory only, rendered once per change: it answers at once under any load."""
    return Response(console.status_json(), media_type="application/json")
