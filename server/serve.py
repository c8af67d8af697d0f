"""``stewart serve``: the emulator (unless a serial port is given), the worker, the app.

Process wiring only. The line — a real port, or the emulator's pseudo-terminal — belongs to
:class:`LineBackend`, which starts workers on it (docs/worker.md) and keeps the emulator
running with the console's configuration. The console supervises the workers; the app serves
HTTP under uvicorn on a socket bound here, so the printed URL has the real port even for
``--port 0``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .config import BAUD_RATES, ConsoleConfig

if TYPE_CHECKING:  # the CLI imports this module for its parser: keep that import light
    from .console import SceneSink, WorkerLike
    from .store import Store

log = logging.getLogger("stewart.serve")

#: Seconds the emulator may take to print its ready line.
EMULATOR_START_TIMEOUT_S = 15.0


def default_db_path() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "stewart" / "console.sqlite3"


class LineBackend:
    """Starts serial workers on the line; with no port, first an emulator on a pty.

    The emulator is restarted when it has died or when the configuration it models (geometry,
    indexer, baud) changed. It holds the read end of a pipe whose write end only this process
    has: however this process ends (even by SIGKILL), the emulator sees the pipe close and exits.
    """

    def __init__(
        self,
        *,
        serial_port: str | None,
        time_scale: float = 1.0,
        run_dir: Path | None = None,
        emulator_args: list[str] | None = None,
    ) -> None:
        self.serial_port = serial_port
        self.time_scale = time_scale
        self.run_dir = run_dir or Path(tempfile.mkdtemp(prefix="stewart-"))
        self.emulator_args = emulator_args or []
        self._emulator: subprocess.Popen[str] | None = None
        self._emulator_config: str | None = None
        self._lifeline: int | None = None  # the pipe's write end
        self.link: str | None = None
        self.control: str | None = None

    @property
    def uses_emulator(self) -> bool:
        return not self.serial_port

    def start_worker(self, config: ConsoleConfig) -> WorkerLike:
        from .worker import WorkerHandle

        port = self.serial_port or self._ensure_emulator(config)
        # Time runs faster only in the emulator; real indexers keep real time.
        scale = self.time_scale if self.uses_emulator else 1.0
        handle = WorkerHandle(config, port, time_scale=scale)
        handle.start()
        return handle

    def describe(self) -> dict[str, Any]:
        emulator = self._emulator
        return {
            "port": self.serial_port or self.link,
            "emulator": self.uses_emulator,
            "emulator_pid": None
            if emulator is None or emulator.poll() is not None
            else emulator.pid,
            "control": self.control,
            "time_scale": self.time_scale,
        }

    def _ensure_emulator(self, config: ConsoleConfig) -> str:
        toml = config.to_toml()
        running = self._emulator is not None and self._emulator.poll() is None
        if running and toml == self._emulator_config and self.link:
            return self.link
        self._stop_emulator()
        config_path = self.run_dir / "emulator.toml"
        config_path.write_text(toml)
        link = self.run_dir / "link"
        control = self.run_dir / "control.sock"
        command = [
            sys.executable,
            "-m",
            "server.cli",
            "emulator",
            "--link",
            str(link),
            "--control",
            str(control),
            "--config",
            str(config_path),
            "--baud",
            str(config.serial.baud),
            "--time-scale",
            repr(self.time_scale),
            *self.emulator_args,
        ]
        # Both ends are close-on-exec: only the emulator inherits the read end, only this
        # process holds the write end.
        lifeline_read, self._lifeline = os.pipe()
        try:
            process = subprocess.Popen(
                [*command, "--lifeline", str(lifeline_read)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                text=True,
                pass_fds=(lifeline_read,),
            )
        finally:
            os.close(lifeline_read)
        ready = _read_ready_line(process, EMULATOR_START_TIMEOUT_S)
        self._emulator = process
        self._emulator_config = toml
        self.link = str(ready.get("link", link))
        self.control = str(ready.get("control", control))
        log.info("emulator pid %d on %s", process.pid, self.link)
        return self.link

    def _stop_emulator(self) -> None:
        process, self._emulator = self._emulator, None
        lifeline, self._lifeline = self._lifeline, None
        if lifeline is not None:
            os.close(lifeline)
        if process is None:
            return
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(5.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(5.0)
        if process.stdout is not None:
            process.stdout.close()

    def close(self) -> None:
        self._stop_emulator()


def _read_ready_line(process: subprocess.Popen[str], timeout: float) -> dict[str, Any]:
    """The emulator's one JSON line on stdout, within ``timeout`` seconds."""
    assert process.stdout is not None
    selector = selectors.DefaultSelector()
    selector.register(process.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not selector.select(left):
                break
            line = process.stdout.readline()
            if not line:
                break
            with contextlib.suppress(json.JSONDecodeError):
                data = json.loads(line)
                if isinstance(data, dict) and "link" in data:
                    return data
    finally:
        selector.close()
    code = process.poll()
    if code is None:
        process.kill()
        process.wait(5.0)
    if code is None:
        raise RuntimeError(f"the emulator was not ready within {timeout:.0f} s")
    raise RuntimeError(f"the emulator exited with code {code} before it was ready")


def _load_config(args: argparse.Namespace, store: Store) -> ConsoleConfig:
    """--config FILE wins; else what PUT /api/config stored last; else the defaults."""
    if args.config:
        config = ConsoleConfig.from_toml(args.config)
    else:
        stored = store.get_setting("config")
        config = ConsoleConfig.from_dict(stored) if stored else ConsoleConfig()
    if args.baud is not None:
        config = dataclasses.replace(
            config, serial=dataclasses.replace(config.serial, baud=args.baud)
        )
    return config


def _make_scene(args: argparse.Namespace, config: ConsoleConfig) -> SceneSink | None:
    """The 3D scene, if ``server/scene.py`` provides ``create_scene``; the console runs without."""
    if args.no_scene:
        return None
    try:
        from . import scene
    except ImportError:
        return None
    factory = getattr(scene, "create_scene", None)
    if factory is None:
        return None
    try:
        sink: SceneSink = factory(config, host=args.host, port=args.viser_port)
    except Exception as exc:
        log.error("the 3D scene did not start (%s); continuing without it", exc)
        return None
    return sink


def _url(host: str, port: int, token: str) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/?token={token}"


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from stewart_core.errors import ConfigError

    from .app import create_app
    from .auth import check_bind, resolve_token
    from .console import Console
    from .planning import CorePlanning
    from .store import Store

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING)
    token = resolve_token(args.token)
    check_bind(args.host, token)
    if args.serial and args.emulator:
        raise ValueError("give --serial PATH or --emulator, not both")
    store = Store(args.db or default_db_path())
    try:
        config = _load_config(args, store)
    except ConfigError:
        store.close()
        raise
    port = None if args.emulator else (args.serial or config.serial.port or None)
    backend = LineBackend(serial_port=port, time_scale=args.time_scale)
    console = Console(config, store, backend, CorePlanning(), scene=_make_scene(args, config))
    app = create_app(console, token.token)

    family = socket.AF_INET6 if ":" in args.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((args.host, args.port))
    except OSError as exc:
        sock.close()
        store.close()
        raise ValueError(f"cannot listen on {args.host}:{args.port}: {exc.strerror}") from None
    bound_port = sock.getsockname()[1]

    class Server(uvicorn.Server):
        async def startup(self, sockets: list[socket.socket] | None = None) -> None:
            await super().startup(sockets)
            # Printed once listening, as Jupyter does: the URL to open, token included.
            where = "the emulator" if backend.uses_emulator else backend.serial_port
            print(f"Stewart console on {where}; open {_url(args.host, bound_port, token.token)}")
            if token.origin == "generated":
                print(f"A new token was stored in {token.path}")
            sys.stdout.flush()

    server = Server(
        uvicorn.Config(
            app,
            log_level="info" if args.verbose else "warning",
            access_log=args.verbose,
            lifespan="on",
            ws="websockets-sansio",
            timeout_graceful_shutdown=5,
        )
    )
    # Once shut down, uvicorn raises the signal that stopped it again. SIGINT then ends in
    # KeyboardInterrupt; SIGTERM's default action would kill this process on the spot, before
    # the emulator is stopped, the store closed and the worker's queue released.
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        server.run(sockets=[sock])
    finally:
        signal.signal(signal.SIGTERM, previous)
        backend.close()
        store.close()
    return 0


