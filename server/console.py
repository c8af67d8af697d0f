"""The console: one state machine that owns the rules, and the orchestration around it.

:class:`ConsoleRules` is pure: it knows what the worker last said, which fault or emergency
stop is latched, and whether a run or a homing is under way, and it alone decides what may
happen next (every refusal is a :class:`Conflict` with a message naming the way out).

:class:`Console` ties the rules to the serial worker (docs/worker.md), the store and the
websocket subscribers: routes call its methods; one event thread reads the worker's events,
supervises the worker (a dead worker is a fault, a new one is started, the position is
uncertain until homed) and flushes the store.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import logging
import math
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from stewart_core import forward_kinematics, payload_to_gripper
from stewart_core.plan import Plan

from .cli import pose_to_dict
from .config import ConsoleConfig
from .store import PlanRecord, RunRecord, Store

log = logging.getLogger("stewart.console")

STATES = ("disconnected", "unhomed", "idle", "executing", "stopping", "fault", "estopped")
#: What the worker may say: the console's states, and ``homing`` (shown as ``executing``).
WORKER_STATES = (*STATES, "homing")
#: Worker outcomes (``done`` events) and the run state each one leaves.
OUTCOMES = {
    "completed": "completed",
    "stopped": "stopped",
    "estopped": "estopped",
    "fault": "fault",
}

#: A worker that dies again and again is restarted after these delays (seconds), then the last.
RESTART_BACKOFF_S = (0.0, 0.5, 1.0, 2.0, 5.0)
#: How often the event thread writes buffered samples and log lines.
FLUSH_INTERVAL_S = 0.1
#: Progress reaches subscribers this often while a run is active (the promise is ≥ 10 a second;
#: the event thread's 50 ms wait for the worker can stretch an interval, hence 20).
PROGRESS_INTERVAL_S = 0.05
#: Requests computing at once (planning, big kinematics batches, run errors). More would only
#: queue on the GIL, and the event loop — status, emergency stop — would wait behind them.
COMPUTE_SLOTS = 2
#: How often the event thread copies the store's WAL into the database file.
CHECKPOINT_INTERVAL_S = 5.0
#: A rendered status is served until something changes, and never longer than this.
STATUS_MAX_AGE_S = 0.25
#: Link statistics reach subscribers at most this often.
STATS_INTERVAL_S = 0.5


class Conflict(Exception):
    """The request is valid but not now (HTTP 409): the message says what to do first."""


class NotFound(Exception):
    """No such plan or run (HTTP 404)."""


class PlanningError(Exception):
    """A plan request the planners refuse (HTTP 422). ``info`` carries leg, limit, value…"""

    def __init__(self, message: str, info: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.info = info or {}


@dataclass(frozen=True)
class Fault:
    """A standing fault: what, where, and whether steps may have been lost."""

    reason: str
    message: str
    unit: int | None = None
    position_uncertain: bool = True
    run_id: int | None = None
    at: float = field(default_factory=time.time)

    def to_dict(self) -> dict[str, Any]:
        return {
            "reason": self.reason,
            "unit": self.unit,
            "message": self.message,
            "position_uncertain": self.position_uncertain,
            "run_id": self.run_id,
            "at": self.at,
        }


# -- the rules --------------------------------------------------------------------------------


@dataclass
class ConsoleRules:
    """What the console believes, and what it allows. No I/O: every method is a transition.

    ``worker_state`` is the worker's own word (docs/worker.md); the console adds two latches
    (a fault, an emergency stop — both cleared only by :meth:`reset`) and its own knowledge of
    the active run and of a homing in progress, which the worker may not have reported yet.
    """

    worker_state: str = "disconnected"
    homed: bool = False
    fault: Fault | None = None
    estopped: bool = False
    run_id: int | None = None
    homing: bool = False
    homing_seen: bool = False
    stopping: bool = False

    @property
    def state(self) -> str:
        """The one state shown to operators (one of :data:`STATES`)."""
        if self.fault is not None:
            return "fault"
        if self.estopped:
            return "estopped"
        if self.run_id is not None or self.homing:
            return "stopping" if self.stopping or self.worker_state == "stopping" else "executing"
        if self.worker_state == "homing":
            return "executing"
        if self.worker_state in ("executing", "stopping", "fault", "estopped", "disconnected"):
            return self.worker_state
        return "idle" if self.homed else "unhomed"

    @property
    def moving(self) -> bool:
        busy = self.worker_state in ("executing", "stopping", "homing")
        return self.run_id is not None or self.homing or busy

    # refusals

    def _refuse_standing(self) -> None:
        if self.fault is not None:
            raise Conflict(
                f"a fault is standing ({self.fault.reason}: {self.fault.message}); "
                "clear it with POST /api/reset"
            )
        if self.estopped:
            raise Conflict("the emergency stop is engaged; clear it with POST /api/reset")

    def _refuse_moving(self) -> None:
        if self.run_id is not None:
            raise Conflict(f"run {self.run_id} is active; wait for it or POST /api/stop")
        if self.homing:
            raise Conflict("homing is in progress; wait for it or POST /api/stop")
        if self.worker_state in ("executing", "stopping", "homing"):
            raise Conflict(f"the worker reports '{self.worker_state}'; wait until it is idle")

    def _refuse_disconnected(self) -> None:
        if self.worker_state == "disconnected":
            raise Conflict(
                "the indexers are not connected; check the serial line, then POST /api/reset"
            )

    def check_execute(self) -> None:
        self._refuse_standing()
        self._refuse_moving()
        self._refuse_disconnected()
        if not self.homed:
            raise Conflict("the platform is not homed (position unknown); POST /api/home first")
        if self.worker_state != "idle":
            raise Conflict(f"the worker reports '{self.worker_state}', not 'idle'")

    def check_home(self) -> None:
        self._refuse_standing()
        self._refuse_moving()
        self._refuse_disconnected()

    def check_configure(self) -> None:
        self._refuse_moving()

    def check_reset(self) -> None:
        self._refuse_moving()

    # transitions

    def begin_run(self, run_id: int) -> None:
        self.check_execute()
        self.run_id = run_id
        self.stopping = False

    def end_run(self) -> None:
        self.run_id = None
        self.stopping = False

    def begin_homing(self) -> None:
        self.check_home()
        self.homing = True
        self.homing_seen = False
        self.homed = False
        self.stopping = False

    def end_homing(self) -> None:
        self.homing = False
        self.homing_seen = False

    def request_stop(self) -> None:
        if self.run_id is not None or self.homing:
            self.stopping = True

    def request_estop(self) -> None:
        self.estopped = True
        self.end_homing()

    def on_worker_state(self, state: str, homed: bool) -> None:
        if state not in WORKER_STATES:
            raise ValueError(f"unknown worker state {state!r}")
        self.worker_state = state
        self.homed = homed
        if self.homing:
            if state == "homing":
                self.homing_seen = True
            elif (homed and state == "idle") or self.homing_seen:
                # Done, or over without success (a fault arrives on its own).
                self.end_homing()
        if self.stopping and self.run_id is None and state not in ("executing", "stopping"):
            self.end_homing()
            self.stopping = False

    def on_fault(self, fault: Fault) -> None:
        """Latch the first fault; later ones are logged but do not replace it."""
        if self.fault is None:
            self.fault = fault
        if fault.position_uncertain:
            self.homed = False
        self.end_homing()

    def on_worker_died(self, fault: Fault) -> None:
        self.on_fault(fault)
        self.worker_state = "disconnected"
        self.homed = False

    def reset(self) -> None:
        self.check_reset()
        self.fault = None
        self.estopped = False
        self.stopping = False


# -- collaborators ----------------------------------------------------------------------------


class WorkerLike(Protocol):
    """What the console uses of :class:`server.worker.WorkerHandle` (docs/worker.md)."""

    events: Any

    @property
    def alive(self) -> bool: ...

    @property
    def pid(self) -> int | None: ...

    def send(self, message: dict[str, Any]) -> None: ...

    def stop(self) -> None: ...

    def estop(self) -> None: ...

    def terminate(self) -> None: ...

    def join(self, timeout: float | None = None) -> None: ...


class Backend(Protocol):
    """Starts workers on the configured line (and the emulator behind it when there is one)."""

    def start_worker(self, config: ConsoleConfig) -> WorkerLike: ...

    def describe(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


class Planning(Protocol):
    """The planners as the console needs them (implemented by :mod:`server.planning`)."""

    def plan(self, request: dict[str, Any], config: ConsoleConfig) -> PlannedRequest: ...

    def run_errors(
        self,
        record: PlanRecord,
        config: ConsoleConfig,
        t: np.ndarray,
        lengths: np.ndarray,
    ) -> dict[str, Any] | None: ...


@dataclass(frozen=True)
class PlannedRequest:
    """A plan and everything the operator is shown about it before anything moves."""

    plan: Plan
    planner: str
    request: dict[str, Any]
    detail: dict[str, Any]


class SceneSink(Protocol):
    """The 3D scene (``server/scene.py``), told about plans, samples and state; all optional."""

    def on_plan(self, plan_id: int, plan: Plan, detail: dict[str, Any]) -> None: ...

    def on_sample(self, run_id: int, t: float, lengths: list[float], pose: list[float]) -> None: ...

    def on_state(self, status: dict[str, Any]) -> None: ...

    def on_run(self, run: dict[str, Any]) -> None: ...


def config_hash(config: ConsoleConfig) -> str:
    """What a plan depends on: geometry, indexer and the line's baud (not the port's name)."""
    data = config.to_dict()
    relevant = {"geometry": data["geometry"], "indexer": data["indexer"]}
    relevant["baud"] = data["serial"]["baud"]
    text = json.dumps(relevant, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# -- event fan-out ----------------------------------------------------------------------------


class Subscription:
    """One websocket client's queue of JSON texts, filled from any thread."""

    def __init__(self, loop: asyncio.AbstractEventLoop, maxsize: int) -> None:
        self.loop = loop
        self.queue: asyncio.Queue[str | None] = asyncio.Queue(maxsize)
        self.overflowed = False

    def _put(self, text: str | None) -> None:
        try:
            self.queue.put_nowait(text)
        except asyncio.QueueFull:
            # A client that cannot keep up is dropped rather than slowing everyone down.
            self.overflowed = True

    def push(self, text: str | None) -> None:
        with contextlib.suppress(RuntimeError):  # the loop closed under us: nothing to do
            self.loop.call_soon_threadsafe(self._put, text)


