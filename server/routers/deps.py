"""Shared dependencies: the console, the configuration, and the two ways of giving the token."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.responses import Response
from pydantic import BaseModel

from ..auth import require_token, require_token_or_query
from ..console import Console
from ..schemas import ErrorOut


def json_response(model: type[BaseModel], content: Any, status_code: int = 200) -> Response:
    """A large answer validated against its model and serialised by pydantic's own encoder.

    FastAPI would validate, then encode with the standard library: three times slower on a
    1,000-pose or 2,000-point answer. NaN and infinity are refused by the models as there.
    """
    text = model.model_validate(content).model_dump_json()
    return Response(text, status_code=status_code, media_type="application/json")


async def get_console(request: Request) -> Console:
    """``async`` so that resolving it needs no thread-pool hop (see ``require_token``)."""
    console: Console = request.app.state.console
    return console


ConsoleDep = Annotated[Console, Depends(get_console)]
#: For routers whose every route needs the Bearer token.
PROTECTED = [Depends(require_token)]
#: For downloads a page links to (``?token=`` allowed).
PROTECTED_LINK = [Depends(require_token_or_query)]

#: Answers every protected route may give, documented so clients (and schema checks) know them.
ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut, "description": "missing or wrong token"},
    422: {"model": ErrorOut, "description": "invalid input: the message names the field"},
}
#: Routes with a body may also be refused for its size.
BODY_ERRORS: dict[int | str, dict[str, Any]] = {
    **ERRORS,
    413: {"model": ErrorOut, "description": "request body too large"},
}
