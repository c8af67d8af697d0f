"""Plans: create (plan, validate, simulate), list, read, command stream, execute."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, status
from fastapi.responses import PlainTextResponse, Response

from ..schemas import MAX_ID, ErrorOut, PlanListItem, PlanOut, PlanRequest, RunOut
from ..store import PlanRecord
from .deps import BODY_ERRORS, ERRORS, PROTECTED, PROTECTED_LINK, ConsoleDep, json_response

#: Ids are SQLite integers: anything larger cannot exist.
PlanId = Annotated[int, Path(ge=1, le=MAX_ID)]

router = APIRouter(prefix="/api/plans", tags=["plans"], responses=ERRORS)
NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorOut, "description": "no such plan"}
}


def plan_item(record: PlanRecord) -> dict[str, Any]:
    return {
        "id": record.id,
        "created_at": record.created_at,
        "name": record.name,
        "planner": record.planner,
        "case": record.request.get("case"),
        "summary": record.summary,
    }


def plan_out(record: PlanRecord) -> dict[str, Any]:
    return {**plan_item(record), **record.detail}


@router.post(
    "",
    response_model=PlanOut,
    status_code=status.HTTP_201_CREATED,
    dependencies=PROTECTED,
    responses={**BODY_ERRORS, 422: {"model": ErrorOut, "description": "invalid or infeasible"}},
)
def create_plan(body: PlanRequest, console: ConsoleDep) -> Response:
    """Plan a path (or a study case); refused with the leg, time, value and limit if infeasible."""
    request = body.model_dump(exclude_none=True, exclude={"name"})
    return json_response(PlanOut, plan_out(console.create_plan(request, name=body.name)), 201)


@router.get("", response_model=list[PlanListItem], dependencies=PROTECTED)
def list_plans(
    console: ConsoleDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> list[dict[str, Any]]:
    """Newest first, summaries only."""
    return [plan_item(r) for r in console.store.list_plans(limit=limit, offset=offset)]


@router.get("/{plan_id}", response_model=PlanOut, responses=NOT_FOUND, dependencies=PROTECTED)
def get_plan(plan_id: PlanId, console: ConsoleDep) -> Response:
    return json_response(PlanOut, plan_out(console.get_plan(plan_id)))


@router.get(
    "/{plan_id}/commands",
    response_class=Response,
    responses={
        **NOT_FOUND,
        200: {"content": {"text/plain": {}}},
        409: {"model": ErrorOut, "description": "planned for another configuration"},
    },
    dependencies=PROTECTED_LINK,
)
def get_commands(plan_id: PlanId, console: ConsoleDep) -> Response:
    """The command stream, one command a line: ``due_s<TAB>text`` (G lines marked ``go``)."""
    plan = console.plan_object(console.get_plan(plan_id))
    lines = [f"{c.due:.6f}\t{c.text}" + ("\tgo" if c.go else "") for c in plan.commands]
    return PlainTextResponse("\n".join(lines) + "\n")


@router.post(
    "/{plan_id}/execute",
    response_model=RunOut,
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=PROTECTED,
    responses={
        **NOT_FOUND,
        409: {"model": ErrorOut, "description": "a run is active, not homed, or a fault stands"},
        422: {"model": ErrorOut, "description": "the plan cannot be planned again"},
    },
)
def execute(plan_id: PlanId, console: ConsoleDep) -> dict[str, Any]:
    """Start a run; the worker first brings the legs to the plan's start if they are elsewhere."""
    return console.run_dict(console.execute(plan_id))
