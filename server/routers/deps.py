"""Shared dependencies: the console, the configuration, and the two ways of giving the token."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from ..auth import require_token, require_token_or_query
from ..console import Console


def get_console(request: Request) -> Console:
    console: Console = request.app.state.console
    return console


ConsoleDep = Annotated[Console, Depends(get_console)]
#: For routers whose every route needs the Bearer token.
PROTECTED = [Depends(require_token)]
#: For downloads a page links to (``?token=`` allowed).
PROTECTED_LINK = [Depends(require_token_or_query)]
