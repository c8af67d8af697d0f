"""``POST /api/kinematics/inverse`` (eq 16) and ``/forward`` (Algorithm 1), batched."""

from __future__ import annotations

import math

import numpy as np
from fastapi import APIRouter
from fastapi.responses import Response

from stewart_core import check_limits, forward_kinematics, gripper_to_payload, inverse_kinematics

from ..schemas import (
    ForwardRequest,
    ForwardResponse,
    InverseRequest,
    InverseResponse,
    Pose,
)
from .deps import BODY_ERRORS, ERRORS, PROTECTED, ConsoleDep, json_response

router = APIRouter(
    prefix="/api/kinematics", tags=["kinematics"], dependencies=PROTECTED, responses=ERRORS
)
POSE_KEYS = ("x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg")
#: Violations listed in one answer; the flag says when there were more.
MAX_VIOLATIONS = 1000


def _radians(poses: list[Pose]) -> np.ndarray:
    values = np.array(
        [[p.x, p.y, p.z, p.roll_deg, p.pitch_deg, p.yaw_deg] for p in poses], dtype=float
    )
    values[:, 3:] = np.radians(values[:, 3:])
    return values


@router.post("/inverse", response_model=InverseResponse, responses=BODY_ERRORS)
def inverse(body: InverseRequest, console: ConsoleDep) -> Response:
    """Leg lengths and limit violations (stroke, joint cone) of payload or gripper poses."""
    geometry = console.config.geometry
    poses = _radians(body.poses)
    with console.computing():
        if body.frame == "gripper":
            poses = gripper_to_payload(geometry, poses)
        lengths = inverse_kinematics(geometry, poses)
        report = check_limits(geometry, poses)
        violations = report.violations(MAX_VIOLATIONS + 1)
    return json_response(
        InverseResponse,
        {
            "lengths": lengths.tolist(),
            "within_limits": report.within_limits.tolist(),
            "violations": [
                {**v.to_dict(), "message": v.describe(geometry.unit)}
                for v in violations[:MAX_VIOLATIONS]
            ],
            "violations_truncated": len(violations) > MAX_VIOLATIONS,
        },
    )


@router.post("/forward", response_model=ForwardResponse, responses=BODY_ERRORS)
def forward(body: ForwardRequest, console: ConsoleDep) -> Response:
    """Payload poses of leg length sets by Newton–Raphson; unconverged items are null."""
    geometry = console.config.geometry
    initial = None if body.initial is None else _radians([body.initial])[0]
    with console.computing():
        result = forward_kinematics(geometry, np.array(body.lengths, dtype=float), initial=initial)
    converged = result.converged.tolist()
    # Degrees at the edge, converted as arrays: a dict per pose is the only per-item work.
    degrees = result.poses.copy()
    degrees[:, 3:] = np.degrees(degrees[:, 3:])
    rows = degrees.tolist()
    return json_response(
        ForwardResponse,
        {
            "poses": [
                dict(zip(POSE_KEYS, row, strict=True)) if ok else None
                for row, ok in zip(rows, converged, strict=True)
            ],
            "converged": converged,
            "iterations": result.iterations.tolist(),
            "residual": [r if math.isfinite(r) else None for r in result.residual.tolist()],
        },
    )
