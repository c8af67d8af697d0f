"""Runs: history, one run with its actual samples and errors, samples as CSV."""

from __future__ import annotations

import csv
import io
import math
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query
from fastapi.responses import Response

from ..schemas import MAX_ID, ErrorOut, RunDetail, RunOut
from ..store import Samples
from .deps import ERRORS, PROTECTED, PROTECTED_LINK, ConsoleDep

#: Ids are SQLite integers: anything larger cannot exist.
RunId = Annotated[int, Path(ge=1, le=MAX_ID)]

router = APIRouter(prefix="/api/runs", tags=["runs"], responses=ERRORS)
NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorOut, "description": "no such run"}
}


def _column(values: Any) -> list[float | None]:
    return [v if math.isfinite(v) else None for v in values.tolist()]


def _samples_out(samples: Samples) -> dict[str, Any]:
    return {
        "t": samples.t.tolist(),
        "x": _column(samples.gripper[:, 0]),
        "y": _column(samples.gripper[:, 1]),
        "z": _column(samples.gripper[:, 2]),
        "lengths": samples.lengths.tolist(),
    }


@router.get("", response_model=list[RunOut], dependencies=PROTECTED)
def list_runs(
    console: ConsoleDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    plan_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
) -> list[dict[str, Any]]:
    """Newest first, without samples."""
    runs = console.store.list_runs(limit=limit, offset=offset, plan_id=plan_id)
    return [console.run_dict(r) for r in runs]


@router.get("/{run_id}", response_model=RunDetail, responses=NOT_FOUND, dependencies=PROTECTED)
def get_run(run_id: RunId, console: ConsoleDep) -> dict[str, Any]:
    """State, progress, fault, tracking errors and every actual sample so far."""
    run = console.get_run(run_id)
    out = console.run_dict(run)
    out["errors"] = console.run_errors(run)
    out["samples"] = _samples_out(console.store.samples(run_id))
    return out


@router.get(
    "/{run_id}/samples.csv",
    response_class=Response,
    responses={**NOT_FOUND, 200: {"content": {"text/csv": {}}}},
    dependencies=PROTECTED_LINK,
)
def samples_csv(run_id: RunId, console: ConsoleDep) -> Response:
    """t (plan time, s), steps and lengths per leg, the gripper point by FK."""
    console.get_run(run_id)
    samples = console.store.samples(run_id)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        [
            "t_s",
            *(f"steps{i}" for i in range(1, 7)),
            *(f"length{i}" for i in range(1, 7)),
            "x",
            "y",
            "z",
        ]
    )
    for k in range(len(samples)):
        point = ["" if not math.isfinite(v) else repr(float(v)) for v in samples.gripper[k]]
        writer.writerow(
            [
                repr(float(samples.t[k])),
                *samples.steps[k].tolist(),
                *(repr(v) for v in samples.lengths[k].tolist()),
                *point,
            ]
        )
    return Response(
        buffer.getvalue(),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="run-{run_id}-samples.csv"'},
    )
