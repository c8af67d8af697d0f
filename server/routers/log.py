"""``GET /api/log``: the command log — every command sent, every reply, fault and action."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query

from ..schemas import MAX_ID, LogLine
from .deps import ERRORS, PROTECTED, ConsoleDep

router = APIRouter(prefix="/api", tags=["log"], dependencies=PROTECTED, responses=ERRORS)
Kind = Literal["tx", "rx", "fault", "action", "error"]


@router.get("/log", response_model=list[LogLine])
def read_log(
    console: ConsoleDep,
    run_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    kind: Annotated[list[Kind] | None, Query(description="only these kinds")] = None,
    after_id: Annotated[
        int, Query(ge=0, le=MAX_ID, description="page on: the last id you have")
    ] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> list[dict[str, Any]]:
    """Oldest first after ``after_id``."""
    return console.store.read_log(run_id=run_id, kinds=kind, after_id=after_id, limit=limit)
