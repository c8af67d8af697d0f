"""A real ``stewart serve`` process for the API tests: start, talk, wait on events, stop by pid.

The server runs with a temp database, a fixed token, a free port and the emulator time-scaled,
so every test sees the whole system (server, worker process, emulator process) as an operator
would. Waiting is always on a condition with a deadline, never on a bare sleep.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest
from websockets.sync.client import ClientConnection, connect

ROOT = Path(__file__).resolve().parent.parent
TOKEN = "test-token-0123456789abcdef"
URL_LINE = re.compile(r"open (http://\S+)/\?token=(\S+)")


class ServerProcess:
    """One ``stewart serve`` subprocess and the pids it started (worker, emulator)."""

    def __init__(
        self,
        workdir: Path,
        *,
        token: str | None = TOKEN,
        time_scale: float = 20.0,
        db: Path | None = None,
        extra_args: tuple[str, ...] = (),
        env: dict[str, str] | None = None,
        home_mode: str = "switches",
    ) -> None:
        self.workdir = workdir
        self.home_mode = home_mode
        self.token = token
        self.time_scale = time_scale
        self.db = db or workdir / "console.sqlite3"
        self.extra_args = extra_args
        self.env = env
        self.process: subprocess.Popen[str] | None = None
        self.base_url = ""
        self.printed_token = ""
        self.output: list[str] = []
        self.children: set[int] = set()
        self._stderr: Any = None
        self._ready = threading.Event()
        self._reader: threading.Thread | None = None

    def command(self) -> list[str]:
        args = [sys.executable, "-m", "server.cli", "serve", "--port", "0", "--no-scene"]
        args += ["--db", str(self.db), "--time-scale", repr(self.time_scale)]
        if self.token is not None:
            args += ["--token", self.token]
        return args + list(self.extra_args)

    def start(self, timeout: float = 60.0) -> ServerProcess:
        env = {**os.environ, **(self.env or {})}
        env.pop(
            "STEWART_TOKEN", None
        ) if self.env is None or "STEWART_TOKEN" not in self.env else None
        self._stderr = open(self.workdir / "serve.stderr", "a")  # noqa: SIM115 - closed in stop()
        self.process = subprocess.Popen(
            self.command(),
            cwd=ROOT,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
        )
        self._ready.clear()
        self._reader = threading.Thread(target=self._read_stdout, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + timeout
        while not self._ready.wait(0.1):
            if self.process.poll() is not None and not self._ready.is_set():
                raise RuntimeError(
                    f"stewart serve exited with {self.process.returncode}: "
                    f"{self.stderr_text()[-2000:]}"
                )
            if time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(f"stewart serve did not print its URL in {timeout} s")
        return self

    def _read_stdout(self) -> None:
        """Collect stdout; the ready event fires at the line with the URL."""
        assert self.process is not None and self.process.stdout is not None
        for line in self.process.stdout:
            self.output.append(line)
            match = URL_LINE.search(line)
            if match and not self._ready.is_set():
                self.base_url, self.printed_token = match.group(1), match.group(2)
                self._ready.set()

    def stderr_text(self) -> str:
        path = self.workdir / "serve.stderr"
        return path.read_text() if path.exists() else ""

    # -- talking ----------------------------------------------------------------------------

    def client(self, token: str | None = None, timeout: float = 10.0) -> httpx.Client:
        token = self.token if token is None else token
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)

    def events(self, token: str | None = None, timeout: float = 10.0) -> ClientConnection:
        token = self.token if token is None else token
        url = self.base_url.replace("http://", "ws://") + f"/api/events?token={token}"
        return connect(url, open_timeout=timeout, close_timeout=2)

    def status(self) -> dict[str, Any]:
        with self.client() as c:
            response = c.get("/api/status")
        response.raise_for_status()
        data: dict[str, Any] = response.json()
        self._remember_children(data)
        return data

    def _remember_children(self, status: dict[str, Any]) -> None:
        pid = (status.get("worker") or {}).get("pid")
        if pid:
            self.children.add(int(pid))
        emulator = (status.get("line") or {}).get("emulator_pid")
        if emulator:
            self.children.add(int(emulator))

    def wait_status(
        self,
        predicate: Callable[[dict[str, Any]], bool],
        timeout: float = 30.0,
        *,
        fail: Callable[[dict[str, Any]], bool] | None = None,
    ) -> dict[str, Any]:
        """Follow the event stream until the status satisfies ``predicate``.

        ``fail``: a status that means the wait is hopeless (raises at once with it).
        """

        def done(status: dict[str, Any]) -> bool:
            if predicate(status):
                return True
            if fail is not None and fail(status):
                raise AssertionError(f"gave up waiting: {status['state']}: {status['fault']}")
            return False

        status = self.status()
        if done(status):
            return status
        deadline = time.monotonic() + timeout
        with self.events() as ws:
            for message in iter_events(ws, deadline):
                if message.get("type") == "state":
                    status = {k: v for k, v in message.items() if k != "type"}
                    self._remember_children(status)
                    if done(status):
                        return status
        raise TimeoutError(f"status never matched within {timeout} s; last: {status}")

    def ready(self, timeout: float = 60.0) -> dict[str, Any]:
        """Wait until the worker is connected (any state but disconnected)."""
        return self.wait_status(lambda s: s["worker"]["state"] != "disconnected", timeout)

    def homed(self, timeout: float = 60.0) -> dict[str, Any]:
        """Connected, reset if needed, homed: state idle."""
        self.ready(timeout)
        with self.client() as c:
            status = c.get("/api/status").json()
            if status["state"] in ("fault", "estopped"):
                c.post("/api/reset").raise_for_status()
                status = self.wait_status(
                    lambda s: s["state"] not in ("fault", "estopped"), timeout
                )
            if status["state"] == "idle":
                return status
            c.post("/api/home", json={"mode": self.home_mode}).raise_for_status()
        return self.wait_status(
            lambda s: s["state"] == "idle", timeout, fail=lambda s: s["fault"] is not None
        )

    # -- stopping ---------------------------------------------------------------------------

    def kill(self) -> None:
        """SIGKILL the server only (its children are left as a crash leaves them)."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(10)

    def stop(self, timeout: float = 20.0) -> int | None:
        """SIGTERM, wait, then SIGKILL; then every child pid we saw that is still alive."""
        code = None
        if self.process is not None:
            if self.process.poll() is None:
                self.process.send_signal(signal.SIGTERM)
                try:
                    self.process.wait(timeout)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait(10)
            code = self.process.returncode
            if self._reader is not None:
                self._reader.join(5)
        for pid in sorted(self.children):
            kill_pid(pid)
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        return code


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie still answers kill(0); it is dead for our purposes.
    with contextlib.suppress(OSError):
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
        return state != "Z"
    return True


