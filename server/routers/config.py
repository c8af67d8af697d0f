"""``GET/PUT /api/config``: the console TOML as JSON, validated exactly as the file is."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ..config import ConsoleConfig
from ..schemas import ConfigBody, ConfigOut, ErrorOut
from .deps import BODY_ERRORS, ERRORS, PROTECTED, ConsoleDep

router = APIRouter(prefix="/api", tags=["config"], dependencies=PROTECTED, responses=ERRORS)


@router.get("/config", response_model=ConfigOut)
def get_config(console: ConsoleDep) -> dict[str, Any]:
    return console.config.to_dict()


@router.put(
    "/config",
    response_model=ConfigOut,
    responses={**BODY_ERRORS, 409: {"model": ErrorOut, "description": "something is moving"}},
)
def put_config(body: ConfigBody, console: ConsoleDep) -> dict[str, Any]:
    """Replace the configuration (missing fields take defaults); refused while anything moves.

    The worker restarts with it, so the platform must be homed again afterwards.
    """
    config = ConsoleConfig.from_dict(body.model_dump(exclude_none=True))
    console.set_config(config)
    return config.to_dict()
