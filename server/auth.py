"""The operator's token: where it comes from, and the check every protected endpoint makes.

Precedence: ``--token``, then the ``STEWART_TOKEN`` environment variable, then the token file
(``$XDG_CONFIG_HOME/stewart/token``, default ``~/.config/stewart/token``), generated on first
start with owner-only permissions. It travels as ``Authorization: Bearer <token>``; the page,
the websocket and download links may pass ``?token=`` instead (a browser cannot set headers on
those).
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket, status
from fastapi.security import APIKeyQuery, HTTPAuthorizationCredentials, HTTPBearer

ENV_VAR = "STEWART_TOKEN"
#: Shortest token accepted from the command line or the environment.
MIN_TOKEN_LENGTH = 16


@dataclass(frozen=True)
class TokenSource:
    """The token and where it came from: ``"option"``, ``"env"``, ``"file"`` or ``"generated"``."""

    token: str
    origin: str
    path: Path | None = None

    @property
    def configured(self) -> bool:
        """Given explicitly by the operator (not merely generated for loopback use)."""
        return self.origin in ("option", "env")


def default_token_path() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "stewart" / "token"


def _check_token_text(token: str, where: str) -> str:
    token = token.strip()
    if len(token) < MIN_TOKEN_LENGTH:
        raise ValueError(f"the token from {where} is shorter than {MIN_TOKEN_LENGTH} characters")
    if any(c.isspace() or not c.isprintable() for c in token):
        raise ValueError(f"the token from {where} must be printable, without spaces")
    return token


def resolve_token(
    option: str | None, *, env: dict[str, str] | None = None, path: Path | None = None
) -> TokenSource:
    """Find or create the token (see the module docstring for the order)."""
    environ = os.environ if env is None else env
    if option:
        return TokenSource(_check_token_text(option, "--token"), "option")
    if environ.get(ENV_VAR):
        return TokenSource(_check_token_text(environ[ENV_VAR], ENV_VAR), "env")
    path = path or default_token_path()
    if path.exists():
        mode = path.stat().st_mode & 0o777
        if mode & 0o077:
            raise ValueError(
                f"{path} is readable by others (mode {mode:o}); run `chmod 600 {path}`"
            )
        return TokenSource(_check_token_text(path.read_text(), str(path)), "file", path)
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    token = secrets.token_urlsafe(24)
    # O_EXCL: never overwrite a token another process wrote a moment ago.
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(token + "\n")
    return TokenSource(token, "generated", path)


def is_loopback(host: str) -> bool:
    """True when ``host`` only ever resolves to loopback addresses."""
    if host == "localhost":
        return True
    if not host:
        return False
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


def check_bind(host: str, token: TokenSource) -> None:
    """Refuse to serve beyond this machine with a token the operator never chose."""
    if not is_loopback(host) and not token.configured:
        raise ValueError(
            f"refusing to bind {host!r} (not a loopback address) without a configured token: "
            f"pass --token TOKEN or set {ENV_VAR} (the generated token is for loopback only)"
        )


def _bearer(header: str | None) -> str | None:
    if not header:
        return None
    scheme, _, value = header.partition(" ")
    return value.strip() if scheme.lower() == "bearer" else None


def token_matches(expected: str, given: str | None) -> bool:
    """Constant-time comparison, so response timing reveals nothing about the token."""
    if given is None:
        return False
    return hmac.compare_digest(expected.encode(), given.encode())


UNAUTHORIZED = HTTPException(
    status_code=status.HTTP_401_UNAUTHORIZED,
    detail="missing or wrong token: send 'Authorization: Bearer <token>' "
    "(the token is printed by `stewart serve` in the URL it shows)",
    headers={"WWW-Authenticate": "Bearer"},
)


#: Declared so the OpenAPI schema tells clients how to authenticate.
bearer_scheme = HTTPBearer(auto_error=False, description="the token `stewart serve` prints")
query_scheme = APIKeyQuery(name="token", auto_error=False, description="for links and the page")


async def require_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> None:
    """Dependency of every protected route: Bearer header only.

    ``async`` although it never waits: FastAPI runs a plain function in its thread pool, so
    the emergency stop would queue behind whatever fills the pool.
    """
    given = None if credentials is None else credentials.credentials
    if not token_matches(request.app.state.token, given):
        raise UNAUTHORIZED


async def require_token_or_query(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
    token: Annotated[str | None, Depends(query_scheme)],
) -> None:
    """For downloads a page links to: Bearer header or ``?token=``."""
    given = credentials.credentials if credentials is not None else token
    if not token_matches(request.app.state.token, given):
        raise UNAUTHORIZED


def request_authorized(request: Request) -> bool:
    """The check of :func:`require_token_or_query`, for code outside the dependency system."""
    given = _bearer(request.headers.get("authorization")) or request.query_params.get("token")
    return token_matches(request.app.state.token, given)


def route_protected(request: Request) -> bool:
    """Whether the matched route depends on one of the token checks."""
    route = request.scope.get("route")
    dependant = getattr(route, "dependant", None)
    if dependant is None:
        return False
    calls = {d.call for d in dependant.dependencies}
    return bool(calls & {require_token, require_token_or_query})


def websocket_authorized(websocket: WebSocket) -> bool:
    given = _bearer(websocket.headers.get("authorization")) or websocket.query_params.get("token")
    return token_matches(websocket.app.state.token, given)
