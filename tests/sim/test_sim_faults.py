"""Injected faults: a noisy wire, a lost ok, a stall, a disconnect; in the firmware and over a real pty."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from simhost import HostClosed, PtyHost

from pentaslice_sim import FaultPlan, Firmware, FirmwareConfig, SimOptions, with_checksum
from pentaslice_sim.faults import Disconnect, Faults, Stall
from pentaslice_sim.testing import serve_in_thread, spawn_sim


def make(plan: FaultPlan) -> Firmware:
    return Firmware(FirmwareConfig(instant=True), plan)


def stream(firmware: Firmware, commands: list[str]) -> tuple[int, list[str]]:
    """A host loop without a pty: one line in flight, a Resend sends that line again. (resends, answers)."""
    resends, answers, index = 0, [], 0
    while index < len(commands):
        firmware.receive((with_checksum(index + 1, commands[index]) + "\n").encode(), 0.0)
        firmware.run(0.0)
        out = [str(line) for line in firmware.take_output()]
        answers.extend(out)
        resend = next((int(line[7:]) for line in out if line.startswith("Resend:")), None)
        if resend is None:
            index += 1
        else:
            resends += 1
            index = resend - 1
    return resends, answers


def moves(count: int) -> list[str]:
    return [f"G1 X{i % 100} Y{i % 37}.5 F3000" for i in range(count)]


def test_a_corrupted_line_is_answered_like_a_noisy_wire() -> None:
    fw = make(FaultPlan(corrupt_ratio=1.0))
    for _ in range(50):
        fw.receive((with_checksum(1, "G1 X10 Y20 F3000") + "\n").encode(), 0.0)
        fw.run(0.0)
        assert fw.take_output() == ["Error:checksum mismatch, Last Line: 0", "Resend: 1", "ok"]
    fw.receive(b"M105\n", 0.0)  # lines without a number are never touched
    fw.run(0.0)
    assert [str(line) for line in fw.take_output()] == ["ok T:25.0 /0.0 B:25.0 /0.0 @:0 B@:0"]


def test_an_emergency_stop_is_never_corrupted() -> None:
    fw = make(FaultPlan(corrupt_ratio=1.0))
    fw.receive((with_checksum(1, "M112") + "\n").encode(), 0.0)
    assert fw.halted


def test_corruption_hits_its_share_repeatably_and_every_line_still_runs_once() -> None:
    commands = moves(5000)
    runs = []
    for seed in (7, 7, 8):
        fw = make(FaultPlan(corrupt_ratio=0.02, seed=seed))
        resends, answers = stream(fw, commands)
        assert [number for number, _ in fw.take_trace()] == list(range(1, 5001))
        assert all(answer == "ok" or answer.startswith(("Error:checksum", "Resend:")) for answer in answers)
        runs.append((resends, answers))
    assert runs[0] == runs[1]  # the same seed corrupts the same lines
    assert runs[0] != runs[2]
    assert 60 <= runs[0][0] <= 150  # about 2 % of 5000 lines plus their own resends


@pytest.mark.parametrize("line", [b"N1 G1 X10*99", b"N12345 G1 X1 Y2 E0.5 F3000*12", b"N3*40", b"N4 G28"])
def test_corrupt_alters_exactly_one_byte_and_keeps_the_line_number(line: bytes) -> None:
    faults = Faults(FaultPlan(corrupt_ratio=1.0, seed=1))
    for _ in range(20):
        altered = faults.on_wire(line)
        assert len(altered) == len(line)
        assert sum(a != b for a, b in zip(altered, line, strict=True)) == 1
        assert altered.split(b" ")[0] == line.split(b" ")[0] or b" " not in line


def test_dropped_ok_line_still_runs() -> None:
    fw = make(FaultPlan(drop_ok_at=frozenset({3})))
    answers = []
    for number in range(1, 6):
        fw.receive((with_checksum(number, f"G1 X{number}") + "\n").encode(), 0.0)
        fw.run(0.0)
        answers.append(fw.take_output())
    assert answers == [["ok"], ["ok"], [], ["ok"], ["ok"]]
    assert [number for number, _ in fw.take_trace()] == [1, 2, 3, 4, 5]


def test_stall_and_disconnect_markers_sit_where_the_ok_would() -> None:
    fw = make(FaultPlan(stall_at=(2, 1.5), disconnect_at=4))
    outputs = []
    for number in range(1, 6):
        fw.receive((with_checksum(number, f"G1 X{number}") + "\n").encode(), 0.0)
        fw.run(0.0)
        outputs.extend(fw.take_output())
    assert outputs == ["ok", Stall(1.5), "ok", "ok", Disconnect()]
    assert fw.disconnected
    assert [number for number, _ in fw.take_trace()] == [1, 2, 3, 4]


def test_stall_over_a_pty_says_nothing_for_its_seconds() -> None:
    options = SimOptions(time_scale=0.0, faults=FaultPlan(stall_at=(2, 0.6)))
    with serve_in_thread(options) as printer, PtyHost(printer.port) as host:
        assert host.command(1, "G28") == ["ok"]
        sent = time.monotonic()
        host.send_numbered(2, "G1 X1")
        assert host.silent_for(0.45)
        assert host.until_ok() == ["ok"]
        assert time.monotonic() - sent >= 0.6
        assert host.command(3, "G1 X2") == ["ok"]


def test_dropped_ok_over_a_pty_recovers_by_resending() -> None:
    options = SimOptions(time_scale=0.0, faults=FaultPlan(drop_ok_at=frozenset({2})))
    with serve_in_thread(options) as printer, PtyHost(printer.port) as host:
        assert host.command(1, "G1 X1") == ["ok"]
        host.send_numbered(2, "G1 X2")
        assert host.silent_for(0.3)  # the host times out...
        assert host.command(2, "G1 X2") == [  # ...and sends the line again: Marlin says it has it
            "Error:Line Number is not Last Line Number+1, Last Line: 2", "Resend: 3", "ok"]
        assert host.command(3, "G1 X3") == ["ok"]
        assert printer.firmware.motion.position["X"] == 3.0


def test_disconnect_closes_the_pty_after_the_line_and_exits_zero(tmp_path: Path) -> None:
    trace = tmp_path / "trace.tsv"
    with spawn_sim("--time-scale", "0", "--disconnect-at", "3", trace=trace) as sim:
        with PtyHost(sim.port) as host:
            assert host.command(0, "M110 N0") == ["ok"]
            assert host.command(1, "G28") == ["ok"]
            assert host.command(2, "G1 X1") == ["ok"]
            host.send_numbered(3, "G1 X2")
            with pytest.raises(HostClosed):
                host.line(timeout_s=3.0)
        assert sim.process.wait(5.0) == 0
        assert sim.trace() == [(0, "M110 N0"), (1, "G28"), (2, "G1 X1"), (3, "G1 X2")]
