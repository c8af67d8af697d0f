"""The console's rules: what may happen in which state (server.console.ConsoleRules)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.console import STATES, Conflict, ConsoleRules, Fault


def homed_idle() -> ConsoleRules:
    rules = ConsoleRules()
    rules.on_worker_state("idle", homed=True)
    return rules


def test_starts_disconnected_and_refuses_motion() -> None:
    rules = ConsoleRules()
    assert rules.state == "disconnected"
    with pytest.raises(Conflict, match="not connected"):
        rules.check_execute()
    with pytest.raises(Conflict, match="not connected"):
        rules.check_home()


def test_unhomed_may_home_but_not_execute() -> None:
    rules = ConsoleRules()
    rules.on_worker_state("unhomed", homed=False)
    assert rules.state == "unhomed"
    with pytest.raises(Conflict, match="not homed"):
        rules.check_execute()
    rules.begin_homing()
    assert rules.state == "executing"
    with pytest.raises(Conflict, match="homing is in progress"):
        rules.check_execute()
    rules.on_worker_state("idle", homed=True)
    assert (rules.state, rules.homing) == ("idle", False)
    rules.check_execute()


def test_homing_follows_the_worker_and_ends_even_without_success() -> None:
    rules = ConsoleRules()
    rules.on_worker_state("unhomed", homed=False)
    rules.begin_homing()
    # A state sent before the worker took the request does not end the homing.
    rules.on_worker_state("unhomed", homed=False)
    assert (rules.state, rules.homing) == ("executing", True)
    rules.on_worker_state("homing", homed=False)
    assert rules.state == "executing"
    rules.on_worker_state("unhomed", homed=False)
    assert (rules.state, rules.homing) == ("unhomed", False)
    rules.begin_homing()
    rules.end_homing()  # the worker refused the command
    assert rules.state == "unhomed"


def test_a_worker_homing_on_its_own_is_motion() -> None:
    rules = homed_idle()
    rules.on_worker_state("homing", homed=False)
    assert rules.state == "executing" and rules.moving
    with pytest.raises(Conflict, match="reports 'homing'"):
        rules.check_configure()


def test_one_run_at_a_time() -> None:
    rules = homed_idle()
    rules.begin_run(7)
    assert rules.state == "executing"
    with pytest.raises(Conflict, match="run 7 is active"):
        rules.begin_run(8)
    rules.request_stop()
    assert rules.state == "stopping"
    rules.end_run()
    assert rules.state == "idle"
    rules.begin_run(8)


def test_a_fault_stands_until_reset_and_may_cost_the_home() -> None:
    rules = homed_idle()
    rules.on_fault(Fault("echo_mismatch", "unit 3 echoed 'B' for 'A'", unit=3))
    # The worker may already say it is idle again: the latch wins.
    rules.on_worker_state("idle", homed=False)
    assert rules.state == "fault"
    with pytest.raises(Conflict, match=r"echo_mismatch.*POST /api/reset"):
        rules.check_execute()
    with pytest.raises(Conflict, match="fault is standing"):
        rules.check_home()
    rules.reset()
    assert rules.state == "unhomed"


def test_first_fault_is_kept() -> None:
    rules = homed_idle()
    rules.on_fault(Fault("limit_tripped", "unit 2 hit its + limit", unit=2))
    rules.on_fault(Fault("reply_timeout", "unit 5 did not answer", position_uncertain=False))
    assert rules.fault is not None and rules.fault.reason == "limit_tripped"


def test_fault_without_lost_steps_keeps_the_home() -> None:
    rules = homed_idle()
    rules.on_fault(Fault("plan_rejected", "too fast for the line", position_uncertain=False))
    rules.reset()
    assert rules.state == "idle"


def test_estop_latches_and_reset_clears_it() -> None:
    rules = homed_idle()
    rules.begin_run(1)
    rules.request_estop()
    assert rules.state == "estopped"
    with pytest.raises(Conflict, match="run 1 is active"):
        rules.reset()
    rules.end_run()
    with pytest.raises(Conflict, match="emergency stop is engaged"):
        rules.check_execute()
    rules.reset()
    assert rules.state == "idle"


def test_dead_worker_is_a_fault_and_the_position_is_lost() -> None:
    rules = homed_idle()
    rules.on_worker_died(Fault("worker_died", "the serial worker exited"))
    assert (rules.state, rules.worker_state, rules.homed) == ("fault", "disconnected", False)
    rules.reset()
    assert rules.state == "disconnected"


def test_configuration_only_while_nothing_moves() -> None:
    rules = homed_idle()
    rules.check_configure()
    rules.on_worker_state("executing", homed=True)
    with pytest.raises(Conflict, match="wait until it is idle"):
        rules.check_configure()


def test_unknown_worker_state_is_an_error() -> None:
    with pytest.raises(ValueError, match="unknown worker state"):
        ConsoleRules().on_worker_state("dancing", homed=False)


_FAULT = Fault("unit_reset", "unit 4 reset")
_STEPS = st.sampled_from(
    [
        ("worker", "disconnected", False),
        ("worker", "unhomed", False),
        ("worker", "idle", True),
        ("worker", "idle", False),
        ("worker", "executing", True),
        ("worker", "stopping", True),
        ("worker", "estopped", False),
        ("worker", "fault", False),
        ("worker", "homing", False),
        ("begin_run",),
        ("end_run",),
        ("begin_homing",),
        ("end_homing",),
        ("stop",),
        ("estop",),
        ("fault",),
        ("died",),
        ("reset",),
    ]
)


@settings(max_examples=300, deadline=None)
@given(st.lists(_STEPS, max_size=30))
def test_every_sequence_keeps_the_invariants(steps: list[tuple[object, ...]]) -> None:
    """Whatever happens: a known state; execution allowed only in idle; a latch shows."""
    rules = ConsoleRules()
    for step in steps:
        name = step[0]
        try:
            if name == "worker":
                rules.on_worker_state(str(step[1]), bool(step[2]))
            elif name == "begin_run":
                rules.begin_run(1)
            elif name == "end_run":
                rules.end_run()
            elif name == "begin_homing":
                rules.begin_homing()
            elif name == "end_homing":
                rules.end_homing()
            elif name == "stop":
                rules.request_stop()
            elif name == "estop":
                rules.request_estop()
            elif name == "fault":
                rules.on_fault(_FAULT)
            elif name == "died":
                rules.on_worker_died(_FAULT)
            elif name == "reset":
                rules.reset()
        except Conflict:
            pass
        assert rules.state in STATES
        if rules.fault is not None:
            assert rules.state == "fault"
        elif rules.estopped:
            assert rules.state == "estopped"
        try:
            rules.check_execute()
        except Conflict:
            continue
        assert rules.state == "idle"
        assert rules.homed and rules.run_id is None and not rules.homing