class EventHub:
    """Fan-out of console events to websocket subscribers (Moonraker-style push)."""

    def __init__(self, maxsize: int = 4096) -> None:
        self._subs: set[Subscription] = set()
        self._lock = threading.Lock()
        self._maxsize = maxsize
        self.published = 0

    def subscribe(self) -> Subscription:
        sub = Subscription(asyncio.get_running_loop(), self._maxsize)
        with self._lock:
            self._subs.add(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            self._subs.discard(sub)

    @property
    def count(self) -> int:
        with self._lock:
            return len(self._subs)

    def publish(self, message: dict[str, Any]) -> None:
        text = json.dumps(message, separators=(",", ":"), allow_nan=False, default=_json_default)
        with self._lock:
            subs = list(self._subs)
            self.published += 1
        for sub in subs:
            sub.push(text)

    def close(self) -> None:
        with self._lock:
            subs = list(self._subs)
        for sub in subs:
            sub.push(None)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def pose_dict(pose: Any) -> dict[str, float]:
    """A pose [x, y, z, α, β, γ] (radians) as the API's degrees-at-the-edge dict."""
    return pose_to_dict(pose)


# -- the active run ---------------------------------------------------------------------------


@dataclass
class ActiveRun:
    """The run being executed. ``t`` is plan time, as the worker reports it.

    The worker first brings the legs to the plan's start (an approach it plans itself), then
    streams the plan: progress stays at 0 during the approach.
    """

    run_id: int
    plan_id: int
    duration_s: float
    t: float = 0.0

    @property
    def progress(self) -> float:
        if self.duration_s <= 0:
            return 0.0
        return min(max(self.t / self.duration_s, 0.0), 1.0)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.run_id,
            "plan_id": self.plan_id,
            "t": self.t,
            "duration_s": self.duration_s,
            "progress": self.progress,
        }