def _exit_on_sigterm(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)


def _scale(text: str) -> float:
    value = float(text)
    if not 0.01 <= value <= 1000.0:
        raise argparse.ArgumentTypeError("--time-scale must be between 0.01 and 1000")
    return value


def register_serve_command(sub: Any) -> None:
    """Add ``stewart serve`` to the CLI's sub-command parsers."""
    serve = sub.add_parser(
        "serve",
        help="run the console: HTTP API and page, serial worker, emulator (no --serial)",
    )
    serve.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8000, help="HTTP port (0: any free port)")
    serve.add_argument("--viser-port", type=int, default=8080, help="the 3D scene's port")
    serve.add_argument("--no-scene", action="store_true", help="do not start the 3D scene")
    line = serve.add_mutually_exclusive_group()
    line.add_argument("--serial", metavar="PATH", help="the indexers' serial port")
    line.add_argument("--emulator", action="store_true", help="use the emulator (the default)")
    serve.add_argument("--baud", type=int, choices=BAUD_RATES, help="overrides serial.baud")
    serve.add_argument(
        "--time-scale",
        type=_scale,
        default=1.0,
        metavar="K",
        help="emulated time runs K× faster (tests)",
    )
    serve.add_argument("--config", metavar="FILE.toml")
    serve.add_argument(
        "--db", metavar="FILE", help=f"history database (default {default_db_path()})"
    )
    serve.add_argument("--token", help="access token (else $STEWART_TOKEN, else stored/generated)")
    serve.add_argument("--verbose", action="store_true", help="log requests and worker events")
    serve.set_defaults(func=cmd_serve)
