"""Conformance of the indexer emulator, over pyserial as a host sees it (PROTOCOL.md,
docs/emulator.md).

Every test starts the real emulator process (time-scaled 25×) on a pseudo-terminal and talks to
it through its link; the control channel injects faults and reads the exact emulated times and
positions. Waits end on replies or observed state, with bounded deadlines.
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import serial
from emulator_fixtures import TIME_SCALE, Emulator, EmulatorFactory, SerialHost, wait_for

from server.config import ConsoleConfig
from stewart_core.kinematics import inverse_kinematics
from stewart_core.motion import PresetProfile, RampProfile, whole_steps

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

CONFIG = ConsoleConfig()
GEOMETRY, INDEXER = CONFIG.geometry, CONFIG.indexer
SPR = INDEXER.steps_per_rev
STEP = INDEXER.step_length
HOME = [float(v) for v in inverse_kinematics(GEOMETRY, GEOMETRY.home)]
CHAR_TIME = 10 / 9600  # emulated seconds per character at 9600 baud, 8N1

Spawn = EmulatorFactory


@pytest.fixture
def spawn_emulator() -> Iterator[EmulatorFactory]:
    factory = EmulatorFactory()
    yield factory
    factory.close()


@pytest.fixture
def emulator(spawn_emulator: EmulatorFactory) -> Emulator:
    return spawn_emulator()


@pytest.fixture
def host(emulator: Emulator) -> SerialHost:
    return emulator.host()


def first_step_at_or_above(start: float, length: float) -> int:
    """The step count (from ``start``) where a leg first reaches ``length``, within 1e-6 step."""
    return math.ceil((length - start) / STEP - 1e-6)


def last_step_at_or_below(start: float, length: float) -> int:
    return math.floor((length - start) / STEP + 1e-6)


def pr(steps: int) -> str:
    return f"*{steps:+011d}"


def w3(steps: int) -> str:
    return f"*{steps & 0xFFFFFFFF:08X}"


def travelled(segments: list[dict[str, float]], until: float) -> float:
    """Continuous steps of an MC motion from its ramp segments (each a RampProfile)."""
    total = 0.0
    for segment, following in zip(segments, [*segments[1:], None], strict=True):
        end = until if following is None else following["at"]
        ramp = RampProfile(segment["v0"], segment["v1"], segment["accel"])
        total += float(ramp.position(end - segment["at"])) * SPR
    return total


# -- the process ------------------------------------------------------------------------------


def test_cli_entry_ready_line_and_clean_exit(spawn_emulator: Spawn) -> None:
    script = Path(sys.executable).with_name("stewart")
    command = (str(script),) if script.exists() else (sys.executable, "-m", "server.cli")
    emu = spawn_emulator(command=(*command, "emulator"))
    info = emu.process.info
    assert info["pid"] == emu.process.pid
    assert os.path.islink(info["link"])
    assert os.readlink(info["link"]).startswith("/dev/pts/")
    assert Path(info["control"]).is_socket()
    host = emu.host()
    assert host.query("1R") == "*R"
    host.close()
    assert emu.process.terminate() == 0
    assert not os.path.lexists(info["link"])
    assert not os.path.lexists(info["control"])


def test_bad_arguments_exit_2(tmp_path: Path) -> None:
    module = [sys.executable, "-m", "server.emulator", "--link", str(tmp_path / "tty")]
    bad = (
        ["--time-scale", "0"],
        ["--baud", "1234"],
        ["--start-lengths", *["40"] * 6],
        ["--lifeline", "987"],
    )
    for extra in bad:
        result = subprocess.run(
            [*module, *extra], capture_output=True, text=True, timeout=20, check=False
        )
        assert result.returncode == 2, (extra, result.stderr)
        assert result.stderr.strip()
    assert not os.path.lexists(tmp_path / "tty")


def test_the_emulator_exits_when_its_lifeline_closes(tmp_path: Path) -> None:
    """However the process that started it ends, its end of the pipe closes with it."""
    link = tmp_path / "tty"
    read_end, write_end = os.pipe()
    process = subprocess.Popen(
        [sys.executable, "-m", "server.emulator", "--link", str(link), "--lifeline", str(read_end)],
        pass_fds=(read_end,),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        text=True,
    )
    os.close(read_end)
    try:
        assert process.stdout is not None
        assert json.loads(process.stdout.readline())["pid"] == process.pid
        os.write(write_end, b"x")  # what comes down the pipe is not its end
        assert wait_for(lambda: os.path.lexists(link), what="the link")
        with pytest.raises(subprocess.TimeoutExpired):
            process.wait(0.3)
        os.close(write_end)
        write_end = -1
        assert process.wait(10) == 0
        assert not os.path.lexists(link)
    finally:
        if write_end >= 0:
            os.close(write_end)
        if process.poll() is None:
            process.kill()
            process.wait()
        if process.stdout is not None:
            process.stdout.close()


def test_host_may_close_and_reopen_and_idle_costs_no_cpu(emulator: Emulator) -> None:
    def cpu_seconds() -> float:
        fields = Path(f"/proc/{emulator.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    first_echo = []
    for _ in range(5):
        host = SerialHost(emulator.link)
        start = time.monotonic()
        host.serial.write(b"1R ")
        assert host.read_exact(6) == b"1R *R\r"
        first_echo.append(time.monotonic() - start)
        host.close()
    # An open wakes the emulator (inotify): the first characters are not left waiting for a probe.
    assert sorted(first_echo)[2] < 0.02, first_echo
    before = cpu_seconds()
    time.sleep(0.5)  # a measurement window, not a synchronisation
    idle_closed = cpu_seconds() - before
    host = emulator.host()
    assert host.query("2R") == "*R"
    before = cpu_seconds()
    time.sleep(0.5)
    idle_open = cpu_seconds() - before
    assert idle_closed < 0.05 and idle_open < 0.05, (idle_closed, idle_open)
    assert emulator.state()["host_open"]


# -- the line ---------------------------------------------------------------------------------


def test_echo_of_everything_and_unknown_commands_are_ignored(host: SerialHost) -> None:
    assert host.exchange("1R ", 1) == ["*R"]
    assert host.exchange("XYZ 1Q 9R 7A5 1A1000x 1SS 1GH W 1H/ ") == []
    assert host.exchange("1R\r", 1) == ["*R"]  # CR is a delimiter too
    assert host.query("1A") == "*A100.00"
    assert host.exchange("1A\r2A ", 2) == ["*A100.00", "*A100.00"]


def test_line_time_is_ten_bit_times_per_character(emulator: Emulator, host: SerialHost) -> None:
    text = "1A100 " * 16
    start = emulator.time()
    host.exchange(text)
    elapsed = emulator.time() - start
    # The last character is taken after len(text) character times and echoed one later.
    assert elapsed >= (len(text) + 1) * CHAR_TIME
    assert elapsed < (len(text) + 1) * CHAR_TIME + 4.0  # scheduling slack, emulated seconds


def test_addressing_broadcast_and_reply_order(host: SerialHost) -> None:
    host.exchange("2A12.5 ")
    assert host.exchange("1A 2A ", 2) == ["*A100.00", "*A12.50"]
    host.exchange("V2.5 ")
    assert host.exchange("V ", 6) == ["*V2.50"] * 6
    host.exchange("3D+2000000 3G ")
    assert host.exchange("R ", 6) == ["*R", "*R", "*B", "*R", "*R", "*R"]
    host.exchange("K ")
    assert host.query("3R") == "*R"


def test_disabled_units_ignore_all_but_e(host: SerialHost) -> None:
    host.exchange("D2500 F 1E 4E A5 ")
    assert host.exchange("2R 1W3 ", 1) == ["*00000000"]  # unit 2 is deaf while disabled
    host.exchange("G E ")
    # PR is buffered: the resting units answer at once, the moving ones after their move.
    replies = host.exchange("PR ", 6)
    assert replies == [pr(0)] * 4 + [pr(2500)] * 2
    assert host.exchange("A ", 6) == ["*A5.00", *["*A100.00"] * 2, "*A5.00", *["*A100.00"] * 2]


# -- normal mode ------------------------------------------------------------------------------


def test_mn_trapezoid_and_triangle_end_exactly_with_pr_after_the_move(
    emulator: Emulator, host: SerialHost
) -> None:
    # R is immediate and overtakes the buffered PR, which answers when the move is over.
    assert host.exchange("1MN 1A50 1V2 1D+12345 1G 1PR 1R ", 2) == ["*B", pr(12345)]
    assert host.query("1W3") == w3(12345)
    assert host.query("1R") == "*R"
    trapezoid = PresetProfile(12345 / SPR, 50.0, 2.0)
    assert trapezoid.cruise_time > 0
    move = emulator.unit(1)["move"]
    assert move["ended_at"] - move["started_at"] == pytest.approx(trapezoid.duration, abs=1e-9)

    assert host.exchange("2A10 2V5 2D-3000 2G 2PR ", 1) == [pr(-3000)]
    triangle = PresetProfile(-3000 / SPR, 10.0, 5.0)
    assert triangle.cruise_time == pytest.approx(0, abs=1e-12) and triangle.peak_velocity < 5.0
    unit = emulator.unit(2)
    assert unit["move"]["ended_at"] - unit["move"]["started_at"] == pytest.approx(
        triangle.duration, abs=1e-9
    )
    assert unit["steps"] == -3000 and unit["length"] == pytest.approx(HOME[1] - 3000 * STEP)


def test_r_and_w3_while_moving_and_at_rest(emulator: Emulator, host: SerialHost) -> None:
    host.exchange("1A100 1V1 1D+250000 1G ")
    seen = []
    for _ in range(5):
        reply = host.query("1W3")
        assert re.fullmatch(r"\*[0-9A-F]{8}", reply)
        seen.append(int(reply[1:], 16))
        assert host.query("1R") == "*B"
    assert seen == sorted(seen) and seen[-1] > seen[0]
    host.exchange("1K ")
    assert host.query("1R") == "*R"
    stopped = int(host.query("1W3")[1:], 16)
    assert host.query("1W3") == w3(stopped)  # at rest: the last move's steps
    assert 0 < stopped < 250000
    assert host.exchange("1D-2500 1G 1CR ", 1) == [""]  # CR: a carriage return when reached
    assert host.query("1W3") == "*FFFFF63C"  # −2500, 32-bit two's complement
    assert host.query("1PR") == pr(stopped - 2500)
    assert host.exchange("1D0 1G 1W3 1PR ", 2) == [w3(0), pr(stopped - 2500)]  # a move of 0


def test_buffered_commands_wait_for_the_move(host: SerialHost) -> None:
    host.exchange("1A10 1V1 1D+25000 1G 1A20 ")
    assert host.query("1A") == "*A10.00"  # the report is immediate, A20 still waits
    assert host.exchange("1CR ", 1) == [""]
    assert host.query("1A") == "*A20.00"
    assert host.exchange("1PZ 1PR ", 1) == [pr(0)]
    assert host.query("1W3") == w3(25000)  # PZ zeroes the counter, not the move


def test_out_of_range_values_are_ignored(host: SerialHost) -> None:
    cases = [
        ("1A1000", "1A", "*A100.00"),
        ("1A0.001", "1A", "*A100.00"),
        ("1A999", "1A", "*A999.00"),
        ("1A0.01", "1A", "*A0.01"),
        ("1V50.01", "1V", "*V1.00"),
        ("1V50", "1V", "*V50.00"),
        ("1V0.004", "1V", "*V50.00"),
        ("1V12.5", "1V", "*V12.50"),
        ("1D+2147483649", "1D", "*D+0"),
        ("1D-2147483648", "1D", "*D-2147483648"),
        ("1LD4", "1LD", "*LD0"),
    ]
    for setting, report, expected in cases:
        host.exchange(setting + " ")
        assert host.query(report) == expected, setting


def test_setup_commands_and_absolute_positioning(host: SerialHost) -> None:
    assert host.exchange("SSA0 MPI LD0 MR25000 SSD0 #1 ") == []
    assert host.exchange("1MR 1LD ", 2) == ["*MR25000", "*LD0"]
    assert host.exchange("1MPA 1D+3000 1G 1PR ", 1) == [pr(3000)]
    assert host.exchange("1D+1000 1G 1PR ", 1) == [pr(1000)]  # MPA: D is a target
    assert host.query("1W3") == w3(-2000)
    assert host.exchange("1MPI 1D+1000 1G 1PR ", 1) == [pr(2000)]


def test_echo_off_breaks_the_chain(host: SerialHost) -> None:
    host.serial.write(b"6SSA1 1R 6SSA0 ")
    assert host.read_exact(6) == b"6SSA1 "  # its own delimiter still passed; then silence
    assert host.exchange("1R ", 1) == ["*R"]  # unit 6 got SSA0 although nothing came back


# -- continuous mode --------------------------------------------------------------------------


def test_mc_ramp_hold_and_v0_stop(emulator: Emulator, host: SerialHost) -> None:
    assert host.exchange("2MC 2A1 2V2 2G 2R ", 1) == ["*B"]  # ramping (2 s) is busy
    host.exchange("2K ")
    # The buffer moves on once V is reached: CR answers at the end of the ramp.
    assert host.exchange("1MC 1A10 1V2 1G 1CR ", 1) == [""]
    unit = emulator.unit(1)
    assert unit["velocity"] == 2.0 and unit["moving"] and not unit["busy"]
    assert host.query("1R") == "*R"  # holding V is not busy
    first = int(host.query("1W3")[1:], 16)
    wait_for(lambda: int(host.query("1W3")[1:], 16) > first, what="W3 to grow while holding")
    assert host.exchange("1V0 1G 1CR ", 1) == [""]
    unit = emulator.unit(1)
    assert unit["velocity"] == 0.0 and not unit["moving"]
    move = unit["move"]
    hold, stop = move["segments"]
    assert (hold["v0"], hold["v1"], stop["v0"], stop["v1"]) == (0.0, 2.0, 2.0, 0.0)
    assert move["ended_at"] - stop["at"] == pytest.approx(0.2, abs=1e-9)
    expected = int(whole_steps(travelled(move["segments"], move["ended_at"])))
    assert unit["w3"] == unit["position"] == expected
    assert host.query("1W3") == w3(expected) and host.query("1PR") == pr(expected)


def test_h_during_motion_is_ignored(emulator: Emulator, host: SerialHost) -> None:
    assert host.exchange("1MC 1A50 1V1 1H+ 1G 1CR ", 1) == [""]
    assert host.exchange("1H- 1V3 1G 1CR ", 1) == [""]
    assert emulator.unit(1)["velocity"] == 3.0  # still +: H waits for rest
    assert host.exchange("1V0 1G 1CR ", 1) == [""]
    assert host.exchange("1V1 1G 1CR ", 1) == [""]
    assert emulator.unit(1)["velocity"] == -1.0  # from rest, H- applies
    host.exchange("1K ")
    # In MN only the sign of D sets the direction.
    assert host.exchange("2H- 2D+1000 2G 2PR ", 1) == [pr(1000)]


# -- stopping ---------------------------------------------------------------------------------


def test_s_decelerates_and_clears_the_buffer(emulator: Emulator, host: SerialHost) -> None:
    host.exchange("1A2 1V2 1D+500000 1G 1PR ")
    assert emulator.wait_unit(1, lambda u: u["velocity"] == 2.0, "cruise")["buffered"] == 1
    before = emulator.time()
    assert host.exchange("1S 1R ", 1) == ["*B"]  # decelerating at A: 1 s at 2 rev/s²
    after = emulator.time()
    assert emulator.unit(1)["buffered"] == 0  # the PR waiting for the move is gone
    host.wait_reply("1R", "*R")
    unit = emulator.unit(1)
    stop = unit["move"]["segments"][-1]
    assert stop["phase"] == "stop" and before <= stop["at"] <= after
    assert unit["move"]["ended_at"] - stop["at"] == pytest.approx(1.0, abs=1e-9)
    assert unit["w3"] == int(whole_steps(stop["base"] + SPR * 1.0))  # v²/2A = 1 rev more
    assert unit["w3"] < 500000


def test_k_stops_at_once(emulator: Emulator, host: SerialHost) -> None:
    host.exchange("2A2 2V2 2D+500000 2G ")
    emulator.wait_unit(2, lambda u: u["velocity"] == 2.0, "cruise")
    before = emulator.time()
    host.exchange("2K ")
    after = emulator.time()
    assert host.query("2R") == "*R"
    unit = emulator.unit(2)
    ended = unit["move"]["ended_at"]
    assert before <= ended <= after
    profile = PresetProfile(500000 / SPR, 2.0, 2.0)
    started = unit["move"]["started_at"]
    assert unit["w3"] == int(whole_steps(float(profile.position(ended - started)) * SPR))
    assert host.query("2W3") == w3(unit["w3"])


# -- switches ---------------------------------------------------------------------------------


def test_limits_stop_the_unit_and_show_in_ra(spawn_emulator: Spawn) -> None:
    starts = [GEOMETRY.leg_max - 0.01, GEOMETRY.leg_min + 0.004, *HOME[2:]]
    emu = spawn_emulator(start_lengths=starts)
    host = emu.host()
    cw = first_step_at_or_above(starts[0], GEOMETRY.leg_max)
    ccw = last_step_at_or_below(starts[1], GEOMETRY.leg_min)
    assert host.query("1RA") == "*@"
    host.exchange("1D+5000 1G 1PR ")  # the PR waits for the move …
    host.wait_reply("1R", "*S")  # … which the CW limit ends as K does: attention, buffer cleared
    assert emu.unit(1)["buffered"] == 0
    assert host.query("1PR") == pr(cw)
    assert host.exchange("1D-100000 1G 1R ", 1) == ["*C"]  # busy and attention
    host.exchange("1K 1D+100000 1G ")
    host.wait_reply("1R", "*S")
    assert host.query("1PR") == pr(cw)
    assert host.query("1RA") == "*E"  # ended by the CW limit, CW limit on now
    assert host.query("1R") == "*R"  # RA cleared the attention
    # On the switch it cannot move further into it: the G ends at once.
    assert host.exchange("1D+10 1G 1R 1PR ", 2) == ["*S", pr(cw)]
    assert host.exchange("1D-2000 1G 1PR ", 1) == [pr(cw - 2000)]
    assert host.query("1RA") == "*@"

    host.exchange("2D-900 2G ")
    host.wait_reply("2R", "*S")
    assert host.query("2PR") == pr(ccw)
    assert host.query("2RA") == "*J"  # ended by CCW, CCW on now
    assert host.exchange("2LD2 2D-100 2G 2PR ", 1) == [pr(ccw - 100)]  # CCW disabled
    assert host.query("2RA") == "*H"
    unit = emu.unit(2)
    assert unit["limits"] == {"cw_on": False, "ccw_on": True, "stopped_by": None}
    assert unit["length"] < GEOMETRY.leg_min


def test_go_home_ends_on_the_home_switch(spawn_emulator: Spawn) -> None:
    starts = [HOME[0] - 0.05, HOME[1] + 0.05, HOME[2], HOME[3], *HOME[4:]]
    emu = spawn_emulator(start_lengths=starts)
    host = emu.host()
    homes = [first_step_at_or_above(s, h) for s, h in zip(starts, HOME, strict=True)]
    assert host.exchange("1GH2 1R ", 1) == ["*B"]
    host.wait_reply("1R", "*R")
    assert host.query("1PR") == pr(homes[0])
    assert host.exchange("2GH-2 2PR ", 1) == [pr(homes[1])]
    assert host.exchange("3GH-2 3PR ", 1) == [pr(0)]
    for address in (1, 2, 3):
        unit = emu.unit(address)
        assert unit["home_switch"] and unit["length"] - HOME[address - 1] < STEP
        phases = [s["phase"] for s in unit["move"]["segments"]]
        assert phases == ["seek", "brake", "return"]
        assert host.query(f"{address}RA") == "*@"
    # On the switch and seeking +: it never changes that way, so the CW limit turns it round.
    assert host.exchange("4GH10 4PR ", 1, timeout=20) == [pr(0)]
    unit = emu.unit(4)
    assert [s["phase"] for s in unit["move"]["segments"]] == ["seek", "seek", "brake", "return"]
    assert unit["move"]["segments"][1]["anchor"] == first_step_at_or_above(
        HOME[3], GEOMETRY.leg_max
    )
    assert host.query("4RA") == "*@" and host.query("4R") == "*R"


def test_z_resets_and_breaks_the_chain_for_a_second(emulator: Emulator, host: SerialHost) -> None:
    host.exchange("1D+1000 1G 1CR 2A5 6A5 ", 1)
    host.serial.write(b"6Z 2A7 ")  # 2A7 is taken while unit 6 resets
    assert host.read_exact(3) == b"6Z "
    emulator.wait_unit(6, lambda u: not u["resetting"], "unit 6 to come back")
    # Unit 2 is before the break and obeyed; nothing came back; unit 6 has its defaults.
    assert host.exchange("2A 6A ", 2) == ["*A7.00", "*A100.00"]
    assert host.exchange("6R 6RA 6R ", 3) == ["*S", "*@", "*R"]

    host.serial.write(b"1Z 2A9 ")  # unit 2 is after the break: it never hears 2A9
    assert host.read_exact(3) == b"1Z "
    emulator.wait_unit(1, lambda u: not u["resetting"], "unit 1 to come back")
    assert host.exchange("2A 1A 1PR ", 3) == ["*A7.00", "*A100.00", pr(0)]
    unit = emulator.unit(1)
    assert unit["steps"] == 1000 and unit["position"] == 0  # the leg did not move; counter 0


# -- control channel --------------------------------------------------------------------------


def test_drop_and_garble(emulator: Emulator, host: SerialHost) -> None:
    emulator.request("drop", count=3)
    host.serial.write(b"1R ")
    assert host.read_exact(3) == b"*R\r"  # the echo "1R " was lost
    emulator.request("garble", count=2)
    host.serial.write(b"1R ")
    assert host.read_exact(6) == b"?r *R\r"
    assert host.exchange("1R ", 1) == ["*R"]


def test_mute_slow_and_clear(emulator: Emulator, host: SerialHost) -> None:
    emulator.request("mute", unit=1, on=True)
    assert host.exchange("1R 2W3 ", 1) == ["*00000000"]  # echoed but not answered
    emulator.request("mute", unit=1, on=False)
    assert host.exchange("1R ", 1) == ["*R"]

    emulator.request("slow", unit=2, delay=2.0)
    start = emulator.time()
    assert host.exchange("2R 1W3 ", 2) == ["*00000000", "*R"]
    assert emulator.time() - start >= 2.0
    emulator.request("slow", unit=2, delay=0)
    assert host.exchange("2R 1W3 ", 2) == ["*R", "*00000000"]

    emulator.request("mute", unit=3)
    emulator.request("slow", unit=4, delay=5.0)
    state = emulator.request("drop", count=100)
    assert state["faults"] == {"drop": 100, "garble": 0, "mute": [3], "slow": {"4": 5.0}}
    cleared = emulator.request("clear")
    assert cleared["faults"] == {"drop": 0, "garble": 0, "mute": [], "slow": {}}
    assert host.exchange("3R 4R ", 2) == ["*R", "*R"]


def test_trip_stops_like_kill(emulator: Emulator, host: SerialHost) -> None:
    assert host.exchange("3MC 3A50 3V1 3G 3CR ", 1) == [""]
    assert host.exchange("3PR ", 1)[0].startswith("*+")  # holding: the buffer moves on
    state = emulator.request("trip", unit=3, direction="+")
    unit = state["units"][2]
    assert not unit["moving"] and unit["limits"]["stopped_by"] == "+"
    assert host.exchange("3R 3RA 3R ", 3) == ["*S", "*A", "*R"]


def test_reset_op_is_a_z(emulator: Emulator, host: SerialHost) -> None:
    host.exchange("4A5 4D+1000 4G 4CR ", 1)
    unit = emulator.request("reset", unit=4)["units"][3]
    assert unit["resetting"] and unit["A"] == 100.0
    emulator.wait_unit(4, lambda u: not u["resetting"], "unit 4 to come back")
    assert host.exchange("4R 4PR ", 2) == ["*S", pr(0)]
    assert emulator.unit(4)["steps"] == 1000


def test_vanish_and_clear_brings_it_back(emulator: Emulator, host: SerialHost) -> None:
    host.exchange("5D+777 5G 5CR ", 1)
    state = emulator.request("vanish", seconds=500)
    assert state["vanished"] and not os.path.lexists(emulator.link)
    with pytest.raises(serial.SerialException):
        host.serial.write(b"1R ")
        host.serial.read(10)
    emulator.request("clear")
    assert os.readlink(emulator.link).startswith("/dev/pts/")
    again = emulator.host()
    assert again.query("5W3") == w3(777)  # units kept their state


def test_vanish_comes_back_by_itself(emulator: Emulator, host: SerialHost) -> None:
    host.exchange("1MC 1A50 1V1 1G 1CR ", 1)
    state = emulator.request("vanish", seconds=1.0)
    gone_at = state["time"]
    wait_for(lambda: os.path.lexists(emulator.link), what="the link to come back")
    back = emulator.state()
    assert not back["vanished"] and back["time"] >= gone_at + 1.0
    again = emulator.host()
    assert again.query("1R") == "*R"
    assert emulator.unit(1)["velocity"] == 1.0  # motion went on while the port was away


def test_control_errors_and_state(emulator: Emulator) -> None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(5)
        sock.connect(str(emulator.process.control))
        sock.sendall(
            b'{"op": "nope"}\n[1]\nnot json\n{"op": "mute", "unit": 9}\n'
            b'{"op": "trip", "unit": 1, "direction": "x"}\n{"op": "drop", "count": -1}\n'
            b'{"op": "state"}\n'
        )
        data = b""
        while data.count(b"\n") < 7:
            chunk = sock.recv(65536)
            assert chunk
            data += chunk
    replies = [json.loads(line) for line in data.splitlines()]
    assert [r["ok"] for r in replies] == [False] * 6 + [True]
    assert all(r["error"] for r in replies[:6])
    state = replies[-1]
    assert state["time"] > 0 and not state["vanished"] and state["baud"] == 9600
    assert state["time_scale"] == TIME_SCALE
    assert set(state["lateness"]) == {"writes", "max_ms", "over_5ms"}
    unit = state["units"][0]
    for key in ("mode", "A", "V", "position", "velocity", "busy", "limits", "length"):
        assert key in unit
    assert unit["length"] == pytest.approx(HOME[0])


def test_module_entry_accepts_a_config_and_baud(spawn_emulator: Spawn, tmp_path: Path) -> None:
    config = tmp_path / "console.toml"
    config.write_text("[geometry]\nleg_max = 30.0\n\n[serial]\nbaud = 38400\n")
    emu = spawn_emulator(config_path=config)
    assert emu.process.info["baud"] == 38400
    host = SerialHost(emu.link, 38400)
    emu.hosts.append(host)
    start = emu.time()
    text = "1A100 " * 16
    host.exchange(text)
    assert emu.time() - start >= (len(text) + 1) * 10 / 38400
    cw = first_step_at_or_above(HOME[0], 30.0)
    host.exchange("1A999 1V50 1D+2000000 1G ")
    host.wait_reply("1R", "*S")
    assert host.query("1PR") == pr(cw)
