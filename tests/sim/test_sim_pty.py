"""The virtual printer over a real pseudo-terminal: the CLI, raw bytes, e-stop while heating, keep-alive,
auto-report, the time scale and the trace file."""

from __future__ import annotations

import time
from pathlib import Path

from simhost import PtyHost

from pentaslice_sim import FaultPlan, FirmwareConfig, SimOptions, read_trace
from pentaslice_sim.testing import serve_in_thread, spawn_sim


def stream(host: PtyHost, commands: list[str]) -> tuple[int, list[str]]:
    """One line in flight from line 1; a Resend sends that line again. Returns (resends, every answer)."""
    resends, index, everything = 0, 0, []
    while index < len(commands):
        answers = host.command(index + 1, commands[index])
        everything.extend(answers)
        resend = next((int(line[7:]) for line in answers if line.startswith("Resend:")), None)
        resends += resend is not None
        index = index + 1 if resend is None else resend - 1
    return resends, everything


def test_the_cli_runs_a_noisy_print_every_line_once_in_order(tmp_path: Path) -> None:
    trace = tmp_path / "trace.tsv"
    moves = [f"G1 X{i % 90}.5 Y{i % 70} E{i * 0.01:.2f} F3000" for i in range(3000)]
    commands = ["M115", "M104 S210", "M109 S210", *moves, "M400"]
    with spawn_sim("--time-scale", "0", "--corrupt", "0.05", "--seed", "3", trace=trace) as sim:
        assert sim.port.startswith("/dev/")
        with PtyHost(sim.port) as host:
            resends, answers = stream(host, commands)
        assert sim.stop() == 0
    assert any(line.startswith("FIRMWARE_NAME:Marlin") and "AXIS_COUNT:5" in line for line in answers)
    assert "echo: cold extrusion prevented" not in answers
    assert 80 <= resends <= 250  # about 5 %
    executed = read_trace(trace)
    assert [number for number, _ in executed] == list(range(1, len(commands) + 1))
    assert [text for _, text in executed] == commands


def test_the_host_reads_the_bytes_unchanged() -> None:
    with serve_in_thread(SimOptions(time_scale=0.0)) as printer, PtyHost(printer.port) as host:
        host.send("M105")
        assert host.read_raw(2.0) == b"ok T:25.0 /0.0 B:25.0 /0.0 @:0 B@:0\n"  # LF only, no echo


def test_m112_stops_a_heating_wait_at_once_and_nothing_answers_after(tmp_path: Path) -> None:
    trace = tmp_path / "trace.tsv"
    options = SimOptions(trace=trace, time_scale=1.0, firmware=FirmwareConfig(heat_rate_c_s=1.0))
    with serve_in_thread(options) as printer, PtyHost(printer.port) as host:
        host.send_numbered(1, "M109 S210")  # minutes at 1 °C/s
        assert host.line(2.0).endswith("W:?")
        sent = time.monotonic()
        host.send("M112")
        assert host.line(1.0) == "echo:M112 Shutdown"
        assert host.line(1.0) == "Error:Printer halted. kill() called!"
        assert time.monotonic() - sent < 0.5
        host.send_numbered(2, "M105")
        assert host.silent_for(0.5)
        assert printer.firmware.halted
    assert read_trace(trace) == [(1, "M109 S210")]


def test_long_commands_keep_the_host_alive_and_m155_reports_temperatures() -> None:
    with serve_in_thread(SimOptions(time_scale=1.0)) as printer, PtyHost(printer.port) as host:
        assert host.command(1, "M155 S1") == ["ok"]
        started = time.monotonic()
        answers = host.command(2, "G4 P2300", timeout_s=4.0)
        elapsed = time.monotonic() - started
        assert answers.count("echo:busy: processing") == 1  # at 2 s
        assert sum(line.startswith(" T:25.0 /0.0 B:25.0 /0.0") for line in answers) == 2  # at 1 s and 2 s
        assert answers[-1] == "ok"
        assert 2.2 < elapsed < 3.5
        assert printer.firmware.autoreport_interval_s == 1.0


def test_the_time_scale_speeds_up_simulated_time() -> None:
    with serve_in_thread(SimOptions(time_scale=0.01)) as printer, PtyHost(printer.port) as host:
        assert host.command(1, "G1 X100 F60") == ["ok"]  # 100 simulated seconds: the ok comes at once
        started = time.monotonic()
        assert host.command(2, "M400", timeout_s=5.0) == ["ok"]
        assert 0.8 < time.monotonic() - started < 2.5  # about 1 real second
        assert printer.firmware.motion.position["X"] == 100.0


def test_the_trace_is_written_while_running(tmp_path: Path) -> None:
    trace = tmp_path / "trace.tsv"
    with serve_in_thread(SimOptions(trace=trace, time_scale=0.0)) as printer, PtyHost(printer.port) as host:
        for number, command in enumerate(["M110 N0", "G28", "G1 X1 Y1"]):
            assert host.command(number, command) == ["ok"]
        host.send("M105 ; no line number")
        host.until_ok()
        time.sleep(0.8)
        assert trace.read_text() == "0\tM110 N0\n1\tG28\n2\tG1 X1 Y1\n-\tM105\n"
        assert not printer.firmware.halted


def test_a_host_can_close_and_open_the_port_again() -> None:
    with serve_in_thread(SimOptions(time_scale=0.0)) as printer:
        with PtyHost(printer.port) as host:
            assert host.command(0, "M110 N0") == ["ok"]
            assert host.command(1, "G1 X5") == ["ok"]
        with PtyHost(printer.port) as host:
            assert host.command(2, "M114") == ["X:5.00 Y:0.00 Z:0.00 A:0.00 C:0.00 E:0.00 Count X:400 Y:0 Z:0 A:0 C:0",
                                               "ok"]


def test_advanced_ok_lets_a_host_keep_several_lines_in_flight() -> None:
    options = SimOptions(time_scale=0.0, firmware=FirmwareConfig(advanced_ok=True))
    with serve_in_thread(options) as printer, PtyHost(printer.port) as host:
        assert host.command(0, "M110 N0") == ["ok N0 P16 B3"]
        for number in range(1, 4):
            host.send_numbered(number, f"G1 X{number}")
        answers = [host.line() for _ in range(3)]
        # B: free command-queue slots when each ok leaves, so it depends on how the lines arrived
        assert [answer.rsplit(" ", 1)[0] for answer in answers] == ["ok N1 P16", "ok N2 P16", "ok N3 P16"]
        assert all(answer.rsplit(" ", 1)[1] in ("B1", "B2", "B3") for answer in answers)
        assert printer.firmware.motion.position["X"] == 3.0


def test_the_corrupted_share_holds_over_the_wire() -> None:
    options = SimOptions(time_scale=0.0, faults=FaultPlan(corrupt_ratio=0.02, seed=11))
    with serve_in_thread(options) as printer, PtyHost(printer.port) as host:
        resends, _ = stream(host, [f"G1 X{i % 50} Y{i % 20}" for i in range(2000)])
        assert printer.firmware.faults is not None
        assert resends == printer.firmware.faults.corrupted
        assert 20 <= resends <= 70
