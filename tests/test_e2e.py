"""End to end in a real browser: the operator's page against a real ``stewart serve``.

Debian's Chromium (``/usr/bin/chromium``, installed by ``make browser``) driven by Playwright
opens the printed URL with its token. The server runs the real serial worker on the emulator,
its time scaled so a run takes seconds. The test plans a circle of radius 1.2 in from the editor
(after a refusal shown at the field), executes it to 100 %, finds it in the history with its
errors, checks the 3D scene through ``GET /api/scene`` (figures read back from the viser
handles; the page's iframe is a connected viser client), then starts the report's spiral and
presses E-STOP mid-run: the page shows ``estopped`` and the emulator's own state shows every
motor at rest and staying there. Screenshots go to ``docs/screenshots/`` for the README.

Every wait is on page or server state with a timeout; every process started is ended by pid.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ROOT = Path(__file__).resolve().parent.parent
SCREENSHOTS = ROOT / "docs" / "screenshots"
TOKEN = "e2e-token-0123456789abcdef"
#: Emulated time runs this many times faster than wall time.
TIME_SCALE = 1.0
VIEWPORT = {"width": 1440, "height": 900}
#: The report's circle in continuous mode needs more of the line than 9600 baud gives (at
#: 9600 the line itself is the bound, issue 3); the planners' own figures use 38400 for it.
BAUD = 38400


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def read_url(process: subprocess.Popen[str], timeout: float) -> str:
    """The URL ``stewart serve`` prints once it listens."""
    assert process.stdout is not None
    selector = selectors.DefaultSelector()
    selector.register(process.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    seen = []
    try:
        while time.monotonic() < deadline:
            if not selector.select(deadline - time.monotonic()):
                break
            line = process.stdout.readline()
            if not line:
                break
            seen.append(line)
            match = re.search(r"open (http://\S+)", line)
            if match:
                return match.group(1)
    finally:
        selector.close()
    raise AssertionError(f"stewart serve printed no URL within {timeout:.0f} s: {seen!r}")


def end_process(pid: int, process: subprocess.Popen[str] | None = None) -> None:
    """SIGTERM, then SIGKILL if it lingers; quiet when it is already gone."""
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    if process is not None:
        try:
            process.wait(10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5.0)
        return
    # Not our child (the emulator, started by the server): watch for it to disappear.
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


@dataclass
class Served:
    url: str
    base: str
    viser_port: int
    process: subprocess.Popen[str]
    http: httpx.Client

    def get(self, path: str) -> Any:
        response = self.http.get(path)
        response.raise_for_status()
        return response.json()


def wait_until(check: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``check`` (a server query) until it returns something truthy."""
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    tmp = tmp_path_factory.mktemp("e2e")
    viser_port = free_port()
    env = {
        **os.environ,
        "XDG_CONFIG_HOME": str(tmp / "config"),
        "XDG_STATE_HOME": str(tmp / "state"),
        "PYTHONUNBUFFERED": "1",
    }
    command = [
        sys.executable,
        "-m",
        "server.cli",
        "serve",
        "--port",
        "0",
        "--viser-port",
        str(viser_port),
        "--emulator",
        "--time-scale",
        str(TIME_SCALE),
        "--db",
        str(tmp / "console.sqlite3"),
        "--token",
        TOKEN,
        "--baud",
        str(BAUD),
    ]
    log_path = tmp / "serve.log"
    log_file = log_path.open("w")
    process = subprocess.Popen(
        command,
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=log_file,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    emulator_pid = None
    http = None
    try:
        url = read_url(process, 60.0)
        base = url.split("/?")[0]
        http = httpx.Client(
            base_url=base, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10.0
        )
        status = wait_until(
            lambda: (s := http.get("/api/status").json())["line"]["emulator_pid"] and s,
            30.0,
            "the emulator",
        )
        emulator_pid = status["line"]["emulator_pid"]
        yield Served(url, base, viser_port, process, http)
    finally:
        if http is not None:
            http.close()
        end_process(process.pid, process)
        if process.stdout is not None:
            process.stdout.close()
        if emulator_pid is not None:
            end_process(emulator_pid)
        log_file.close()
        # Shown by pytest when the test failed: what the server said.
        print(log_path.read_text()[-4000:])


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: run `make browser` (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


def lower_browser_priority(server_pid: int) -> None:
    """Nice this test's browser to the lowest priority (19), below the console it drives.

    With no GPU here, Chromium draws the 3D view in software and takes about a core of the
    machine's two whenever the view moves, which an operator's browser with a GPU does not;
    at equal priority it starves the serial worker's real-time loop. Touched: every process
    descending from this one (Playwright's driver and the browser's processes, whatever they
    call themselves) but the server's own tree; every thread of each, as Linux nices threads
    one by one. Playwright starts the browser in a session of its own, which the kernel
    schedules as a group of its own (autogroup) against ours whatever its threads' nice values:
    such a group is niced as a whole.
    """

    def autogroup(pid: int | str) -> str | None:
        """The process's scheduling group, or None for the kernel's root group (its file is
        empty: a process still in init's session) or where there is no such file."""
        with contextlib.suppress(OSError):
            fields = Path(f"/proc/{pid}/autogroup").read_text().split()
            return fields[0] if fields else None
        return None

    ours = autogroup("self")
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(text[text.rindex(")") + 2 :].split()[1])
    me = os.getpid()
    for pid in parents:
        ancestor = parents[pid]
        while ancestor not in (me, server_pid, 0, 1) and ancestor in parents:
            ancestor = parents[ancestor]
        if ancestor != me or pid == server_pid:
            continue
        for task in Path(f"/proc/{pid}/task").glob("[0-9]*"):
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, int(task.name), 19)
        group = autogroup(pid)
        if group is not None and group != ours:  # never ours: that would nice the console too
            with contextlib.suppress(OSError):
                Path(f"/proc/{pid}/autogroup").write_text("19")


def emulator_state(control: str) -> dict[str, Any]:
    """The chain as the emulator itself sees it (its control socket, not the serial line):
    ``time`` (emulated seconds) and ``units`` (position, velocity, motion of each)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(5.0)
        sock.connect(control)
        sock.sendall(b'{"op": "state"}\n')
        data = b""
        while not data.endswith(b"\n"):
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    reply: dict[str, Any] = json.loads(data)
    assert reply["ok"], reply
    return reply


def dismiss_viewer_notice(page: Any, appear_s: float) -> None:
    """Close the viewer's "software WebGL" notice (no GPU here), if it shows within
    ``appear_s`` seconds; it only covers part of the view."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    frame = page.frame_locator("#scene")
    notice = frame.get_by_text("Software WebGL rendering detected")
    try:
        notice.wait_for(timeout=appear_s * 1000)
        frame.locator(".mantine-Notification-closeButton").first.click(timeout=5_000)
        notice.wait_for(state="detached", timeout=5_000)
    except PlaywrightTimeout:
        pass  # not shown (a GPU), or gone already


def screenshot(page: Any, name: str) -> None:
    """The page as a PNG for the README, in at most 256 colours to keep the file small."""
    from PIL import Image

    dismiss_viewer_notice(page, 0.5)
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    image = Image.open(io.BytesIO(page.screenshot())).convert("RGB")
    small = image.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    small.save(SCREENSHOTS / name, optimize=True)


def progress(page: Any) -> int:
    return int(page.locator("#progress").get_attribute("aria-valuenow") or 0)


def test_operator_session(served: Served, browser: Any) -> None:
    from playwright.sync_api import expect

    started = time.monotonic()
    page = browser.new_page(viewport=VIEWPORT)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(served.url)

    # The token leaves the address bar and lives in the session; the live state arrives.
    expect(page.locator("#state")).not_to_have_text("disconnected", timeout=30_000)
    assert "token=" not in page.url
    assert page.evaluate("sessionStorage.getItem('stewart.token')") == TOKEN

    # The 3D view in the page is a connected viewer (then its renderer exists, to be niced).
    wait_until(lambda: served.get("/api/scene")["clients"] >= 1, 30.0, "the 3D viewer")
    lower_browser_priority(served.process.pid)
    dismiss_viewer_notice(page, 10.0)

    # Home by taking the present position (the emulator starts at the home lengths).
    page.select_option("#home-mode", "set")
    page.click("#btn-home")
    expect(page.locator("#state")).to_have_text("idle", timeout=30_000)

    # A refusal is shown next to the field it names.
    page.select_option("#path-type", "circle")
    page.fill("#f-radius", "0")
    page.click("#btn-plan")
    radius_error = page.locator('[data-error-for="path.radius"]')
    expect(radius_error).to_contain_text("radius", timeout=30_000)
    expect(page.locator("#f-radius")).to_have_attribute("aria-invalid", "true")

    # The circle, radius 1.2 in: planned, its pictures drawn.
    page.fill("#f-radius", "1.2")
    page.click("#btn-plan")
    expect(radius_error).to_be_empty(timeout=30_000)
    expect(page.locator("#plan-title")).to_contain_text("circle", timeout=30_000)
    for leg in range(1, 7):
        curve = page.locator(f'#plot-velocity path[data-series="leg{leg}"]')
        expect(curve).to_have_count(1)
        assert int(curve.get_attribute("data-points") or 0) > 100
    for name in ("desired", "predicted"):
        curve = page.locator(f'#plot-xy path[data-series="{name}"]')
        assert int(curve.get_attribute("data-points") or 0) > 100
    plan = served.get("/api/plans?limit=1")[0]
    assert plan["planner"] == "arbitrary"
    expect(page.locator("#summary")).to_contain_text("path error avg / max")

    # Execute: progress to 100 %, the run in the history with its errors.
    page.click("#btn-execute")
    expect(page.locator("#progress")).to_have_attribute("data-state", "running", timeout=10_000)
    expect(page.locator("#progress")).to_have_attribute("aria-valuenow", "100", timeout=60_000)
    expect(page.locator("#progress")).to_have_attribute("data-state", "completed")
    run = served.get("/api/runs?limit=1")[0]
    assert run["plan_id"] == plan["id"]
    row = page.locator(f'#history tr[data-run="{run["id"]}"]')
    expect(row).to_have_attribute("data-state", "completed", timeout=10_000)
    expect(row.locator("td.errors")).to_have_text(re.compile(r"\d.* / .*\d"), timeout=30_000)
    errors_api = served.get(f"/api/runs/{run['id']}")["errors"]
    assert errors_api["path_error_avg"] > 0
    actual = page.locator('#plot-xy path[data-series="actual"]')
    expect(actual).not_to_have_attribute("data-points", "0", timeout=10_000)

    # The 3D scene: platform, legs, both paths; the page's iframe is a connected viewer.
    scene = served.get("/api/scene")
    assert scene["port"] == served.viser_port
    nodes = scene["nodes"]
    assert nodes["grid"] and nodes["gripper_frame"]
    assert nodes["base_segments"] == 12 and nodes["payload_segments"] >= 7
    assert nodes["legs"] == 6
    assert nodes["planned_segments"] > 100 and scene["plan_id"] == plan["id"]
    assert nodes["actual_points"] > 10 and scene["run_id"] == run["id"]
    status = served.get("/api/status")
    assert status["lengths"] is not None
    assert nodes["leg_lengths"] == pytest.approx(status["lengths"], abs=1e-3)
    screenshot(page, "circle-run.png")

    # The report's spiral, stopped by E-STOP mid-run.
    page.click('button[data-case="spiral"]')
    expect(page.locator("#plan-title")).to_contain_text("spiral", timeout=30_000)
    expect(page.locator("#btn-execute")).to_be_enabled(timeout=10_000)
    page.click("#btn-execute")
    page.wait_for_function(
        "() => Number(document.querySelector('#progress').getAttribute('aria-valuenow')) >= 10",
        timeout=60_000,
    )
    live = served.get("/api/scene")
    assert live["mode"] == "live"
    assert live["live_rate_hz"] >= 20.0, live
    spiral_run = served.get("/api/runs?limit=1")[0]
    assert spiral_run["state"] == "running"
    # Every ordinary call the page may have in flight hangs (held here), more wait behind
    # them: E-STOP must not wait for any of it.
    held: list[Any] = []
    history_calls = re.compile(r"/api/runs(\?|$)")
    page.route(history_calls, held.append)
    page.evaluate("() => { for (let i = 0; i < 5; i++) refreshHistory(); }")
    page.wait_for_function("() => inflight === MAX_INFLIGHT && waiting.length > 0")
    page.click("#btn-estop")
    expect(page.locator("#state")).to_have_text("estopped", timeout=5_000)
    assert page.evaluate("() => inflight") == 3  # still hanging: E-STOP went around them
    for route in held:
        route.continue_()
    page.unroute(history_calls)
    spiral_row = page.locator(f'#history tr[data-run="{spiral_run["id"]}"]')
    expect(spiral_row).to_have_attribute("data-state", "estopped", timeout=10_000)
    assert progress(page) < 100

    # Motion stopped: the emulator's motors are at rest (once K has crossed the emulated line),
    # and still where they stopped a second (of the emulator's own clock) later.
    control = served.get("/api/status")["line"]["control"]

    def at_rest() -> dict[str, Any] | None:
        state = emulator_state(control)
        return None if any(u["moving"] for u in state["units"]) else state

    first = wait_until(at_rest, 1.0, "the motors at rest")
    assert all(u["velocity"] == 0 for u in first["units"]), first
    second = wait_until(
        lambda: (e := emulator_state(control))["time"] >= first["time"] + 1.0 and e,
        10.0,
        "a second of emulated time",
    )
    assert [u["steps"] for u in second["units"]] == [u["steps"] for u in first["units"]]
    stopped = served.get(f"/api/runs/{spiral_run['id']}")
    assert stopped["state"] == "estopped"
    assert 0.0 < stopped["progress"] < 1.0
    screenshot(page, "estop.png")

    assert not errors, errors
    assert time.monotonic() - started < 90.0
