"""The worker's line on the real emulator's pseudo-terminal: verdicts on late echoes and replies."""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import pytest

from server.emulator import EmulatorProcess
from server.line import ECHO_TIMEOUT, Line, LinkError

pytestmark = pytest.mark.integration

BAUD = 9600
ECHO_TIMEOUT_S = 0.05


class Rig(NamedTuple):
    line: Line
    emulator: EmulatorProcess


@pytest.fixture
def rig() -> Iterator[Rig]:
    directory = Path(tempfile.mkdtemp(prefix="line-", dir="/tmp"))
    emulator = EmulatorProcess.spawn(directory / "tty", baud=BAUD)
    line = Line(str(emulator.link), BAUD, echo_timeout=ECHO_TIMEOUT_S)
    try:
        line.open()
        yield Rig(line, emulator)
    finally:
        line.close()
        emulator.terminate()
        shutil.rmtree(directory, ignore_errors=True)


def stall_reader(line: Line) -> None:
    """Stop the reader thread, as a loaded host leaves it unscheduled (the port stays open)."""
    reader = line._reader
    assert reader is not None
    line._closing.set()
    reader.join(timeout=1.0)
    assert not reader.is_alive()


def answered_then_overdue(line: Line, nbytes: int) -> None:
    """Wait (bounded) until ``nbytes`` have come back into the port, unread, and the oldest
    character sent is past its echo timeout."""
    port = line._serial
    assert port is not None
    deadline = time.monotonic() + 5.0
    while port.in_waiting < nbytes or line.oldest_echo_age() <= 2 * ECHO_TIMEOUT_S:
        assert time.monotonic() < deadline, (port.in_waiting, line.oldest_echo_age())
        time.sleep(0.005)


def test_an_echo_waiting_unread_in_the_port_is_not_late(rig: Rig) -> None:
    stall_reader(rig.line)
    rig.line.send("1A10")
    answered_then_overdue(rig.line, len("1A10 "))
    rig.line.check()  # takes the waiting echo instead of declaring it missing
    assert rig.line.error is None and rig.line.oldest_echo_age() == 0.0
    rig.line.wait_echo(time.monotonic())


def test_a_reply_waiting_unread_in_the_port_is_not_late(rig: Rig) -> None:
    stall_reader(rig.line)
    rig.line.send("1R")
    answered_then_overdue(rig.line, len("1R *R\r"))
    reply = rig.line.next_reply(0.0)
    assert reply is not None and reply.text == "R"
    assert rig.line.take_reply() is None


def test_an_echo_that_never_comes_is_late(rig: Rig) -> None:
    stall_reader(rig.line)
    rig.emulator.request("drop", count=5)  # the echo of "1A10 " is lost on the way back
    rig.line.send("1A10")
    time.sleep(3 * ECHO_TIMEOUT_S)
    with pytest.raises(LinkError) as raised:
        rig.line.check()
    assert raised.value.reason == ECHO_TIMEOUT
    assert "no echo for '1'" in str(raised.value)
