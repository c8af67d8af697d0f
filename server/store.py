"""The console's history in SQLite (stdlib ``sqlite3``, WAL): plans, runs, samples, the log.

Everything the operator did and everything the line saw survives a restart. A run that was
active when the server died is marked ``interrupted`` at the next start; its samples stay.

Samples and log lines arrive at tens to hundreds per second from the worker, so they are
buffered in memory and written in one transaction per :meth:`Store.flush` (the console flushes
every 100 ms): a kill loses at most that much. Plans and runs are written at once. The WAL is
copied into the database by :meth:`Store.checkpoint` (the console calls it every few seconds),
never inside a commit.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

SCHEMA_VERSION = 1

#: Run states that mean "the worker may still be moving the legs for this run".
ACTIVE_RUN_STATES = ("running", "stopping")
#: Every state a run can end in.
FINAL_RUN_STATES = ("completed", "stopped", "estopped", "fault", "interrupted")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS settings (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS plans (
    id INTEGER PRIMARY KEY,
    created_at REAL NOT NULL,
    name TEXT,
    request TEXT NOT NULL,
    config_hash TEXT NOT NULL,
    planner TEXT NOT NULL,
    summary TEXT NOT NULL,
    detail TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    plan_id INTEGER NOT NULL REFERENCES plans(id),
    state TEXT NOT NULL,
    created_at REAL NOT NULL,
    ended_at REAL,
    duration_s REAL NOT NULL,
    progress_t REAL NOT NULL DEFAULT 0,
    fault TEXT,
    errors TEXT,
    final_steps TEXT,
    expected_steps TEXT
);
CREATE INDEX IF NOT EXISTS runs_state ON runs(state);
CREATE TABLE IF NOT EXISTS samples (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    t REAL NOT NULL,
    s1 INTEGER, s2 INTEGER, s3 INTEGER, s4 INTEGER, s5 INTEGER, s6 INTEGER,
    l1 REAL, l2 REAL, l3 REAL, l4 REAL, l5 REAL, l6 REAL,
    x REAL, y REAL, z REAL
);
CREATE INDEX IF NOT EXISTS samples_run ON samples(run_id, t);
CREATE TABLE IF NOT EXISTS log (
    id INTEGER PRIMARY KEY,
    at REAL NOT NULL,
    kind TEXT NOT NULL,
    run_id INTEGER,
    text TEXT NOT NULL,
    data TEXT
);
CREATE INDEX IF NOT EXISTS log_run ON log(run_id);
"""


@dataclass(frozen=True)
class PlanRecord:
    """A stored plan: what was asked (``request``) and what the planner answered (``detail``)."""

    id: int
    created_at: float
    name: str | None
    request: dict[str, Any]
    config_hash: str
    planner: str
    summary: dict[str, Any]
    detail: dict[str, Any]


@dataclass(frozen=True)
class RunRecord:
    """A stored run. ``progress_t`` is plan time (s since the worker began sending the plan)."""

    id: int
    plan_id: int
    state: str
    created_at: float
    ended_at: float | None
    duration_s: float
    progress_t: float
    fault: dict[str, Any] | None
    errors: dict[str, Any] | None
    final_steps: list[int] | None
    expected_steps: list[int] | None
    sample_count: int

    @property
    def progress(self) -> float:
        """Fraction of the plan done, 0…1."""
        if self.state == "completed":
            return 1.0
        if self.duration_s <= 0:
            return 0.0
        return min(max(self.progress_t / self.duration_s, 0.0), 1.0)


@dataclass(frozen=True)
class Samples:
    """A run's samples: t (N,), steps (N, 6) absolute since home, lengths (N, 6).

    gripper (N, 3): the actual gripper point by forward kinematics, NaN where FK failed.
    """

    t: NDArray[np.float64]
    steps: NDArray[np.int64]
    lengths: NDArray[np.float64]
    gripper: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.t.size)


def _dumps(value: Any) -> str | None:
    return None if value is None else json.dumps(value, separators=(",", ":"))


def _loads(text: str | None) -> Any:
    return None if text is None else json.loads(text)


