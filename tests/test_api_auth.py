"""Access control against a real ``stewart serve``: 401 everywhere without the token, nothing
done; the token's sources; the refusal to serve beyond loopback with a generated token."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest
from api_harness import ROOT, TOKEN, ServerProcess, server_fixture
from websockets.exceptions import InvalidStatus

from server.auth import MIN_TOKEN_LENGTH, is_loopback, resolve_token

pytestmark = pytest.mark.integration


server = server_fixture("auth")


def _operations(schema: dict[str, Any]) -> list[tuple[str, str]]:
    out = []
    for path, item in schema["paths"].items():
        for method in item:
            if path != "/api/health":
                out.append(
                    (method.upper(), path.replace("{plan_id}", "1").replace("{run_id}", "1"))
                )
    return out


def test_every_protected_endpoint_answers_401_and_does_nothing(server: ServerProcess) -> None:
    with server.client() as authorized:
        schema = authorized.get("/api/openapi.json").json()
        config_before = authorized.get("/api/config").json()
    operations = _operations(schema)
    # Every resource's routes are in the schema (a router left out would escape this test).
    paths = {p for _, p in operations}
    for expected in ("/api/status", "/api/estop", "/api/plans", "/api/runs/1", "/api/config"):
        assert expected in paths
    bodies: list[Any] = [None, {}, "{not json", {"case": "circle"}]
    with httpx.Client(base_url=server.base_url, timeout=10) as anonymous:
        for method, path in operations:
            for headers in (
                {},
                {"Authorization": "Bearer wrong-token-0123456789"},
                {"Authorization": f"Basic {TOKEN}"},
            ):
                for body in bodies if method in ("POST", "PUT") else [None]:
                    kwargs: dict[str, Any] = {"headers": dict(headers)}
                    if isinstance(body, str):
                        kwargs["content"] = body
                        kwargs["headers"]["Content-Type"] = "application/json"
                    elif body is not None:
                        kwargs["json"] = body
                    response = anonymous.request(method, path, **kwargs)
                    assert response.status_code == 401, (method, path, headers, body)
                    assert response.headers["www-authenticate"] == "Bearer"
                    assert "token" in response.json()["detail"]
    with server.client() as authorized:
        after = authorized.get("/api/status").json()
        assert authorized.get("/api/plans").json() == []
        assert authorized.get("/api/runs").json() == []
        assert authorized.get("/api/config").json() == config_before
        actions = [line["text"] for line in authorized.get("/api/log?kind=action").json()]
    assert after["state"] != "estopped" and after["run"] is None and after["activity"] is None
    assert not any("stop" in text or "home" in text for text in actions)


def test_the_token_in_the_query_is_only_for_links_and_the_websocket(server: ServerProcess) -> None:
    with httpx.Client(base_url=server.base_url, timeout=10) as anonymous:
        assert anonymous.get(f"/api/status?token={TOKEN}").status_code == 401
        # A download link: the token passes, the run does not exist.
        response = anonymous.get(f"/api/runs/999/samples.csv?token={TOKEN}")
        assert response.status_code == 404
        assert anonymous.get("/api/runs/999/samples.csv?token=nope").status_code == 401
        assert anonymous.get("/api/health").json()["status"] == "ok"
        assert anonymous.get("/").status_code != 401
    with server.events() as ws:
        first = ws.recv(timeout=10)
    assert '"type":"state"' in first.replace(" ", "")


def test_the_websocket_refuses_a_missing_or_wrong_token(server: ServerProcess) -> None:
    for token in ("", "wrong-token-0123456789"):
        with pytest.raises(InvalidStatus) as refused, server.events(token=token):
            pass
        assert refused.value.response.status_code == 401


def test_printed_url_carries_the_token(server: ServerProcess) -> None:
    assert server.printed_token == TOKEN
    assert server.base_url.startswith("http://127.0.0.1:")


def test_a_generated_token_is_stored_owner_only_and_reused(tmp_path: Path) -> None:
    env = {"XDG_CONFIG_HOME": str(tmp_path / "config")}
    first = ServerProcess(tmp_path, token=None, env=env).start()
    try:
        token_file = tmp_path / "config" / "stewart" / "token"
        assert token_file.stat().st_mode & 0o777 == 0o600
        assert token_file.read_text().strip() == first.printed_token
        assert len(first.printed_token) >= MIN_TOKEN_LENGTH
        with first.client(token=first.printed_token) as c:
            assert c.get("/api/status").status_code == 200
    finally:
        first.stop()
    second = ServerProcess(tmp_path, token=None, env={**env, "STEWART_TOKEN": ""}).start()
    try:
        assert second.printed_token == first.printed_token
    finally:
        second.stop()


def test_the_environment_variable_gives_the_token(tmp_path: Path) -> None:
    token = "from-the-environment-42424242"
    server = ServerProcess(tmp_path, token=None, env={"STEWART_TOKEN": token}).start()
    try:
        assert server.printed_token == token
        with server.client(token=token) as c:
            assert c.get("/api/status").status_code == 200
    finally:
        server.stop()


def _serve(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    full_env = {k: v for k, v in os.environ.items() if k != "STEWART_TOKEN"}
    full_env.update(env)
    return subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--no-scene", *args],
        cwd=ROOT,
        env=full_env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_binding_beyond_loopback_needs_a_configured_token(tmp_path: Path) -> None:
    env = {"XDG_CONFIG_HOME": str(tmp_path / "config")}
    db = ["--db", str(tmp_path / "db.sqlite3"), "--port", "0"]
    result = _serve(["--host", "0.0.0.0", *db], env)
    assert result.returncode == 2
    assert "refusing to bind '0.0.0.0'" in result.stderr
    assert "--token" in result.stderr and "STEWART_TOKEN" in result.stderr
    assert result.stdout == ""


def test_token_sources_and_checks(tmp_path: Path) -> None:
    assert resolve_token("x" * 20, env={}).origin == "option"
    assert resolve_token(None, env={"STEWART_TOKEN": "y" * 20}).token == "y" * 20
    with pytest.raises(ValueError, match="shorter than"):
        resolve_token("short", env={})
    path = tmp_path / "token"
    generated = resolve_token(None, env={}, path=path)
    assert generated.origin == "generated" and not generated.configured
    assert resolve_token(None, env={}, path=path).token == generated.token
    path.chmod(0o644)
    with pytest.raises(ValueError, match="readable by others"):
        resolve_token(None, env={}, path=path)


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("::1", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("192.0.2.10", False),
        ("", False),
    ],
)
def test_loopback_addresses(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback
