"""The streamer against the real virtual printer (``pentaslice-sim`` subprocess on a pty).

Every check reads the printer's own trace of executed lines: the file's lines (each one unique, so
our own lines are told apart) must appear exactly once and in order, whatever the wire did.
"""

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from pentaslice_agent.checkpoint import read_checkpoint
from pentaslice_agent.job import JobConfig
from pentaslice_agent.protocol import ProtocolConfig
from pentaslice_agent.streamer import PrinterConnectError, Streamer, StreamerConfig, StreamResult
from pentaslice_agent.transport import SerialTransport
from pentaslice_agent.watchdog import WatchdogConfig
from pentaslice_contracts.farm import AgentCommand
from pentaslice_sim.testing import SimProcess, spawn_sim

PREAMBLE = ["G28", "G90", "M83", "G1 Z0.3 F720"]
FAST = StreamerConfig(protocol=ProtocolConfig(ok_timeout_s=0.3, silent_timeout_s=5.0))


def write_gcode(path: Path, lines: int, layers: int = 10, preamble: list[str] = PREAMBLE) -> list[str]:
    """A file of ``lines`` unique moves (each its own feedrate) in ``layers`` layers; its sendable lines."""
    out = [f";LAYER_COUNT:{layers}", *preamble]
    body = [f"G1 X{i % 200}.{i % 10} Y{(i // 200) % 200}.5 F{1000 + i}" for i in range(lines)]
    per = max(1, lines // layers)
    for i, line in enumerate(body):
        if i % per == 0 and i // per < layers:
            out += [f";LAYER:{i // per}", f";Z:{0.3 + 0.2 * (i // per):.1f}"]
        out.append(line + (" ; a comment" if i % 5 == 0 else ""))
    path.write_text("\n".join(out) + "\n")
    return [*preamble, *body]


def file_lines_executed(sim: SimProcess, sendable: list[str]) -> list[str]:
    """The file's lines in the trace: the preamble where it stands (after M110, M115 and M155 or not),
    then every unique move wherever it stands (our own lines are in between)."""
    texts = [text for _, text in sim.trace()]
    start = texts.index(sendable[0])
    moves = {line for line in sendable if line.startswith("G1 X")}
    preamble = [line for line in sendable if line not in moves]
    head = texts[start : start + len(preamble)]
    return head + [text for text in texts[start + len(preamble) :] if text in moves]


def trace_texts(sim: SimProcess) -> list[str]:
    return [text for _, text in sim.trace()]


@contextmanager
def printer(tmp_path: Path, *flags: str, config: StreamerConfig = FAST) -> Iterator[tuple[SimProcess, Streamer]]:
    with spawn_sim(*flags, trace=tmp_path / "trace.tsv") as sim:
        streamer = Streamer(SerialTransport(sim.port), config)
        streamer.connect()
        try:
            yield sim, streamer
        finally:
            streamer.close()


def stopped(sim: SimProcess) -> None:
    """Stop the printer so its trace file is complete."""
    sim.stop()


def run_in_thread(streamer: Streamer, *args: Path) -> Callable[[float], StreamResult]:
    """Start ``run`` in a thread; returns a function that waits for its result."""
    results: list[StreamResult] = []
    thread = threading.Thread(target=lambda: results.append(streamer.run(*args)), daemon=True)
    thread.start()

    def result(timeout_s: float) -> StreamResult:
        thread.join(timeout_s)
        assert results, f"the print did not end within {timeout_s} s"
        return results[0]

    return result


def wait_for(condition: Callable[[], object], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        time.sleep(0.01)


def test_100k_lines_with_2_percent_garbled_run_exactly_once_in_order(tmp_path: Path) -> None:
    sendable = write_gcode(tmp_path / "big.gcode", 100_000, layers=100)
    with printer(tmp_path, "--time-scale", "0", "--corrupt", "0.02", "--seed", "7") as (sim, streamer):
        result = streamer.run(tmp_path / "big.gcode", tmp_path / "checkpoint.json")
        stopped(sim)
    assert (result.state, result.reason) == ("done", None)
    trace = sim.trace()
    assert [number for number, _ in trace] == list(range(len(trace))), "the printer took every N once, in order"
    assert file_lines_executed(sim, sendable) == sendable
    assert result.resends > 1000, "the wire was noisy: about 2 % of 100,000 lines went twice"
    assert result.checkpoint.line == len(sendable) and result.checkpoint.layer == 100
    assert read_checkpoint(tmp_path / "checkpoint.json") == result.checkpoint
    assert (result.progress.percent, result.progress.layer, result.progress.layers_total) == (100.0, 100, 100)


def test_a_dropped_ok_is_recovered_by_the_timeout_without_losing_or_repeating(tmp_path: Path) -> None:
    sendable = write_gcode(tmp_path / "part.gcode", 3000)
    with printer(tmp_path, "--time-scale", "0", "--drop-ok-at", "500,501,2000") as (sim, streamer):
        result = streamer.run(tmp_path / "part.gcode")
        stopped(sim)
    assert result.state == "done"
    assert file_lines_executed(sim, sendable) == sendable
    assert result.resends == 3


def test_a_stall_longer_than_the_ok_timeout_does_not_repeat_the_line(tmp_path: Path) -> None:
    """The probes sent during the stall are refused afterwards; their refusals are not taken for a
    garbled next line, so no line runs twice and the wire is back to one line in flight."""
    sendable = write_gcode(tmp_path / "part.gcode", 3000)
    with printer(tmp_path, "--time-scale", "0", "--stall-at", "1000:1.0") as (sim, streamer):
        result = streamer.run(tmp_path / "part.gcode")
        stopped(sim)
    assert result.state == "done"
    assert file_lines_executed(sim, sendable) == sendable
    assert 1 <= result.resends <= 4


def test_a_disconnect_mid_print_leaves_it_interrupted_with_its_checkpoint(tmp_path: Path) -> None:
    sendable = write_gcode(tmp_path / "part.gcode", 5000, layers=10)
    checkpoint = tmp_path / "checkpoint.json"
    # N1 M115, N2 M155 S1, then file line k is N k+2: the printer executes line 3000 and goes
    with printer(tmp_path, "--time-scale", "0", "--disconnect-at", "3002") as (sim, streamer):
        result = streamer.run(tmp_path / "part.gcode", checkpoint)
        sim.process.wait(5)
    assert result.state == "interrupted"
    assert result.reason is not None and result.reason.kind == "disconnected"
    assert file_lines_executed(sim, sendable) == sendable[:3000]
    assert result.checkpoint.line == 2999, "line 3000 ran, but its ok never came: the last acknowledged is 2999"
    assert result.checkpoint.layer == 6 and result.checkpoint.z_mm == pytest.approx(1.3)
    assert read_checkpoint(checkpoint) == result.checkpoint
    assert not streamer.connected
    with pytest.raises(RuntimeError, match="connect"):
        streamer.run(tmp_path / "part.gcode")  # never resumed by itself


def test_pause_parks_keeps_heaters_and_resume_returns_to_where_it_was(tmp_path: Path) -> None:
    sendable = write_gcode(tmp_path / "part.gcode", 20_000)
    checkpoint = tmp_path / "checkpoint.json"
    with printer(tmp_path, "--time-scale", "0") as (sim, streamer):
        result = run_in_thread(streamer, tmp_path / "part.gcode", checkpoint)
        wait_for(lambda: streamer.progress().line >= 2000, 20, "2000 lines")
        assert streamer.command(AgentCommand.PAUSE)
        wait_for(lambda: streamer.print_state == "paused", 5, "the pause to be taken")
        wait_for(lambda: streamer.parked, 10, "the head to park")
        paused_at = streamer.progress().line
        time.sleep(0.8)
        assert streamer.progress().line == paused_at, "nothing of the file goes while paused"
        assert read_checkpoint(checkpoint) is not None and read_checkpoint(checkpoint).line == paused_at  # type: ignore[union-attr]
        assert streamer.command(AgentCommand.RESUME)
        final = result(30)
        stopped(sim)
    assert final.state == "done"
    assert file_lines_executed(sim, sendable) == sendable
    texts = trace_texts(sim)
    locate = texts.index("M114")
    before = texts[locate - 1]  # the last file line before the pause: where the head was
    x, y = (word[1:] for word in before.split()[1:3])
    park = texts[locate + 1 : locate + 6]
    assert park == ["G90", "M83", "G1 E-1 F1800", "G1 Z5.3 F600", "G1 X0 Y0 F6000"]
    back = texts[locate + 6 :]
    back = back[next(i for i, text in enumerate(back) if text.startswith("G90")) :][:8]
    assert back == ["G90", "M83", f"G1 X{float(x):g} Y{float(y):g} F6000", "G1 Z0.3 F600", "G1 E1 F1800",
                    "G90", "M83", f"G1 F{before.split('F')[-1]}"]
    assert [t for t in texts[locate:] if t.startswith(("M104", "M140"))] == [], "heaters untouched"


def test_cancel_stops_the_file_turns_heaters_off_and_lifts(tmp_path: Path) -> None:
    sendable = write_gcode(tmp_path / "part.gcode", 20_000)
    with printer(tmp_path, "--time-scale", "0") as (sim, streamer):
        result = run_in_thread(streamer, tmp_path / "part.gcode")
        wait_for(lambda: streamer.progress().line >= 1000, 20, "1000 lines")
        assert streamer.command(AgentCommand.CANCEL)
        final = result(10)
        stopped(sim)
    assert final.state == "canceled" and final.reason is not None and final.reason.kind == "canceled"
    executed = file_lines_executed(sim, sendable)
    assert 1000 <= len(executed) < len(sendable) and executed == sendable[: len(executed)]
    assert final.checkpoint.line == len(executed)
    assert trace_texts(sim)[-6:] == ["M104 T0 S0", "M140 S0", "M107", "G91", "G1 Z5 F600", "G90"]


def test_an_emergency_stop_goes_at_once_even_while_waiting_for_an_ok(tmp_path: Path) -> None:
    write_gcode(tmp_path / "part.gcode", 100, preamble=["G4 S30"])
    with printer(tmp_path, "--time-scale", "1") as (sim, streamer):
        result = run_in_thread(streamer, tmp_path / "part.gcode")
        wait_for(lambda: "G4 S30" in trace_texts(sim), 5, "the dwell to start")
        started = time.monotonic()
        assert streamer.command(AgentCommand.EMERGENCY_STOP)
        final = result(5)
        assert time.monotonic() - started < 1.0
        streamer.close()
        again = Streamer(SerialTransport(sim.port), StreamerConfig(connect_timeout_s=1.0))
        with pytest.raises(PrinterConnectError, match="no_answer"):
            again.connect()  # halted: it answers nothing until reset
        again.close()
        stopped(sim)
    assert final.state == "canceled" and final.reason is not None and final.reason.kind == "emergency_stop"
    assert trace_texts(sim)[-1] == "G4 S30", "nothing ran after the stop"
    with pytest.raises(RuntimeError, match="connect"):
        streamer.run(tmp_path / "part.gcode")


def test_temperatures_by_auto_report_when_the_firmware_offers_it(tmp_path: Path) -> None:
    sendable = write_gcode(tmp_path / "part.gcode", 3000, preamble=["M104 S200", "M140 S60", "G28"])
    with printer(tmp_path, "--time-scale", "0") as (sim, streamer):
        assert streamer.firmware is not None and streamer.firmware.capabilities["AUTOREPORT_TEMP"]
        streamer.listen(1.3)  # one report at M155 S1
        temperatures = streamer.progress().temperatures
        result = streamer.run(tmp_path / "part.gcode")
        stopped(sim)
    assert result.state == "done"
    texts = trace_texts(sim)
    assert texts[:3] == ["M110 N0", "M115", "M155 S1"] and "M105" not in texts
    assert {"T0", "B"} <= temperatures.keys()
    assert file_lines_executed(sim, sendable) == sendable


def test_temperatures_by_m105_polling_when_it_does_not(tmp_path: Path) -> None:
    sendable = write_gcode(tmp_path / "part.gcode", 20_000, preamble=["M104 S200", "G28"])
    config = StreamerConfig(protocol=FAST.protocol, job=JobConfig(poll_interval_s=0.1))
    with printer(tmp_path, "--time-scale", "0", "--no-autoreport", config=config) as (sim, streamer):
        assert streamer.firmware is not None and not streamer.firmware.capabilities["AUTOREPORT_TEMP"]
        result = streamer.run(tmp_path / "part.gcode")
        stopped(sim)
    assert result.state == "done"
    texts = trace_texts(sim)
    assert "M155 S1" not in texts and texts.count("M105") >= 5
    first_poll = texts.index("M105")
    assert texts[first_poll - 1] in sendable and texts[first_poll + 1] in sendable, "slipped in between lines"
    assert result.progress.temperatures["T0"].target == 200.0
    assert file_lines_executed(sim, sendable) == sendable


def test_a_window_of_lines_with_advanced_ok_and_a_noisy_wire(tmp_path: Path) -> None:
    sendable = write_gcode(tmp_path / "part.gcode", 10_000)
    with printer(tmp_path, "--time-scale", "0", "--advanced-ok", "--corrupt", "0.02", "--seed", "3") as (sim, streamer):
        assert streamer.firmware is not None and streamer.firmware.capabilities["ADVANCED_OK"]
        result = streamer.run(tmp_path / "part.gcode")
        stopped(sim)
    assert result.state == "done"
    assert file_lines_executed(sim, sendable) == sendable


def test_temperature_reports_hold_off_the_ok_timeout_while_m109_waits(tmp_path: Path) -> None:
    """The keep-alive comes every 2 s, the timeout is 1 s: only the wait's reports keep M109 from a probe."""
    write_gcode(tmp_path / "part.gcode", 50, preamble=["M109 S60"])
    config = StreamerConfig(protocol=ProtocolConfig(ok_timeout_s=1.0))
    with printer(tmp_path, "--time-scale", "0.15", "--heat-rate", "50", config=config) as (sim, streamer):
        started = time.monotonic()
        result = streamer.run(tmp_path / "part.gcode")
        waited = time.monotonic() - started
        stopped(sim)
    assert result.state == "done" and waited > 2.0
    assert result.resends == 0


def test_a_heater_that_does_not_reach_its_target_fails_the_print_and_is_switched_off(tmp_path: Path) -> None:
    write_gcode(tmp_path / "part.gcode", 400, preamble=["M104 S210"])
    (tmp_path / "part.gcode").write_text((tmp_path / "part.gcode").read_text().replace("G1 X", "G4 P20\nG1 X"))
    config = StreamerConfig(protocol=FAST.protocol, watchdog=WatchdogConfig(reach_s=1.5))
    with printer(tmp_path, "--time-scale", "1", "--heat-rate", "0.5", config=config) as (sim, streamer):
        result = streamer.run(tmp_path / "part.gcode")
        time.sleep(0.3)
        stopped(sim)
    assert result.state == "failed"
    assert result.reason is not None and result.reason.kind == "heater_not_reaching_target"
    assert sim.trace()[-2:] == [(None, "M104 S0"), (None, "M140 S0")]


def test_a_file_that_cannot_be_printed_fails_before_anything_is_sent(tmp_path: Path) -> None:
    (tmp_path / "bad.gcode").write_text("G28\nM117 50*off\n")
    with printer(tmp_path, "--time-scale", "0") as (sim, streamer):
        result = streamer.run(tmp_path / "bad.gcode")
        stopped(sim)
    assert result.state == "failed" and result.reason is not None and result.reason.kind == "bad_gcode"
    assert "line 2" in result.reason.detail
    assert trace_texts(sim) == ["M110 N0", "M115", "M155 S1"]


def test_a_port_that_is_not_there(tmp_path: Path) -> None:
    streamer = Streamer(SerialTransport(str(tmp_path / "ttyNothing")))
    with pytest.raises(PrinterConnectError, match="port_unavailable"):
        streamer.connect()