class Store:
    """One SQLite database file, shared by the request threads and the console's event thread.

    One connection guarded by a lock: SQLite serialises writers anyway, and every statement
    here is short. WAL keeps a reader from ever waiting on the writer's fsync.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if str(path) != ":memory:":
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        # NORMAL in WAL mode: a power loss may drop the last transactions, never corrupt.
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.execute("PRAGMA busy_timeout=5000")
        # No checkpoint (and its fsync) inside a commit: :meth:`checkpoint` does it from a
        # connection of its own, holding none of this store's locks.
        self._db.execute("PRAGMA wal_autocheckpoint=0")
        version = self._db.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise RuntimeError(
                f"{self.path} was written by a newer console (schema {version} > "
                f"{SCHEMA_VERSION}); use a newer version or another --db"
            )
        self._db.executescript(_SCHEMA)
        self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        # Appends take only this lock, never the database's: an emergency stop that logs
        # itself must not wait for a write in progress.
        self._buffer_lock = threading.Lock()
        self._samples: list[tuple[Any, ...]] = []
        self._log: list[tuple[Any, ...]] = []
        self._checkpointer: sqlite3.Connection | None = None

    def close(self) -> None:
        with self._lock:
            self.flush()
            self.checkpoint()
            if self._checkpointer is not None:
                self._checkpointer.close()
            self._db.close()

    def checkpoint(self) -> None:
        """Copy the WAL into the database file (PASSIVE: never blocks readers or writers)."""
        if str(self.path) == ":memory:":
            return
        if self._checkpointer is None:
            self._checkpointer = sqlite3.connect(
                str(self.path), check_same_thread=False, isolation_level=None
            )
        self._checkpointer.execute("PRAGMA wal_checkpoint(PASSIVE)")

    @property
    def journal_mode(self) -> str:
        with self._lock:
            return str(self._db.execute("PRAGMA journal_mode").fetchone()[0])

    # -- start-up ---------------------------------------------------------------------------

    def mark_interrupted(self) -> list[int]:
        """Runs left active by a previous process: they are ``interrupted`` now. Their ids."""
        with self._lock:
            marks = ",".join("?" * len(ACTIVE_RUN_STATES))
            rows = self._db.execute(
                f"SELECT id FROM runs WHERE state IN ({marks})", ACTIVE_RUN_STATES
            ).fetchall()
            ids = [int(r[0]) for r in rows]
            if ids:
                fault = _dumps(
                    {
                        "reason": "interrupted",
                        "unit": None,
                        "message": "the console stopped while this run was active",
                    }
                )
                self._db.executemany(
                    "UPDATE runs SET state='interrupted', ended_at=?, fault=? WHERE id=?",
                    [(time.time(), fault, i) for i in ids],
                )
            return ids

    # -- settings ---------------------------------------------------------------------------

    def get_setting(self, key: str) -> Any:
        with self._lock:
            row = self._db.execute("SELECT value FROM settings WHERE key=?", (key,)).fetchone()
        return None if row is None else json.loads(row[0])

    def set_setting(self, key: str, value: Any) -> None:
        with self._lock:
            self._db.execute(
                "INSERT INTO settings(key, value) VALUES(?, ?) "
                "ON CONFLICT(key) DO UPDATE SET value=excluded.value",
                (key, json.dumps(value)),
            )

    # -- plans ------------------------------------------------------------------------------

    def add_plan(
        self,
        *,
        name: str | None,
        request: dict[str, Any],
        config_hash: str,
        planner: str,
        summary: dict[str, Any],
        detail: dict[str, Any],
    ) -> PlanRecord:
        created = time.time()
        with self._lock:
            cursor = self._db.execute(
                "INSERT INTO plans(created_at, name, request, config_hash, planner, summary, "
                "detail) VALUES(?, ?, ?, ?, ?, ?, ?)",
                (
                    created,
                    name,
                    _dumps(request),
                    config_hash,
                    planner,
                    _dumps(summary),
                    _dumps(detail),
                ),
            )
            plan_id = int(cursor.lastrowid or 0)
        return PlanRecord(plan_id, created, name, request, config_hash, planner, summary, detail)

    def get_plan(self, plan_id: int, *, detail: bool = True) -> PlanRecord | None:
        columns = "detail" if detail else "'{}'"
        with self._lock:
            row = self._db.execute(
                "SELECT id, created_at, name, request, config_hash, planner, summary, "
                f"{columns} FROM plans WHERE id=?",
                (plan_id,),
            ).fetchone()
        return None if row is None else _plan_record(row)

    def list_plans(self, *, limit: int = 100, offset: int = 0) -> list[PlanRecord]:
        """Newest first, without the bulky ``detail``."""
        with self._lock:
            rows = self._db.execute(
                "SELECT id, created_at, name, request, config_hash, planner, summary, '{}' "
                "FROM plans ORDER BY id DESC LIMIT ? OFFSET ?",
                (limit, offset),
            ).fetchall()
        return [_plan_record(r) for r in rows]

    # -- runs -------------------------------------------------------------------------------

    def add_run(
        self,
        *,
        plan_id: int,
        duration_s: float,
        expected_steps: Sequence[int] | None,
    ) -> RunRecord:
        with self._lock:
            cursor = self._db.execute(
                "INSERT INTO runs(plan_id, state, created_at, duration_s, progress_t, "
                "expected_steps) VALUES(?, 'running', ?, ?, 0, ?)",
                (
                    plan_id,
                    time.time(),
                    duration_s,
                    _dumps(None if expected_steps is None else list(expected_steps)),
                ),
            )
            run = self.get_run(int(cursor.lastrowid or 0))
        assert run is not None
        return run

    def update_run(self, run_id: int, **fields: Any) -> None:
        """Set columns of a run; dict and list values are stored as JSON."""
        allowed = {
            "state",
            "ended_at",
            "progress_t",
            "fault",
            "errors",
            "final_steps",
            "expected_steps",
        }
        unknown = set(fields) - allowed
        if unknown:
            raise ValueError(f"not run columns: {sorted(unknown)}")
        if not fields:
            return
        values = [_dumps(v) if isinstance(v, dict | list | tuple) else v for v in fields.values()]
        assignments = ", ".join(f"{k}=?" for k in fields)
        with self._lock:
            self._db.execute(f"UPDATE runs SET {assignments} WHERE id=?", (*values, run_id))

    def get_run(self, run_id: int) -> RunRecord | None:
        with self._lock:
            self.flush()
            row = self._db.execute(_RUN_SELECT + " WHERE r.id=?", (run_id,)).fetchone()
        return None if row is None else _run_record(row)

    def list_runs(
        self, *, limit: int = 100, offset: int = 0, plan_id: int | None = None
    ) -> list[RunRecord]:
        """Newest first."""
        where, args = ("WHERE r.plan_id=?", (plan_id,)) if plan_id is not None else ("", ())
        with self._lock:
            self.flush()
            rows = self._db.execute(
                f"{_RUN_SELECT} {where} ORDER BY r.id DESC LIMIT ? OFFSET ?",
                (*args, limit, offset),
            ).fetchall()
        return [_run_record(r) for r in rows]

    # -- samples and log (buffered) ---------------------------------------------------------

    def add_sample(
        self,
        run_id: int,
        t: float,
        steps: Sequence[int],
        lengths: Sequence[float],
        gripper: Sequence[float] | None,
    ) -> None:
        if len(steps) != 6 or len(lengths) != 6:
            raise ValueError("a sample has 6 step counts and 6 lengths")
        point = (None, None, None) if gripper is None else tuple(float(v) for v in gripper[:3])
        row = (run_id, float(t), *(int(s) for s in steps), *(float(v) for v in lengths), *point)
        with self._buffer_lock:
            self._samples.append(row)

    def log(
        self,
        kind: str,
        text: str,
        *,
        run_id: int | None = None,
        data: dict[str, Any] | None = None,
        at: float | None = None,
    ) -> None:
        """One line of the command log: ``tx``/``rx`` (the line), ``fault``, ``action``, …"""
        row = (time.time() if at is None else at, kind, run_id, text, _dumps(data))
        with self._buffer_lock:
            self._log.append(row)

    def flush(self) -> int:
        """Write buffered samples and log lines in one transaction; how many rows."""
        with self._lock:
            with self._buffer_lock:
                samples, self._samples = self._samples, []
                lines, self._log = self._log, []
            if not samples and not lines:
                return 0
            with _transaction(self._db):
                if samples:
                    self._db.executemany(
                        "INSERT INTO samples VALUES(?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", samples
                    )
                if lines:
                    self._db.executemany(
                        "INSERT INTO log(at, kind, run_id, text, data) VALUES(?,?,?,?,?)", lines
                    )
            return len(samples) + len(lines)

    def samples(self, run_id: int) -> Samples:
        with self._lock:
            self.flush()
            rows = self._db.execute(
                "SELECT t, s1, s2, s3, s4, s5, s6, l1, l2, l3, l4, l5, l6, x, y, z FROM samples "
                "WHERE run_id=? ORDER BY t, rowid",
                (run_id,),
            ).fetchall()
        if not rows:
            empty = np.zeros((0, 6))
            return Samples(np.zeros(0), empty.astype(np.int64), empty, np.zeros((0, 3)))
        # None (FK failed) becomes NaN in a float array.
        data = np.asarray(rows, dtype=float)
        return Samples(data[:, 0], data[:, 1:7].astype(np.int64), data[:, 7:13], data[:, 13:16])

    def read_log(
        self,
        *,
        run_id: int | None = None,
        kinds: Iterable[str] | None = None,
        after_id: int = 0,
        limit: int = 1000,
    ) -> list[dict[str, Any]]:
        """Log lines in order, optionally of one run and some kinds, after ``after_id``."""
        clauses: list[str] = ["id > ?"]
        args: list[Any] = [after_id]
        if run_id is not None:
            clauses.append("run_id = ?")
            args.append(run_id)
        kind_list = list(kinds or [])
        if kind_list:
            clauses.append(f"kind IN ({','.join('?' * len(kind_list))})")
            args.extend(kind_list)
        with self._lock:
            self.flush()
            rows = self._db.execute(
                f"SELECT id, at, kind, run_id, text, data FROM log WHERE {' AND '.join(clauses)} "
                "ORDER BY id LIMIT ?",
                (*args, limit),
            ).fetchall()
        return [
            {
                "id": r[0],
                "at": r[1],
                "kind": r[2],
                "run_id": r[3],
                "text": r[4],
                "data": _loads(r[5]),
            }
            for r in rows
        ]


_RUN_SELECT = (
    "SELECT r.id, r.plan_id, r.state, r.created_at, r.ended_at, r.duration_s, "
    "r.progress_t, r.fault, r.errors, r.final_steps, r.expected_steps, "
    "(SELECT COUNT(*) FROM samples s WHERE s.run_id = r.id) FROM runs r"
)


def _plan_record(row: Sequence[Any]) -> PlanRecord:
    return PlanRecord(
        id=int(row[0]),
        created_at=float(row[1]),
        name=row[2],
        request=json.loads(row[3]),
        config_hash=row[4],
        planner=row[5],
        summary=json.loads(row[6]),
        detail=json.loads(row[7]),
    )


def _run_record(row: Sequence[Any]) -> RunRecord:
    return RunRecord(
        id=int(row[0]),
        plan_id=int(row[1]),
        state=row[2],
        created_at=float(row[3]),
        ended_at=row[4],
        duration_s=float(row[5]),
        progress_t=float(row[6]),
        fault=_loads(row[7]),
        errors=_loads(row[8]),
        final_steps=_loads(row[9]),
        expected_steps=_loads(row[10]),
        sample_count=int(row[11]),
    )


class _transaction:
    """BEGIN … COMMIT on an autocommit connection, ROLLBACK on error."""

    def __init__(self, db: sqlite3.Connection) -> None:
        self.db = db

    def __enter__(self) -> None:
        self.db.execute("BEGIN")

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.db.execute("COMMIT" if exc_type is None else "ROLLBACK")