def kill_pid(pid: int, timeout: float = 5.0) -> None:
    """SIGTERM a pid we started, then SIGKILL if it is still there after ``timeout``."""
    if not pid_alive(pid):
        return
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout
    while pid_alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)  # waiting for a process to exit: no event to wait on
    if pid_alive(pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def iter_events(ws: ClientConnection, deadline: float) -> Iterator[dict[str, Any]]:
    """Messages from the event websocket until ``deadline`` (monotonic)."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return
        try:
            text = ws.recv(timeout=left)
        except TimeoutError:
            return
        yield json.loads(text)


def execute_and_follow(
    server: ServerProcess, plan_id: int, timeout: float = 90.0
) -> tuple[dict[str, Any], list[tuple[float, dict[str, Any]]]]:
    """Subscribe, execute ``plan_id``, follow its run to the end.

    Returns the final run message and every message with the monotonic time it arrived.
    """
    deadline = time.monotonic() + timeout
    seen: list[tuple[float, dict[str, Any]]] = []
    with server.events() as ws:
        ws.recv(timeout=10)  # the opening state: subscribed from here on
        with server.client() as c:
            response = c.post(f"/api/plans/{plan_id}/execute")
        assert response.status_code == 202, response.text
        run_id = response.json()["id"]
        for message in iter_events(ws, deadline):
            seen.append((time.monotonic(), message))
            run = message.get("run") if message.get("type") == "run" else None
            if run and run["id"] == run_id and run["state"] not in ("running", "stopping"):
                return run, seen
    raise TimeoutError(f"run {run_id} did not end within {timeout} s")


def follow_run(
    server: ServerProcess, run_id: int, timeout: float = 60.0
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Follow a run on the websocket to its end: the final run message and every message."""
    deadline = time.monotonic() + timeout
    seen: list[dict[str, Any]] = []
    with server.events() as ws:
        # The run may have ended before we subscribed: the stored record says so.
        with server.client() as c:
            run = c.get(f"/api/runs/{run_id}").json()
        if run["state"] not in ("running", "stopping"):
            return run, seen
        for message in iter_events(ws, deadline):
            seen.append(message)
            run = message.get("run") if message.get("type") == "run" else None
            if run and run["id"] == run_id and run["state"] not in ("running", "stopping"):
                return run, seen
    raise TimeoutError(f"run {run_id} did not end within {timeout} s")


class RawConnection:
    """One keep-alive HTTP/1.1 connection spoken by hand: a load generator light enough that
    the server, not the client, is what gets measured (httpx's async pool is not)."""

    def __init__(self, base_url: str, token: str = TOKEN) -> None:
        parts = urlsplit(base_url)
        self.host, self.port = parts.hostname or "127.0.0.1", int(parts.port or 80)
        self.token = token
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def __aenter__(self) -> RawConnection:
        self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self.writer is not None:
            self.writer.close()
            with contextlib.suppress(ConnectionError):
                await self.writer.wait_closed()

    async def request(self, method: str, path: str, body: bytes = b"") -> tuple[int, bytes]:
        """Status code and body of one request (``body`` is sent as JSON)."""
        assert self.reader is not None and self.writer is not None
        self.writer.write(
            f"{method} {path} HTTP/1.1\r\nHost: {self.host}\r\n"
            f"Authorization: Bearer {self.token}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n".encode()
            + body
        )
        await self.writer.drain()
        head = await self.reader.readuntil(b"\r\n\r\n")
        lines = head.decode("latin-1").split("\r\n")
        status = int(lines[0].split()[1])
        length = next(
            int(v)
            for k, _, v in (h.partition(":") for h in lines[1:])
            if k.lower() == "content-length"
        )
        return status, await self.reader.readexactly(length)


async def poll_status(base_url: str, until: float, latencies: list[float]) -> None:
    """Poll GET /api/status back to back on one connection until ``until`` (monotonic)."""
    async with RawConnection(base_url) as connection:
        while time.monotonic() < until:
            started = time.perf_counter()
            status, _ = await connection.request("GET", "/api/status")
            latencies.append(time.perf_counter() - started)
            assert status == 200


async def press_estop(
    base_url: str, count: int, gap: float
) -> tuple[list[float], list[dict[str, Any]]]:
    """POST /api/estop ``count`` times, ``gap`` seconds apart: latencies and answers."""
    latencies: list[float] = []
    answers: list[dict[str, Any]] = []
    async with RawConnection(base_url) as connection:
        for _ in range(count):
            started = time.perf_counter()
            status, body = await connection.request("POST", "/api/estop")
            latencies.append(time.perf_counter() - started)
            assert status == 200
            answers.append(json.loads(body))
            await asyncio.sleep(gap)  # spaced presses, each meeting the load afresh
    return latencies, answers


def server_fixture(name: str, **options: Any) -> Any:
    """A module-scoped fixture: one ``stewart serve`` for the module's tests, stopped after."""

    @pytest.fixture(scope="module")
    def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
        process = ServerProcess(tmp_path_factory.mktemp(name), **options).start()
        try:
            yield process
        finally:
            process.stop()

    return server