# -- the console ------------------------------------------------------------------------------


class Console:
    """Routes ask it; the worker's events drive it. Thread-safe: one lock around the rules."""

    def __init__(
        self,
        config: ConsoleConfig,
        store: Store,
        backend: Backend | None,
        planning: Planning,
        *,
        scene: SceneSink | None = None,
        plan_cache_size: int = 32,
    ) -> None:
        self.config = config
        self.store = store
        self.backend = backend
        self.planning = planning
        self.scene = scene
        self.hub = EventHub()
        self.rules = ConsoleRules()
        self._lock = threading.RLock()
        self._worker: WorkerLike | None = None
        self._worker_restarts = 0
        self._restart_at: float | None = None
        self._run: ActiveRun | None = None
        self._plans: OrderedDict[int, Plan] = OrderedDict()
        self._plan_cache_size = plan_cache_size
        self._compute = threading.BoundedSemaphore(COMPUTE_SLOTS)
        self._steps: list[int] | None = None
        self._lengths: list[float] | None = None
        self._pose: np.ndarray | None = None
        self._stats: dict[str, Any] | None = None
        self._estop_latency_ms: float | None = None
        self._last_state_key: tuple[Any, ...] | None = None
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self.interrupted_runs: list[int] = []
        self._pending_errors: list[tuple[int, int]] = []
        self._status_version = 0
        self._status_cache: tuple[int, float, bytes] | None = None

    # -- life cycle -------------------------------------------------------------------------

    def start(self) -> None:
        """Mark runs a previous process left active, start the worker and the event thread."""
        self.interrupted_runs = self.store.mark_interrupted()
        for run_id in self.interrupted_runs:
            self.store.log("fault", f"run {run_id} interrupted by a console restart", run_id=run_id)
        if self.backend is not None:
            # Started by the event thread: the HTTP side answers while the line comes up.
            self._restart_at = time.monotonic()
        self._thread = threading.Thread(target=self._event_loop, name="console-events", daemon=True)
        self._thread.start()

    def close(self, timeout: float = 5.0) -> None:
        """Stop the event thread, shut the worker down (K first if it may be moving)."""
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout)
        worker = self._worker
        if worker is not None:
            with contextlib.suppress(Exception):
                if self.rules.moving:
                    worker.estop()
                worker.send({"op": "shutdown"})
            worker.join(timeout)
            if worker.alive:
                worker.terminate()
                worker.join(timeout)
            # Its last words, which the stopped event thread did not read: the K it sent, what
            # it measured at the run's end.
            self._drain(worker, timeout=0.0)
        with self._lock:
            if self._run is not None:
                # The run was cut short by our own shutdown: the next start would say the same.
                fault = Fault(
                    "interrupted",
                    "the console stopped while this run was active",
                    run_id=self._run.run_id,
                )
                self._finish_run("interrupted", fault=fault)
        self._compute_pending_errors()
        self.hub.close()
        self.store.flush()
        closer = getattr(self.scene, "close", None)
        if closer is not None:
            try:
                closer()
            except Exception:
                log.exception("closing the scene")

    def _start_worker(self) -> None:
        assert self.backend is not None
        try:
            self._worker = self.backend.start_worker(self.config)
            self._restart_at = None
            self._changed()
        except Exception as exc:
            self._worker = None
            delay = RESTART_BACKOFF_S[min(self._worker_restarts, len(RESTART_BACKOFF_S) - 1)]
            self._worker_restarts += 1
            self._restart_at = time.monotonic() + max(delay, 0.5)
            fault = Fault("worker_start_failed", f"the serial worker did not start: {exc}")
            with self._lock:
                self.rules.on_worker_died(fault)
            self.store.log("fault", fault.message, data=fault.to_dict())
            log.error("%s", fault.message)

    # -- queries ----------------------------------------------------------------------------

    @property
    def state(self) -> str:
        with self._lock:
            return self.rules.state

    def status(self) -> dict[str, Any]:
        """A snapshot for GET /api/status: cheap, from memory only."""
        with self._lock:
            rules = self.rules
            pose = self._pose
            worker = self._worker
            return {
                "state": rules.state,
                "homed": rules.homed,
                "activity": "run"
                if rules.run_id is not None
                else ("homing" if rules.homing else None),
                "pose": None if pose is None else pose_dict(pose),
                "gripper": None
                if pose is None
                else pose_dict(payload_to_gripper(self.config.geometry, pose)),
                "lengths": None if self._lengths is None else list(self._lengths),
                "steps": None if self._steps is None else list(self._steps),
                "link": self._stats,
                "fault": None if rules.fault is None else rules.fault.to_dict(),
                "run": None if self._run is None else self._run.to_dict(),
                "worker": {
                    "alive": bool(worker is not None and worker.alive),
                    "pid": None if worker is None else worker.pid,
                    "restarts": self._worker_restarts,
                    "state": rules.worker_state,
                },
                "estop_latency_ms": self._estop_latency_ms,
                "line": None if self.backend is None else self.backend.describe(),
                "unit": self.config.geometry.unit,
            }

    def status_json(self) -> bytes:
        """:meth:`status` rendered as JSON, rendered again only after a change.

        Fifty clients polling back to back put every status request ahead of an emergency
        stop in the event loop's queue; the cheaper each is, the sooner the stop is reached.
        """
        now = time.monotonic()
        cached = self._status_cache
        version = self._status_version
        if cached is not None and cached[0] == version and now - cached[1] < STATUS_MAX_AGE_S:
            return cached[2]
        text = json.dumps(self.status(), separators=(",", ":"), allow_nan=False)
        data = text.encode()
        self._status_cache = (version, now, data)
        return data

    def _changed(self) -> None:
        """Something the status shows changed: the next status is rendered afresh."""
        self._status_version += 1

    @contextlib.contextmanager
    def computing(self) -> Iterator[None]:
        """Hold one of the :data:`COMPUTE_SLOTS` for CPU-heavy work of a request thread.

        Waiting here releases the GIL, so a burst of heavy requests queues quietly instead of
        slowing the event loop that answers status and emergency stop.
        """
        with self._compute:
            yield

    # -- plans ------------------------------------------------------------------------------

    def create_plan(self, request: dict[str, Any], name: str | None = None) -> PlanRecord:
        """Plan, validate, simulate and store; raises :class:`PlanningError` when refused."""
        config = self.config
        with self.computing():
            planned = self.planning.plan(request, config)
        record = self.store.add_plan(
            name=name,
            request=planned.request,
            config_hash=config_hash(config),
            planner=planned.planner,
            summary=planned.plan.summary.to_dict(),
            detail=planned.detail,
        )
        with self._lock:
            self._cache_plan(record.id, planned.plan)
        self.store.log("action", f"plan {record.id} created ({planned.planner})")
        self.hub.publish({"type": "plan", "id": record.id, "planner": planned.planner})
        self._scene("on_plan", record.id, planned.plan, planned.detail)
        return record

    def _cache_plan(self, plan_id: int, plan: Plan) -> None:
        self._plans[plan_id] = plan
        self._plans.move_to_end(plan_id)
        while len(self._plans) > self._plan_cache_size:
            self._plans.popitem(last=False)

    def get_plan(self, plan_id: int) -> PlanRecord:
        record = self.store.get_plan(plan_id)
        if record is None:
            raise NotFound(f"no plan {plan_id}")
        return record

    def plan_object(self, record: PlanRecord) -> Plan:
        """The Plan of a stored record: cached, or planned again from its request.

        Planning is deterministic, so the same request under the same configuration gives the
        same commands; the final steps are compared to be sure.
        """
        if record.config_hash != config_hash(self.config):
            raise Conflict(
                f"plan {record.id} was made for another configuration; plan it again "
                "(POST /api/plans with the same request)"
            )
        with self._lock:
            plan = self._plans.get(record.id)
        if plan is not None:
            return plan
        with self.computing():
            planned = self.planning.plan(record.request, self.config)
        stored = record.detail.get("final_steps")
        if stored is not None and list(planned.plan.final_steps) != list(stored):
            raise Conflict(f"plan {record.id} no longer plans the same way; plan it again")
        with self._lock:
            self._cache_plan(record.id, planned.plan)
        return planned.plan

    # -- actions ----------------------------------------------------------------------------

    def _require_worker(self) -> WorkerLike:
        worker = self._worker
        if worker is None or not worker.alive:
            raise Conflict("the serial worker is not running; it is being restarted")
        return worker

    def execute(self, plan_id: int) -> RunRecord:
        """Start a run of a stored plan (the worker approaches the plan's start first)."""
        record = self.get_plan(plan_id)
        with self._lock:
            # Checked before the (possibly slow) re-plan, and again below under the lock.
            self.rules.check_execute()
        plan = self.plan_object(record)
        with self._lock:
            self.rules.check_execute()
            if record.config_hash != config_hash(self.config):
                raise Conflict(f"the configuration changed while plan {plan_id} was prepared")
            worker = self._require_worker()
            # Expected and final steps come from the worker at the end: absolute, since home.
            run = self.store.add_run(plan_id=plan_id, duration_s=plan.duration, expected_steps=None)
            self.rules.begin_run(run.id)
            self._run = ActiveRun(run.id, plan_id, plan.duration)
            worker.send({"op": "execute", "run_id": run.id, "plan": plan})
            self.store.log("action", f"execute plan {plan_id} as run {run.id}", run_id=run.id)
            self._publish_state()
            self.hub.publish({"type": "run", "run": self.run_dict(run)})
        return run

    def home(self, mode: str) -> dict[str, Any]:
        with self._lock:
            worker = self._require_worker()
            self.rules.begin_homing()
            worker.send({"op": "home", "mode": mode})
            self.store.log("action", f"home ({mode})")
            self._publish_state()
            return self.status()

    def stop(self) -> dict[str, Any]:
        """S on the line (decelerate); always answers, harmless when nothing moves."""
        worker = self._worker
        sent = False
        if worker is not None:
            with contextlib.suppress(Exception):
                worker.stop()
                sent = True
        with self._lock:
            self.rules.request_stop()
            self.store.log("action", "stop" + ("" if sent else " (no worker to send it to)"))
            self._publish_state()
            return {**self.status(), "sent": sent}

    def estop(self) -> dict[str, Any]:
        """K on the line at once, before anything else is done: never waits for the lock."""
        started = time.perf_counter()
        worker = self._worker
        sent = False
        if worker is not None:
            try:
                worker.estop()
                sent = True
            except Exception as exc:
                log.error("emergency stop could not reach the worker: %s", exc)
        handoff_ms = (time.perf_counter() - started) * 1000.0
        with self._lock:
            self.rules.request_estop()
            if self._run is not None:
                # K stops at once: the run is over now; the worker's `done` adds the final steps.
                self._finish_run("estopped", fault=None)
            self.store.log(
                "action",
                "emergency stop" + ("" if sent else " (no worker to send it to)"),
                data={"handoff_ms": handoff_ms},
            )
            self._publish_state()
            return {**self.status(), "sent": sent, "handoff_ms": handoff_ms}

    def reset(self) -> dict[str, Any]:
        """Clear a standing fault or emergency stop; reconnect when the line needs it."""
        with self._lock:
            self.rules.reset()
            worker = self._worker
            if worker is not None and worker.alive:
                if self.rules.worker_state == "disconnected":
                    worker.send({"op": "connect"})
                elif self.rules.worker_state in ("fault", "estopped"):
                    worker.send({"op": "reset"})
                worker.send({"op": "query"})
            self.store.log("action", "reset")
            self._publish_state()
            return self.status()

    def set_config(self, config: ConsoleConfig) -> dict[str, Any]:
        """Apply a new configuration: the worker restarts with it, so homing is needed again.

        Answers at once: the old worker is shut down in the background and the event thread
        starts the new one (and the emulator again, when what it models changed).
        """
        with self._lock:
            self.rules.check_configure()
            self.store.set_setting("config", config.to_dict())
            if config == self.config:
                return self.status()
            self.config = config
            self._plans.clear()
            self.store.log("action", "configuration changed", data=config.to_dict())
            old, self._worker = self._worker, None
            self.rules.worker_state = "disconnected"
            self.rules.homed = False
            self._steps = self._lengths = None
            self._pose = None
            if self.backend is not None:
                self._restart_at = time.monotonic()
            self._publish_state()
            status = self.status()
        if old is not None:
            threading.Thread(target=self._shutdown_worker, args=(old,), daemon=True).start()
        return status

    def _shutdown_worker(self, worker: WorkerLike) -> None:
        with contextlib.suppress(Exception):
            worker.send({"op": "shutdown"})
        worker.join(2.0)
        if worker.alive:
            worker.terminate()
            worker.join(2.0)

    # -- runs -------------------------------------------------------------------------------

    def get_run(self, run_id: int) -> RunRecord:
        run = self.store.get_run(run_id)
        if run is None:
            raise NotFound(f"no run {run_id}")
        return run

    def run_dict(self, run: RunRecord) -> dict[str, Any]:
        """A run as the API shows it; the active run's progress comes from memory."""
        active = self._run
        progress_t = run.progress_t
        progress = run.progress
        if active is not None and active.run_id == run.id:
            progress_t, progress = active.t, active.progress
        return {
            "id": run.id,
            "plan_id": run.plan_id,
            "state": run.state,
            "created_at": run.created_at,
            "ended_at": run.ended_at,
            "duration_s": run.duration_s,
            "t": progress_t,
            "progress": progress,
            "fault": run.fault,
            "errors": run.errors,
            "final_steps": run.final_steps,
            "expected_steps": run.expected_steps,
            "sample_count": run.sample_count,
        }

    def _finish_run(
        self,
        state: str,
        *,
        fault: Fault | None,
        final_steps: list[int] | None = None,
        expected_steps: list[int] | None = None,
    ) -> None:
        """End the active run in ``state``: record it, compute its errors, tell everyone."""
        run = self._run
        if run is None:
            return
        self._run = None
        self.rules.end_run()
        fields: dict[str, Any] = {
            "state": state,
            "ended_at": time.time(),
            "progress_t": run.duration_s if state == "completed" else run.t,
        }
        if fault is not None:
            fields["fault"] = fault.to_dict()
        if final_steps is not None:
            fields["final_steps"] = final_steps
        if expected_steps is not None:
            fields["expected_steps"] = expected_steps
        self.store.update_run(run.run_id, **fields)
        self.store.log("action", f"run {run.run_id} {state}", run_id=run.run_id)
        # Tracking errors take a while on a long run: the event thread computes them, outside
        # the lock, so status and emergency stop never wait for them.
        self._pending_errors.append((run.run_id, run.plan_id))
        self._publish_run(run.run_id)

    def _publish_run(self, run_id: int) -> None:
        record = self.store.get_run(run_id)
        if record is not None:
            payload = self.run_dict(record)
            self.hub.publish({"type": "run", "run": payload})
            self._scene("on_run", payload)

    def _compute_pending_errors(self) -> None:
        while self._pending_errors:
            run_id, plan_id = self._pending_errors.pop(0)
            self.store.flush()
            errors = self._run_errors(run_id, plan_id)
            if errors is not None:
                self.store.update_run(run_id, errors=errors)
                self._publish_run(run_id)

    def _run_errors(self, run_id: int, plan_id: int) -> dict[str, Any] | None:
        record = self.store.get_plan(plan_id)
        if record is None:
            return None
        samples = self.store.samples(run_id)
        if len(samples) == 0:
            return None
        try:
            with self.computing():
                return self.planning.run_errors(record, self.config, samples.t, samples.lengths)
        except Exception as exc:  # a run's record must be written regardless
            log.error("tracking errors of run %d: %s", run_id, exc)
            return None

    def run_errors(self, run: RunRecord) -> dict[str, Any] | None:
        """Errors of a finished run, computed now if they were not stored (interrupted)."""
        if run.errors is not None or run.state in ("running", "stopping"):
            return run.errors
        return self._run_errors(run.id, run.plan_id)

    # -- the worker's events ----------------------------------------------------------------

    def _event_loop(self) -> None:
        last_flush = last_progress = last_stats = last_checkpoint = time.monotonic()
        while not self._closing.is_set():
            worker = self._worker
            if worker is None:
                self._closing.wait(0.05)
                self._maybe_restart()
            else:
                self._drain(worker, timeout=0.05)
                if not worker.alive and not self._closing.is_set():
                    self._drain(worker, timeout=0.0)
                    self._worker_died(worker)
            now = time.monotonic()
            if now - last_flush >= FLUSH_INTERVAL_S:
                last_flush = now
                self._flush()
                self._compute_pending_errors()
            if now - last_progress >= PROGRESS_INTERVAL_S:
                last_progress = now
                self._publish_progress()
            if now - last_checkpoint >= CHECKPOINT_INTERVAL_S:
                last_checkpoint = now
                try:
                    self.store.checkpoint()
                except Exception as exc:  # a busy or full disk: try again next time
                    log.error("store checkpoint failed: %s", exc)
            if now - last_stats >= STATS_INTERVAL_S and self._stats is not None:
                last_stats = now
                self.hub.publish({"type": "stats", "link": self._stats})

    def _flush(self) -> None:
        with self._lock:
            run = self._run
            if run is not None:
                self.store.update_run(run.run_id, progress_t=run.t)
        try:
            self.store.flush()
        except Exception as exc:
            log.error("store flush failed: %s", exc)

    def _drain(self, worker: WorkerLike, timeout: float) -> None:
        """Handle every event waiting (the first may be waited for up to ``timeout``)."""
        for count in range(1000):
            try:
                event = (
                    worker.events.get(timeout=timeout)
                    if count == 0 and timeout
                    else (worker.events.get_nowait())
                )
            except queue.Empty:
                return
            except (EOFError, OSError, ValueError):
                return
            if worker is not self._worker:
                return  # a replaced worker's last words: its state is no longer ours
            try:
                self._handle(event)
            except Exception:
                log.exception(
                    "worker event %r", event.get("type") if isinstance(event, dict) else event
                )

    def _handle(self, event: dict[str, Any]) -> None:
        kind = event.get("type")
        self._changed()
        handler: Callable[[dict[str, Any]], None] | None = {
            "state": self._on_state,
            "sample": self._on_sample,
            "progress": self._on_progress,
            "stats": self._on_stats,
            "fault": self._on_fault,
            "done": self._on_done,
            "estop_sent": self._on_estop_sent,
            "stop_sent": self._on_stop_sent,
            "error": self._on_error,
            "log": self._on_log,
        }.get(str(kind))
        if handler is None:
            log.warning("unknown worker event %r", kind)
            return
        handler(event)

    def _on_state(self, event: dict[str, Any]) -> None:
        with self._lock:
            self.rules.on_worker_state(str(event["state"]), bool(event.get("homed")))
            steps, lengths = event.get("steps"), event.get("lengths")
            self._steps = None if steps is None else [int(s) for s in steps]
            if lengths is None:
                self._lengths, self._pose = None, None
            elif lengths != self._lengths:
                self._lengths = [float(v) for v in lengths]
                self._pose = self._forward(self._lengths)
            if event.get("stats"):
                self._stats = event["stats"]
            self._publish_state()

    def _forward(self, lengths: list[float]) -> np.ndarray | None:
        """Payload pose of leg lengths, warm-started from the last one (Algorithm 1)."""
        initial = self._pose if self._pose is not None else self.config.geometry.home
        result = forward_kinematics(self.config.geometry, np.asarray(lengths), initial=initial)
        return result.poses[0] if bool(result.converged[0]) else None

    def _on_sample(self, event: dict[str, Any]) -> None:
        with self._lock:
            run = self._run
            run_id = int(event["run_id"])
            lengths = [float(v) for v in event["lengths"]]
            steps = [int(s) for s in event["steps"]]
            self._lengths, self._steps = lengths, steps
            self._pose = self._forward(lengths)
            if run is None or run.run_id != run_id:
                return
            t = float(event["t"])
            run.t = max(run.t, t)
            pose = self._pose
            gripper: list[float] | None = None
            if pose is not None:
                gripper = payload_to_gripper(self.config.geometry, pose)[:3].tolist()
            self.store.add_sample(run_id, t, steps, lengths, gripper)
        message: dict[str, Any] = {
            "type": "sample",
            "run_id": run_id,
            "t": t,
            "lengths": lengths,
            "gripper": gripper,
        }
        self.hub.publish(message)
        if pose is not None:
            self._scene("on_sample", run_id, t, lengths, [float(v) for v in pose])

    def _on_progress(self, event: dict[str, Any]) -> None:
        with self._lock:
            run = self._run
            if run is None or run.run_id != int(event["run_id"]):
                return
            run.t = max(run.t, float(event["t"]))

    def _publish_progress(self) -> None:
        with self._lock:
            run = self._run
            if run is None:
                return
            message = {"type": "progress", "run_id": run.run_id, **run.to_dict()}
        self.hub.publish(message)

    def _on_stats(self, event: dict[str, Any]) -> None:
        with self._lock:
            self._stats = {k: v for k, v in event.items() if k != "type"}

    def _on_fault(self, event: dict[str, Any]) -> None:
        unit = event.get("unit")
        with self._lock:
            run = self._run
            fault = Fault(
                reason=str(event.get("reason", "unknown")),
                message=str(event.get("message", "")),
                unit=None if unit is None else int(unit),
                position_uncertain=bool(event.get("position_uncertain", True)),
                run_id=None if run is None else run.run_id,
            )
            self.rules.on_fault(fault)
            self.store.log(
                "fault",
                f"{fault.reason}: {fault.message}",
                run_id=fault.run_id,
                data=fault.to_dict(),
            )
            self.hub.publish({"type": "fault", "fault": fault.to_dict()})
            if run is not None:
                # The worker has stopped the motion (K); its `done` only adds the final steps.
                self._finish_run("fault", fault=fault)
            self._publish_state()

    def _on_done(self, event: dict[str, Any]) -> None:
        run_id = int(event["run_id"])
        outcome = str(event.get("outcome", "fault"))
        final = event.get("final_steps")
        expected = event.get("expected_steps")
        with self._lock:
            run = self._run
            if run is None or run.run_id != run_id or self._closing.is_set():
                # Already ended (estop, fault), or ending with the console, which says why:
                # keep what the worker measured at the end.
                if final is not None or expected is not None:
                    self.store.update_run(run_id, final_steps=final, expected_steps=expected)
                return
            fault = None
            if outcome not in OUTCOMES:
                # The worker refused the plan: the run failed, the machine did not.
                message = str(event.get("message") or f"the worker answered '{outcome}'")
                fault = Fault(outcome, message, position_uncertain=False, run_id=run_id)
                self.store.log("fault", f"run {run_id} {outcome}: {message}", run_id=run_id)
            self._finish_run(
                OUTCOMES.get(outcome, "fault"),
                fault=fault,
                final_steps=final,
                expected_steps=expected,
            )
            self._publish_state()

    def _on_estop_sent(self, event: dict[str, Any]) -> None:
        latency = event.get("latency_ms")
        with self._lock:
            self._estop_latency_ms = None if latency is None else float(latency)
        self.store.log("action", "K on the line", data={"latency_ms": latency})
        self.hub.publish({"type": "estop", "latency_ms": latency})

    def _on_stop_sent(self, event: dict[str, Any]) -> None:
        self.store.log("action", "S on the line", data={"latency_ms": event.get("latency_ms")})

    def _on_error(self, event: dict[str, Any]) -> None:
        """The worker refused a command (it says why); homing cannot be waited for then."""
        message = str(event.get("message", ""))
        with self._lock:
            self.rules.end_homing()
            self.store.log("error", message)
            self.hub.publish({"type": "error", "message": message})
            self._publish_state()

    def _on_log(self, event: dict[str, Any]) -> None:
        run = self._run
        self.store.log(
            str(event.get("direction", "tx")),
            str(event.get("text", "")),
            run_id=None if run is None else run.run_id,
        )

    def _worker_died(self, worker: WorkerLike) -> None:
        pid = worker.pid
        code = getattr(worker, "exitcode", None)
        fault = Fault(
            "worker_died",
            f"the serial worker (pid {pid}) exited"
            + ("" if code is None else f" with code {code}")
            + "; a new one is starting and the platform must be homed again",
        )
        with self._lock:
            if self._worker is not worker:
                return
            self._worker = None
            self.rules.on_worker_died(fault)
            self._steps = self._lengths = None
            self._pose = None
            self.store.log("fault", fault.message, data=fault.to_dict())
            self.hub.publish({"type": "fault", "fault": fault.to_dict()})
            if self._run is not None:
                self._finish_run("fault", fault=replace(fault, run_id=self._run.run_id))
            self._publish_state()
            delay = RESTART_BACKOFF_S[min(self._worker_restarts, len(RESTART_BACKOFF_S) - 1)]
            self._worker_restarts += 1
            self._restart_at = time.monotonic() + delay
        log.error("%s", fault.message)
        self._maybe_restart()

    def _maybe_restart(self) -> None:
        if self.backend is None or self._restart_at is None or self._closing.is_set():
            return
        if time.monotonic() >= self._restart_at:
            self._start_worker()

    def _publish_state(self) -> None:
        """Tell subscribers when what they see of the state changed (call with the lock)."""
        self._changed()
        rules = self.rules
        key = (
            rules.state,
            rules.homed,
            rules.run_id,
            rules.homing,
            None if rules.fault is None else rules.fault.at,
            rules.worker_state,
        )
        if key == self._last_state_key:
            return
        self._last_state_key = key
        status = self.status()
        self.hub.publish({"type": "state", **status})
        self._scene("on_state", status)

    def _scene(self, method: str, *args: Any) -> None:
        """Forward to the scene if there is one; a scene error never reaches the console."""
        if self.scene is None:
            return
        target = getattr(self.scene, method, None)
        if target is None:
            return
        try:
            target(*args)
        except Exception:
            log.exception("scene.%s failed", method)
