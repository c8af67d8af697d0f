"""The SQLite store: round trips, buffering, and a real crash (kill -9) of a writing process."""

from __future__ import annotations

import math
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.store import Store

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    s = Store(tmp_path / "console.sqlite3")
    yield s
    s.close()


def _plan(store: Store, name: str = "p") -> int:
    record = store.add_plan(
        name=name,
        request={"case": "circle"},
        config_hash="abc",
        planner="arbitrary",
        summary={"duration_s": 10.0},
        detail={"velocity": {"t": [0.0, 1.0]}},
    )
    return record.id


def test_database_is_in_wal_mode(store: Store) -> None:
    assert store.journal_mode == "wal"


def test_plan_round_trip_and_list_without_detail(store: Store) -> None:
    first, second = _plan(store, "a"), _plan(store, "b")
    record = store.get_plan(first)
    assert record is not None
    assert record.request == {"case": "circle"}
    assert record.detail == {"velocity": {"t": [0.0, 1.0]}}
    listed = store.list_plans()
    assert [r.id for r in listed] == [second, first]
    assert all(r.detail == {} for r in listed)
    assert store.get_plan(999) is None


def test_run_samples_are_buffered_until_flush_and_read_back(store: Store) -> None:
    run = store.add_run(plan_id=_plan(store), duration_s=10.0, expected_steps=None)
    assert run.state == "running"
    assert run.progress_t == 0.0
    assert run.progress == 0.0
    store.add_sample(run.id, -1.0, [1, 2, 3, 4, 5, 6], [20.0] * 6, None)
    store.add_sample(run.id, 0.5, [7, 8, 9, 10, 11, 12], [21.0] * 6, [0.1, 0.2, 26.0])
    raw = sqlite3.connect(store.path)
    assert raw.execute("SELECT COUNT(*) FROM samples").fetchone()[0] == 0
    assert store.flush() == 2
    assert raw.execute("SELECT COUNT(*) FROM samples").fetchone()[0] == 2
    raw.close()
    samples = store.samples(run.id)
    assert samples.t.tolist() == [-1.0, 0.5]
    assert samples.steps[1].tolist() == [7, 8, 9, 10, 11, 12]
    assert math.isnan(samples.gripper[0, 0])
    assert samples.gripper[1].tolist() == [0.1, 0.2, 26.0]
    assert store.get_run(run.id).sample_count == 2


def test_update_run_writes_json_and_refuses_unknown_columns(store: Store) -> None:
    run = store.add_run(plan_id=_plan(store), duration_s=4.0, expected_steps=[1] * 6)
    store.update_run(run.id, state="completed", errors={"path_avg": 1e-3}, final_steps=[1] * 6)
    again = store.get_run(run.id)
    assert again.state == "completed"
    assert again.errors == {"path_avg": 1e-3}
    assert again.final_steps == [1] * 6
    assert again.progress == 1.0
    with pytest.raises(ValueError, match="not run columns"):
        store.update_run(run.id, plan_id=3)


def test_mark_interrupted_only_touches_active_runs(store: Store) -> None:
    plan = _plan(store)
    active = store.add_run(plan_id=plan, duration_s=1.0, expected_steps=None)
    done = store.add_run(plan_id=plan, duration_s=1.0, expected_steps=None)
    store.update_run(done.id, state="completed")
    assert store.mark_interrupted() == [active.id]
    assert store.get_run(active.id).state == "interrupted"
    assert store.get_run(active.id).fault["reason"] == "interrupted"
    assert store.get_run(done.id).state == "completed"
    assert store.mark_interrupted() == []


def test_log_filters_and_pages(store: Store) -> None:
    store.log("tx", "1A10", run_id=1)
    store.log("rx", "*R", run_id=1)
    store.log("fault", "echo_mismatch", data={"unit": 3})
    everything = store.read_log()
    assert [line["kind"] for line in everything] == ["tx", "rx", "fault"]
    assert store.read_log(run_id=1, kinds=["tx"])[0]["text"] == "1A10"
    assert store.read_log(after_id=everything[1]["id"])[0]["data"] == {"unit": 3}
    assert len(store.read_log(limit=1)) == 1


def test_settings_survive_reopen(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite3"
    first = Store(path)
    first.set_setting("config", {"serial": {"baud": 38400}})
    first.set_setting("config", {"serial": {"baud": 19200}})
    first.close()
    second = Store(path)
    assert second.get_setting("config") == {"serial": {"baud": 19200}}
    assert second.get_setting("missing") is None
    second.close()


def test_a_newer_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "new.sqlite3"
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version=99")
    db.close()
    with pytest.raises(RuntimeError, match="newer console"):
        Store(path)


def test_killed_writer_leaves_an_interrupted_run_with_its_samples(tmp_path: Path) -> None:
    """A process writes a run and samples, flushes, then is killed -9 while 'running'."""
    path = tmp_path / "crash.sqlite3"
    script = textwrap.dedent(
        f"""
        import sys, time
        from server.store import Store
        store = Store({str(path)!r})
        plan = store.add_plan(name=None, request={{}}, config_hash="h", planner="p",
                              summary={{}}, detail={{}})
        run = store.add_run(plan_id=plan.id, duration_s=5.0,
                            expected_steps=None)
        for k in range(50):
            store.add_sample(run.id, k * 0.1, [k] * 6, [20.0 + k * 1e-3] * 6, [0.0, 0.0, 26.0])
        store.flush()
        store.add_sample(run.id, 99.0, [0] * 6, [20.0] * 6, None)  # never flushed
        print(run.id, flush=True)
        time.sleep(60)
        """
    )
    process = subprocess.Popen(
        [sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    try:
        run_id = int(process.stdout.readline())
    finally:
        os.kill(process.pid, signal.SIGKILL)
        process.wait(10)
        process.stdout.close()
    store = Store(path)
    assert store.mark_interrupted() == [run_id]
    run = store.get_run(run_id)
    assert run.state == "interrupted"
    assert run.sample_count == 50
    assert store.samples(run_id).t.max() == pytest.approx(4.9)
    store.close()


def test_checkpoint_puts_the_wal_into_the_database_file(tmp_path: Path) -> None:
    store = Store(tmp_path / "db.sqlite3")
    plan = _plan(store)
    store.checkpoint()
    # The database file alone (no -wal beside it) holds the plan.
    copy = tmp_path / "copy.sqlite3"
    copy.write_bytes((tmp_path / "db.sqlite3").read_bytes())
    reader = sqlite3.connect(copy)
    assert reader.execute("SELECT id FROM plans").fetchall() == [(plan,)]
    reader.close()
    store.close()


def test_log_lines_are_taken_while_the_database_is_busy(store: Store) -> None:
    """An emergency stop logs itself: it must not wait for a flush or checkpoint."""
    with store._lock:  # what a flush in another thread holds while it writes
        writer = threading.Thread(target=store.log, args=("action", "emergency stop"))
        writer.start()
        writer.join(2.0)
        assert not writer.is_alive()
    assert store.read_log()[-1]["text"] == "emergency stop"
