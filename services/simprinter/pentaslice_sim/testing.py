"""Start a virtual printer for a test or a benchmark: as a real ``pentaslice-sim`` process, or in a thread.

    with spawn_sim("--time-scale", "0", trace=tmp_path / "trace.tsv") as sim:
        port = serial.Serial(sim.port, 250000, timeout=1)
        ...
    assert sim.trace()[0] == (0, "M110 N0")     # complete once the process has stopped

    with serve_in_thread(SimOptions(time_scale=0.0)) as printer:
        ...  printer.port, printer.firmware.motion.position  (state visible directly)
"""

from __future__ import annotations

import select
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from pentaslice_sim.pty_server import PtyPrinter, SimOptions, read_trace


def sim_command() -> list[str]:
    """The installed ``pentaslice-sim`` next to this Python, else ``python -m pentaslice_sim``."""
    script = Path(sys.executable).with_name("pentaslice-sim")
    return [str(script)] if script.exists() else [sys.executable, "-m", "pentaslice_sim"]


@dataclass
class SimProcess:
    port: str
    """The pty path to open."""
    trace_path: Path | None
    process: subprocess.Popen[bytes]

    def trace(self) -> list[tuple[int | None, str]]:
        """The executed lines so far (the file is flushed every 0.5 s and when the process ends)."""
        if self.trace_path is None:
            raise ValueError("this simulator was started without a trace file")
        return read_trace(self.trace_path) if self.trace_path.exists() else []

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGTERM, then wait; the exit code (0 after a clean stop or an injected disconnect)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()


@contextmanager
def spawn_sim(
    *flags: str, trace: Path | None = None, command: Sequence[str] | None = None, start_timeout_s: float = 10.0
) -> Iterator[SimProcess]:
    """Run the simulator CLI with ``flags`` (see ``pentaslice-sim --help``); stopped when the block ends."""
    argv = [*(command or sim_command()), *flags, *(["--trace", str(trace)] if trace is not None else [])]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    sim = SimProcess("", trace, process)
    try:
        sim.port = _first_line(process, start_timeout_s)
        yield sim
    finally:
        sim.stop()
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


def _first_line(process: subprocess.Popen[bytes], timeout_s: float) -> str:
    assert process.stdout is not None
    ready, _, _ = select.select([process.stdout], [], [], timeout_s)
    line = process.stdout.readline().decode().strip() if ready else ""
    if not line:
        process.kill()
        error = process.stderr.read().decode().strip() if process.stderr is not None else ""
        raise RuntimeError(f"the simulator did not print its pty path: {error or 'no output'}")
    return line


@contextmanager
def serve_in_thread(options: SimOptions | None = None) -> Iterator[PtyPrinter]:
    """A PtyPrinter serving in a daemon thread of this process; stopped and closed when the block ends."""
    printer = PtyPrinter(options)
    thread = threading.Thread(target=printer.serve, name="pentaslice-sim", daemon=True)
    thread.start()
    try:
        yield printer
    finally:
        printer.stop()
        thread.join(5.0)
