"""The serial worker process driving the real emulator process over a real pseudo-terminal."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from worker_harness import Rig, continuous_plan, preset_plan

from server.line import MISSES_KEPT, LinkStats

pytestmark = pytest.mark.integration

TIME_SCALE = 3.0
RUN_SCALE = 4.0
LONG_MOVE = [200_000, -150_000, 100_000, -200_000, 150_000, -100_000]  # 8 rev at most


@pytest.fixture
def rig() -> Iterator[Rig]:
    rig = Rig(TIME_SCALE)
    try:
        yield rig
    finally:
        rig.close()


def test_connect_home_execute_exact_and_sampled(rig: Rig) -> None:
    rig.ready()
    plan = preset_plan([2500, -5000, 10_000, 0, 1250, -2500])
    rig.worker.send({"op": "execute", "run_id": 1, "plan": plan})
    done = rig.wait(lambda e: e["type"] == "done", what="run end")
    assert done["outcome"] == "completed"
    assert done["final_steps"] == done["expected_steps"] == [2500, -5000, 10_000, 0, 1250, -2500]
    samples = rig.events("sample")
    assert len(samples) >= 10
    assert {s["unit"] for s in samples} == {1, 2, 3, 5, 6}
    assert samples[-1]["t"] <= plan.duration + 1.0
    progress = rig.events("progress")
    assert progress and progress[-1]["t"] == pytest.approx(plan.duration)
    state = rig.wait_state("idle")
    assert state["steps"] == [2500, -5000, 10_000, 0, 1250, -2500]
    stats = done["stats"]
    assert stats["tx_bytes"] > 0 and stats["rx_bytes"] >= stats["tx_bytes"]
    assert stats["g_late_ms"]["count"] == 1


def test_execute_is_refused_until_homed(rig: Rig) -> None:
    rig.wait_state("unhomed")
    rig.worker.send({"op": "execute", "run_id": 7, "plan": preset_plan([100] * 6)})
    done = rig.wait(lambda e: e["type"] == "done")
    assert done["outcome"] == "refused" and "not homed" in done["message"]


def test_approach_moves_to_the_plan_start(rig: Rig) -> None:
    rig.ready()
    rig.worker.send({"op": "execute", "run_id": 1, "plan": preset_plan([5000] * 6)})
    assert rig.wait(lambda e: e["type"] == "done")["outcome"] == "completed"
    rig.wait_state("idle")
    # The next plan starts from home again: the worker brings the legs back first.
    rig.worker.send({"op": "execute", "run_id": 2, "plan": preset_plan([-2500] * 6)})
    done = rig.wait(lambda e: e["type"] == "done")
    assert done["outcome"] == "completed" and done["final_steps"] == [-2500] * 6


def start_long_run(rig: Rig) -> None:
    rig.ready()
    rig.worker.send({"op": "execute", "run_id": 1, "plan": preset_plan(LONG_MOVE)})
    rig.wait(lambda e: e["type"] == "sample", what="first sample")


FAULTS = [
    ({"op": "drop", "count": 3}, {"echo_mismatch", "echo_timeout", "bad_reply"}, None),
    ({"op": "garble", "count": 1}, {"echo_mismatch", "bad_reply"}, None),
    ({"op": "mute", "unit": 3, "on": True}, {"reply_timeout"}, 3),
    ({"op": "slow", "unit": 5, "delay": 2.0}, {"reply_timeout"}, 5),
    ({"op": "trip", "unit": 2, "direction": "-"}, {"limit_tripped"}, 2),
    ({"op": "reset", "unit": 4}, {"unit_reset"}, 4),
]


@pytest.mark.parametrize(("fault", "reasons", "unit"), FAULTS, ids=[f[0]["op"] for f in FAULTS])
def test_injected_fault_is_detected_stopped_reported_and_survived(
    rig: Rig, fault: dict[str, object], reasons: set[str], unit: int | None
) -> None:
    start_long_run(rig)
    injected = time.monotonic()
    rig.emulator.request(**fault)  # type: ignore[arg-type]
    report = rig.wait(lambda e: e["type"] == "fault", what="fault report")
    detected = time.monotonic()
    assert report["reason"] in reasons, report
    if unit is not None:
        assert report["unit"] == unit
    assert report["position_uncertain"] is True
    assert rig.machine_seconds(detected - injected) < 0.5 + 1.6 * (fault["op"] == "reset")
    done = rig.wait(lambda e: e["type"] == "done")
    assert done["outcome"] == "fault"
    # Motion stopped: every unit at rest in the emulator, and it stays so.
    rig.emulator.request("clear")
    units = rig.emulator.request("state")["units"]
    assert all(abs(u["velocity"]) == 0 for u in units), units
    # The worker still answers, and recovers: reset, home, run again.
    rig.worker.send({"op": "query"})
    assert rig.wait(lambda e: e["type"] == "state")["state"] == "fault"
    rig.worker.send({"op": "reset"})
    rig.wait_state("unhomed")
    rig.worker.send({"op": "home", "mode": "set"})
    rig.wait_state("idle")
    rig.worker.send({"op": "execute", "run_id": 2, "plan": preset_plan([1000] * 6)})
    assert rig.wait(lambda e: e["type"] == "done")["outcome"] == "completed"


def test_vanished_port_is_reported_and_reconnected(rig: Rig) -> None:
    start_long_run(rig)
    injected = time.monotonic()
    rig.emulator.request("vanish", seconds=1.0)
    report = rig.wait(lambda e: e["type"] == "fault", what="fault report")
    assert report["reason"] in {"port_vanished", "echo_timeout", "reply_timeout"}
    assert rig.machine_seconds(time.monotonic() - injected) < 0.5
    assert rig.wait(lambda e: e["type"] == "done")["outcome"] == "fault"
    # The port comes back after 1 s (machine time): the worker reopens it by itself.
    rig.wait(
        lambda e: e["type"] == "state" and e["state"] == "fault" and e["stats"] != {},
        what="reconnected state",
    )
    rig.worker.send({"op": "reset"})
    rig.wait_state("unhomed", timeout=30)
    rig.worker.send({"op": "home", "mode": "set"})
    rig.wait_state("idle")


def test_emergency_stop_during_continuous_run(rig: Rig) -> None:
    rig.ready()
    rig.worker.send({"op": "execute", "run_id": 1, "plan": continuous_plan()})
    rig.wait(lambda e: e["type"] == "sample" and e["t"] > 1.0, what="motion under way")
    rig.worker.estop()
    seen = rig.wait_each({"estop_sent", "done"})
    # Request to K on the line, wall clock (the benchmark measures it without time scaling).
    assert seen["estop_sent"]["latency_ms"] < 10.0, seen
    # Part of it the line imposed: the character in flight, the space ending a cut command.
    assert 0.0 <= seen["estop_sent"]["line_wait_ms"] <= seen["estop_sent"]["latency_ms"]
    assert seen["done"]["outcome"] == "estopped"
    rig.worker.send({"op": "query"})
    assert rig.wait(lambda e: e["type"] == "state")["state"] == "estopped"
    units = rig.units_at_rest()
    assert all(u["velocity"] == 0 and not u["moving"] for u in units), units
    # One broadcast K stopped every leg at the same instant.
    assert len({u["move"]["ended_at"] for u in units}) == 1, units
    positions = [u["steps"] for u in units]
    time.sleep(0.2)  # nothing moves afterwards (0.2 s wall = 0.6 s machine time)
    assert [u["steps"] for u in rig.emulator.request("state")["units"]] == positions


def test_stop_decelerates_and_keeps_the_position_known(rig: Rig) -> None:
    rig.ready()
    rig.worker.send({"op": "execute", "run_id": 1, "plan": preset_plan(LONG_MOVE)})
    rig.wait(lambda e: e["type"] == "sample" and e["t"] > 1.0)
    rig.worker.stop()
    assert rig.wait_each({"stop_sent", "done"})["done"]["outcome"] == "stopped"
    rig.wait_state("idle")
    # The next run first reads where the legs stopped, then approaches its start from there.
    rig.worker.send({"op": "execute", "run_id": 2, "plan": preset_plan([500] * 6)})
    done = rig.wait(lambda e: e["type"] == "done", timeout=30)
    assert done["outcome"] == "completed" and done["final_steps"] == [500] * 6


def test_continuous_run_lands_exactly_after_trim(rig: Rig) -> None:
    rig.ready()
    plan = continuous_plan(hold=2.0)
    rig.worker.send({"op": "execute", "run_id": 1, "plan": plan})
    done = rig.wait(lambda e: e["type"] == "done", timeout=30)
    assert done["outcome"] == "completed", done
    assert done["final_steps"] == done["expected_steps"]
    assert max(abs(v) for v in done["trim_steps"]) < 2500


# The report's circle (Algorithm 3, n = 100) needs more than 9600 baud (SPEC §7, PROTOCOL.md):
# it runs at 38400 here, as the console would run it.
STUDY_BAUD = {"triangle": 9600, "circle": 38400, "spiral": 9600}


@pytest.mark.parametrize("name", ["triangle", "circle", "spiral"])
def test_study_case_runs_end_to_end_exactly(name: str) -> None:
    import numpy as np

    from stewart_core import PlatformGeometry
    from stewart_core.cases import study_case
    from stewart_core.indexer import IndexerConfig
    from stewart_core.line import LineModel
    from stewart_core.simulate import track, tracking_errors

    case = study_case(name)
    geometry = PlatformGeometry()
    baud = STUDY_BAUD[name]
    from stewart_core.cases import evaluate

    evaluation = evaluate(case.path, geometry, IndexerConfig(), case.planner, line=LineModel(baud))
    assert evaluation.accepted, evaluation.refusal
    plan = evaluation.plan
    # Continuous mode turns host timing jitter into path error: the circle runs at a gentler
    # time scale, so a millisecond of jitter is not several of machine time.
    rig = Rig(2.0 if name == "circle" else RUN_SCALE, baud=baud)
    try:
        rig.ready()
        rig.worker.send({"op": "execute", "run_id": name, "plan": plan})
        done = rig.wait(lambda e: e["type"] == "done", timeout=plan.duration / 2.0 + 30)
        assert done["outcome"] == "completed", rig.events("fault")
        assert done["final_steps"] == done["expected_steps"]
        samples = [e for e in rig.events("sample") if e["t"] >= plan.path_start]
        assert len(samples) > 20
        times = np.array([s["t"] for s in samples])
        lengths = np.array([s["lengths"] for s in samples])
        actual = track(geometry, case.path, times - plan.path_start, lengths)
        measured = tracking_errors(actual, case.path)
        simulated = evaluation.errors
        # Sampled from the indexers' own counters: the plan's error plus what G timing and
        # poll latch timing add at this time scale (continuous mode turns every millisecond of
        # a late G into path error: up to 0.005 in on the circle on a loaded machine).
        margin = 0.005 + 0.5 * simulated.path_error_avg
        print(
            f"{name}: simulated avg {simulated.path_error_avg:.3e} in, "
            f"run avg {measured.path_error_avg:.3e} in over {len(samples)} samples, "
            f"trim {done['trim_steps']}, G late p99 {done['stats']['g_late_ms']['p99']:.2f} ms"
        )
        assert measured.path_error_avg <= simulated.path_error_avg + margin
    finally:
        rig.close()


def test_link_statistics_keep_the_first_misses_in_detail() -> None:
    stats = LinkStats()
    for index in range(MISSES_KEPT + 5):
        stats.miss(index, "1A12.5", 0.5)
    report = stats.to_dict(time_scale=1.0)
    assert report["deadline_misses"] == MISSES_KEPT + 5
    assert len(report["misses"]) == MISSES_KEPT
    assert report["misses"][0] == {"index": 0, "text": "1A12.5", "late_ms": 0.5}


@pytest.mark.parametrize("planner", ["gross", "arbitrary", "adaptive"])
def test_each_g_is_matched_with_the_moves_it_starts(planner: str) -> None:
    """The worker's look-up, against its definition: a G starts the moves of the units it
    addresses whose start is its delimiter's arrival; a move from rest restarts the count."""
    from server.worker import Worker
    from stewart_core import PlatformGeometry
    from stewart_core.cases import CASES
    from stewart_core.indexer import IndexerConfig
    from stewart_core.line import LineModel
    from stewart_core.planners import make_plan

    plan = make_plan(
        CASES["circle"].path, PlatformGeometry(), IndexerConfig(), planner, line=LineModel(38400)
    )
    found = Worker._go_legs(plan)
    char = 10.0 / plan.summary.baud
    for index, cmd in enumerate(plan.commands):
        if not cmd.go:
            assert index not in found
            continue
        acts = cmd.due + cmd.nbytes * char
        address = int(cmd.text[0]) if cmd.text[0].isdigit() else None
        expected = {
            m for m in plan.moves if abs(m.start - acts) < 1e-6 and address in (None, m.leg)
        }
        assert {move for move, _ in found[index]} == expected
    started = {move: from_rest for moves in found.values() for move, from_rest in moves}
    assert len(started) == len(plan.moves)
    for leg in range(1, 7):
        previous = None
        for move in plan.leg_moves(leg):
            after_rest = previous is None or previous.mode == "MN" or previous.velocity == 0.0
            stopping = move.mode == "MC" and move.velocity == 0.0
            assert started[move] == ((move.mode == "MN" or after_rest) and not stopping)
            previous = move
