"""The FastAPI application factory: routers, error mapping, body limits, the static page.

Every failure the caller can act on has a status and a sentence: 401 (token), 404 (no such
plan or run), 409 (not now: the console's state forbids it), 413 (body too large), 422 (invalid
or infeasible input, naming the field or the leg, limit, value and time). Bodies are
``{"detail": "…", …}`` throughout.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from pathlib import Path
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from stewart_core.errors import ConfigError, ConvergenceError, StewartError, WorkspaceError

from .auth import UNAUTHORIZED, request_authorized, route_protected
from .console import Conflict, Console, NotFound, PlanningError
from .routers import config, control, events, health, kinematics, log, plans, runs, status
from .routers.deps import ERRORS
from .routers.planners import router as planners_router
from .routers.scene import router as scene_router

#: Largest request body accepted (a waypoint CSV of some 50,000 rows fits).
MAX_BODY_BYTES = 4 * 1024 * 1024
WEB_DIR = Path(__file__).resolve().parent.parent / "web"

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


class BodyLimit:
    """Refuse bodies over ``limit`` bytes with 413 before they are read into memory."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.limit):
            await self._refuse(send)
            return
        seen = 0

        async def limited() -> Message:
            # Chunked bodies have no length up front: count, and stop at the limit. Raised
            # inside the route's body read, FastAPI answers it as it stands (413).
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise HTTPException(413, self.message)
            return message

        await self.app(scope, limited, send)

    @property
    def message(self) -> str:
        return f"request body too large: the limit is {self.limit} bytes"

    async def _refuse(self, send: Send) -> None:
        body = json.dumps({"detail": self.message}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


def _location(loc: tuple[Any, ...] | list[Any]) -> str:
    """``("body", "poses", 0, "x")`` → ``poses[0].x``."""
    text = ""
    for part in loc:
        if part in ("body", "query", "path") and not text:
            continue
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "body"


def validation_message(errors: list[dict[str, Any]]) -> str:
    """One readable sentence of pydantic errors: where, and what is wrong."""
    parts = []
    for error in errors[:5]:
        if error.get("type") == "json_invalid":
            reason = (error.get("ctx") or {}).get("error", "")
            parts.append(f"the body is not valid JSON ({reason})" if reason else error["msg"])
            continue
        msg = str(error.get("msg", "invalid"))
        if error.get("type") == "extra_forbidden":
            msg = "unknown field (check its spelling)"
        parts.append(f"{_location(error.get('loc', ()))}: {msg}")
    more = len(errors) - len(parts)
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def _json_safe(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for error in errors[:20]:
        out.append(
            {
                "loc": [str(p) if not isinstance(p, int) else p for p in error.get("loc", ())],
                "msg": str(error.get("msg", "")),
                "type": str(error.get("type", "")),
            }
        )
    return out


def _install_error_handlers(app: FastAPI) -> None:
    def handler(status_code: int) -> Callable[[Request, Exception], Awaitable[JSONResponse]]:
        async def respond(request: Request, exc: Exception) -> JSONResponse:
            body: dict[str, Any] = {"detail": str(exc)}
            info = getattr(exc, "info", None)
            if isinstance(exc, WorkspaceError):
                info = {k: getattr(exc, k) for k in ("leg", "limit", "value", "bound", "time")}
            if info:
                body["info"] = info
            return JSONResponse(body, status_code=status_code)

        return respond

    for exc_type, code in (
        (Conflict, 409),
        (NotFound, 404),
        (PlanningError, 422),
        (ConfigError, 422),
        (WorkspaceError, 422),
        (ConvergenceError, 422),
        (StewartError, 422),
    ):
        app.add_exception_handler(exc_type, handler(code))

    async def invalid(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        # FastAPI reads the body before it runs dependencies: without this check a malformed
        # body would be answered 422 before the missing token is noticed.
        if route_protected(request) and not request_authorized(request):
            return JSONResponse(
                {"detail": UNAUTHORIZED.detail},
                status_code=401,
                headers=UNAUTHORIZED.headers,
            )
        errors = list(exc.errors())
        detail = validation_message(errors)
        kind = request.headers.get("content-type", "")
        if request.method in ("POST", "PUT") and "json" not in kind:
            detail += f" (the body was sent as {kind or 'no content type'}: send JSON with "
            detail += "Content-Type: application/json)"
        return JSONResponse({"detail": detail, "errors": _json_safe(errors)}, status_code=422)

    app.add_exception_handler(RequestValidationError, invalid)

    async def http_error(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, StarletteHTTPException)
        if exc.status_code == 400 and request.method in ("POST", "PUT"):
            # FastAPI's answer to a body it cannot decode at all (not UTF-8, say): for the
            # client it is malformed JSON like any other.
            return JSONResponse(
                {"detail": "the body is not valid JSON (is it UTF-8 text?)"}, status_code=422
            )
        return await http_exception_handler(request, exc)

    app.add_exception_handler(StarletteHTTPException, http_error)


def create_app(
    console: Console,
    token: str,
    *,
    web_dir: Path | None = WEB_DIR,
    max_body_bytes: int = MAX_BODY_BYTES,
    manage_console: bool = True,
) -> FastAPI:
    """The app for one console. With ``manage_console`` the app starts and closes it.

    The interactive docs pages are off (they load from a CDN); the schema is at
    ``/api/openapi.json``.
    """

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if manage_console:
            console.start()
        try:
            yield
        finally:
            if manage_console:
                console.close()

    app = FastAPI(
        title="Stewart-platform operator console",
        version=health.VERSION,
        description=(
            "Plan, validate and execute gripper paths on the Nguyen–Antrazi end-effector. "
            "Lengths are in the configuration's unit; angles in degrees (`_deg`), with the "
            "report's names: roll about z, pitch about y, yaw about x. Every endpoint but "
            "`/api/health` needs `Authorization: Bearer <token>`."
        ),
        openapi_url="/api/openapi.json",
        docs_url=None,
        redoc_url=None,
        lifespan=lifespan,
    )
    app.state.console = console
    app.state.token = token
    _install_error_handlers(app)
    for module in (health, status, control, config, kinematics, plans, runs, log, events):
        app.include_router(module.router)
    # The page's helpers: the planners' parameters for its editor, the 3D scene's port.
    app.include_router(planners_router, responses=ERRORS)
    app.include_router(scene_router, responses=ERRORS)
    if web_dir is not None and web_dir.is_dir():
        # Last: the page and its assets at "/" (no token; the page asks for it).
        app.mount("/", StaticFiles(directory=web_dir, html=True, check_dir=False), name="web")
    app.add_middleware(BodyLimit, limit=max_body_bytes)
    return app
