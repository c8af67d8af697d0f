"""Talking to a real emulator process as a host would: pyserial on its link (docs/emulator.md).

:class:`SerialHost` writes commands, checks their echo character by character and collects the
``*``-replies; :func:`wait_for` polls a condition (a control-channel state, a reply) with a
bounded deadline. Nothing here sleeps to synchronise: every wait ends on something observed.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import serial

from server.emulator import EmulatorProcess

#: Emulated seconds per wall second in these tests: motion and line time run 25× faster.
TIME_SCALE = 25.0
T = TypeVar("T")


def wait_for(probe: Callable[[], T | None], timeout: float = 10.0, what: str = "condition") -> T:
    """Call ``probe`` until it returns something other than None/False; fail after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = probe()
        if value is not None and value is not False:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.002)  # pacing of the poll only; the wait ends on the observed condition


class SerialHost:
    """The host end of the line: pyserial on the emulator's link."""

    def __init__(self, port: str | Path, baud: int = 9600):
        self.serial = serial.Serial(os.fspath(port), baud, timeout=0.05)

    def close(self) -> None:
        self.serial.close()

    def read_exact(self, count: int, timeout: float = 5.0) -> bytes:
        data = bytearray()
        deadline = time.monotonic() + timeout
        while len(data) < count:
            if time.monotonic() > deadline:
                raise AssertionError(f"got {bytes(data)!r}, wanted {count} bytes")
            data += self.serial.read(count - len(data))
        return bytes(data)

    def exchange(self, text: str, replies: int = 0, timeout: float = 5.0) -> list[str]:
        """Write ``text``; read its exact echo and ``replies`` replies, in any interleaving.

        A reply is ``*…`` up to CR (returned without the CR) or a bare CR (the CR command,
        returned as ""). ``text`` should use spaces as delimiters so that a bare CR is a reply.
        """
        self.serial.write(text.encode("ascii"))
        echoed = 0
        answers: list[str] = []
        current: bytearray | None = None
        stream = bytearray()
        deadline = time.monotonic() + timeout
        while echoed < len(text) or len(answers) < replies:
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"after {text!r}: got {bytes(stream)!r} ({len(answers)}/{replies} replies)"
                )
            for char in self.serial.read(max(1, self.serial.in_waiting)):
                stream.append(char)
                if current is not None:
                    if char == 0x0D:
                        answers.append(current.decode("ascii"))
                        current = None
                    else:
                        current.append(char)
                elif char == ord("*"):
                    current = bytearray(b"*")
                elif echoed < len(text) and char == ord(text[echoed]):
                    echoed += 1
                elif char == 0x0D:
                    answers.append("")
                else:
                    raise AssertionError(f"after {text!r}: unexpected bytes {bytes(stream)!r}")
        if len(answers) > replies:
            raise AssertionError(f"after {text!r}: more replies than expected: {answers}")
        return answers

    def query(self, command: str, timeout: float = 5.0) -> str:
        """One report command and its reply: ``query("1R")`` → ``"*R"``."""
        return self.exchange(command + " ", 1, timeout)[0]

    def wait_reply(self, command: str, expected: str, timeout: float = 10.0) -> None:
        """Repeat a report command until it answers ``expected`` (bounded)."""
        wait_for(lambda: self.query(command) == expected, timeout, f"{command} → {expected}")


class Emulator:
    """A started emulator with its host connection and control channel."""

    def __init__(self, process: EmulatorProcess):
        self.process = process
        self.hosts: list[SerialHost] = []

    @property
    def link(self) -> Path:
        return self.process.link

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        return self.process.request(op, **fields)

    def state(self) -> dict[str, Any]:
        return self.request("state")

    def unit(self, address: int) -> dict[str, Any]:
        unit: dict[str, Any] = self.state()["units"][address - 1]
        return unit

    def time(self) -> float:
        return float(self.state()["time"])

    def host(self) -> SerialHost:
        host = SerialHost(self.link)
        self.hosts.append(host)
        return host

    def wait_unit(
        self, address: int, predicate: Callable[[dict[str, Any]], bool], what: str
    ) -> dict[str, Any]:
        def probe() -> dict[str, Any] | None:
            unit = self.unit(address)
            return unit if predicate(unit) else None

        return wait_for(probe, 10.0, what)


class EmulatorFactory:
    """Starts emulator processes in a short temporary directory; ``close`` terminates each by
    pid and removes the directory (UNIX socket paths must stay under 108 bytes)."""

    def __init__(self) -> None:
        self.started: list[Emulator] = []
        self.directory = Path(tempfile.mkdtemp(prefix="emu-", dir="/tmp"))

    def __call__(self, **options: Any) -> Emulator:
        options.setdefault("time_scale", TIME_SCALE)
        link = self.directory / f"tty{len(self.started)}"
        emulator = Emulator(EmulatorProcess.spawn(link, **options))
        self.started.append(emulator)
        return emulator

    def close(self) -> None:
        for emulator in self.started:
            for host in emulator.hosts:
                host.close()
            emulator.process.terminate()
        shutil.rmtree(self.directory, ignore_errors=True)
