"""The command lines: ``pentaslice-sim`` and ``pentaslice sim-printer``; bad options exit 2 with one line."""

from __future__ import annotations

import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from simhost import PtyHost

from pentaslice_sim.testing import sim_command, spawn_sim

PENTASLICE = Path(sys.executable).with_name("pentaslice")


@pytest.mark.parametrize(
    ("flags", "names"),
    [
        (["--corrupt", "2"], "--corrupt"),
        (["--corrupt", "lots"], "--corrupt"),
        (["--axes", "4"], "--axes"),
        (["--stall-at", "5"], "--stall-at"),
        (["--stall-at", "5:-1"], "--stall-at"),
        (["--buffer", "0"], "--buffer"),
        (["--buffer", "2.5"], "--buffer"),
        (["--time-scale", "-1"], "--time-scale"),
        (["--heat-rate", "0"], "--heat-rate"),
        (["--drop-ok-at", "3,x"], "--drop-ok-at"),
        (["--disconnect-at", "-4"], "--disconnect-at"),
        (["--seed"], "--seed"),
        (["--bogus"], "--bogus"),
        (["--trace", "/nonexistent-dir/trace.tsv"], "/nonexistent-dir/trace.tsv"),
    ],
)
def test_bad_options_exit_2_with_one_line(flags: list[str], names: str) -> None:
    done = subprocess.run([*sim_command(), *flags], capture_output=True, text=True, timeout=20)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("pentaslice-sim: error: ")
    assert names in lines[0]


def test_the_installed_script_serves_and_stops_on_sigterm(tmp_path: Path) -> None:
    script = Path(sys.executable).with_name("pentaslice-sim")
    assert script.exists(), "pentaslice-sim is not installed in this environment"
    trace = tmp_path / "trace.tsv"
    with spawn_sim("--time-scale", "0", "--axes", "3", command=[str(script)], trace=trace) as sim:
        with PtyHost(sim.port) as host:
            first = host.command(1, "M115")
            assert "AXIS_COUNT:3" in first[0]
        assert sim.stop() == 0
    assert sim.trace() == [(1, "M115")]


@pytest.mark.skipif(not PENTASLICE.exists(), reason="the pentaslice core CLI is not installed here")
def test_pentaslice_sim_printer_is_the_same_command() -> None:
    process = subprocess.Popen([str(PENTASLICE), "sim-printer", "--time-scale", "0"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        ready, _, _ = select.select([process.stdout], [], [], 30.0)
        assert ready, "no pty path printed"
        port = process.stdout.readline().strip()
        with PtyHost(port) as host:
            assert host.command(1, "M105") == ["ok T:25.0 /0.0 B:25.0 /0.0 @:0 B@:0"]
        process.send_signal(signal.SIGTERM)
        assert process.wait(10.0) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


@pytest.mark.skipif(not PENTASLICE.exists(), reason="the pentaslice core CLI is not installed here")
def test_pentaslice_sim_printer_refuses_bad_options_in_one_line() -> None:
    done = subprocess.run([str(PENTASLICE), "sim-printer", "--corrupt", "1.5"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2
    assert len(done.stderr.splitlines()) == 1
    assert "--corrupt" in done.stderr
