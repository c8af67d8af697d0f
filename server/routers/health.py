"""``GET /api/health``: the one endpoint that needs no token (for supervisors)."""

from __future__ import annotations

from importlib import metadata

from fastapi import APIRouter

from ..schemas import HealthOut

router = APIRouter(tags=["health"])


def _version() -> str:
    try:
        return metadata.version("stewart-console")
    except metadata.PackageNotFoundError:
        return "unknown"


VERSION = _version()


@router.get("/api/health", response_model=HealthOut)
async def health() -> dict[str, str]:
    """The process answers; says nothing about the machine without a token."""
    return {"status": "ok", "version": VERSION}
