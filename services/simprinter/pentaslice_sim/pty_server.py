"""The I/O edge: the firmware served on a pseudo-terminal, with real time, the trace file and the faults.

One thread, one ``select`` loop on the pty master: read what the host wrote (all of it, in one
read), let the firmware run at the simulated time, write every reply of that round in one write.
The slave side is raw (no echo, no CR/LF translation), so the host sees the bytes unchanged; we
keep it open ourselves so the pty survives a host closing and reopening the port.

Real time is the edge's business: the time scale (simulated seconds = real seconds / scale; scale
0 makes the firmware instant: nothing takes simulated time, so nothing ever waits), the host
keep-alive (``echo:busy: processing`` every 2 s while a command runs), M155 auto-reports (every n
real seconds), stalls, and the trace file (flushed every 0.5 s and at the end).
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import time
import tty
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TextIO

from pentaslice_sim.faults import Disconnect, FaultPlan, Stall
from pentaslice_sim.firmware import BUSY_LINE, Firmware, FirmwareConfig, Output

KEEPALIVE_S = 2.0
"""Marlin's DEFAULT_KEEPALIVE_INTERVAL."""
TRACE_FLUSH_S = 0.5
READ_SIZE = 65536
SPIN_S = 0.001
"""After answering a host that answers back within this, poll this long before sleeping: a woken-up
process on this kind of machine runs its first microseconds several times slower (cold caches, an
idle virtual CPU), which halves a fast host's line rate; a slower host never makes us spin."""
OUTPUT_LIMIT_BYTES = 1 << 20
"""Replies nobody reads are dropped past this, as bytes sent down a serial line nobody listens to are."""


@dataclass(frozen=True)
class SimOptions:
    trace: Path | None = None
    faults: FaultPlan = field(default_factory=FaultPlan)
    time_scale: float = 1.0
    """Real seconds per simulated second: 1 real time, 0.1 ten times faster, 0 instant."""
    firmware: FirmwareConfig = field(default_factory=FirmwareConfig)

    def __post_init__(self) -> None:
        if self.time_scale < 0.0:
            raise ValueError(f"the time scale must be 0 or more, got {self.time_scale}")


class SimClock:
    """Simulated seconds from real ones. With scale 0 (an instant firmware) it stays at 0."""

    def __init__(self, scale: float, real_start: float) -> None:
        self.scale = scale
        self._real_start = real_start

    def now(self, real: float) -> float:
        return (real - self._real_start) / self.scale if self.scale else 0.0

    def real_at(self, simulated: float) -> float:
        return self._real_start + simulated * self.scale


def format_trace(entries: list[tuple[int | None, str]]) -> str:
    """``<N>\\t<command>`` lines; ``-`` stands for a line sent without a line number."""
    return "".join(f"{'-' if number is None else number}\t{text}\n" for number, text in entries)


def read_trace(path: Path) -> list[tuple[int | None, str]]:
    """The trace file back as (line number or None, command) pairs."""
    entries: list[tuple[int | None, str]] = []
    for line in path.read_text(encoding="latin-1").splitlines():
        number, _, text = line.partition("\t")
        entries.append((None if number == "-" else int(number), text))
    return entries


class PtyPrinter:
    """A virtual printer on a new pty: ``port`` is the path a host opens; :meth:`serve` runs it."""

    def __init__(self, options: SimOptions | None = None) -> None:
        self.options = options or SimOptions()
        self._trace_file: TextIO | None = None
        if self.options.trace is not None:
            self._trace_file = self.options.trace.open("w", encoding="latin-1")
        config = replace(self.options.firmware, instant=self.options.time_scale == 0.0)
        self.firmware = Firmware(config, self.options.faults)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._wake_read, self._wake_write = os.pipe()
        os.set_blocking(self._wake_read, False)
        os.set_blocking(self._wake_write, False)
        self._stopping = False
        self._closed = False
        self._out = bytearray()
        self._held: deque[Output] = deque()
        self._trace: list[tuple[int | None, str]] = []
        self._clock = SimClock(self.options.time_scale, time.monotonic())
        self._stall_until = 0.0
        self._keepalive_at: float | None = None
        self._report_at: float | None = None
        self._report_interval = 0.0
        self._flush_at = 0.0
        self._answered_at = 0.0
        self._host_is_quick = False

    def stop(self) -> None:
        """Ask :meth:`serve` to return (safe from a signal handler or another thread)."""
        self._stopping = True
        if self._closed:
            return  # the descriptor number may belong to someone else by now
        with contextlib.suppress(OSError):  # already closed, or the pipe is full of wake-ups anyway
            os.write(self._wake_write, b"!")

    def serve(self) -> int:
        """Serve until :meth:`stop` or an injected disconnect; the pty is closed on return. Exit code 0."""
        try:
            self._loop()
        finally:
            self.close()
        return 0

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._flush_trace()
        if self._trace_file is not None:
            self._trace_file.close()
        for fd in (self._master, self._slave, self._wake_read, self._wake_write):
            with contextlib.suppress(OSError):
                os.close(fd)

    # --- the loop --------------------------------------------------------------------------------

    def _loop(self) -> None:
        self._clock = SimClock(self.options.time_scale, time.monotonic())
        self._flush_at = time.monotonic() + TRACE_FLUSH_S
        while not self._stopping:
            real = time.monotonic()
            if real >= self._stall_until and not self._run_firmware(real):
                self._disconnect()
                return
            if real >= self._stall_until:
                self._tick_timers(real)
            if real >= self._flush_at:
                self._flush_trace()
                self._flush_at = real + TRACE_FLUSH_S
            self._write()
            self._wait(real)

    def _run_firmware(self, real: float) -> bool:
        """Let the firmware do what is due and take its replies; False when it disconnects."""
        firmware = self.firmware
        firmware.run(self._clock.now(real))
        self._held.extend(firmware.take_output())
        if self._trace_file is not None:
            self._trace.extend(firmware.take_trace())
        else:
            firmware.take_trace()
        stall_until = self._release(real)
        if stall_until is None:
            return False
        self._stall_until = stall_until
        return True

    def _tick_timers(self, real: float) -> None:
        """The host keep-alive while a command runs, and M155's auto-report, both in real time."""
        firmware = self.firmware
        if firmware.busy:
            if self._keepalive_at is None:
                self._keepalive_at = real + KEEPALIVE_S
            elif real >= self._keepalive_at:
                self._emit([BUSY_LINE])
                self._keepalive_at = real + KEEPALIVE_S
        else:
            self._keepalive_at = None
        if firmware.autoreport_interval_s != self._report_interval:
            self._report_interval = firmware.autoreport_interval_s
            self._report_at = real + self._report_interval if self._report_interval > 0.0 else None
        elif self._report_at is not None and real >= self._report_at:
            self._emit([firmware.temperature_report(self._clock.now(real))])
            self._report_at = real + self._report_interval

    def _wait(self, real: float) -> None:
        """Sleep until input, a wake-up or the next deadline, then take what the host sent."""
        firmware, clock, master = self.firmware, self._clock, self._master
        stalled = real < self._stall_until
        deadlines = [self._flush_at] if self._trace else []
        if stalled:
            deadlines.append(self._stall_until)
        else:
            wake = firmware.wake_time
            if wake is not None:
                deadlines.append(clock.real_at(wake))
            deadlines.extend(at for at in (self._keepalive_at, self._report_at) if at is not None)
        timeout = max(0.0, min(deadlines) - real) if deadlines else None
        readers = [self._wake_read] if stalled else [master, self._wake_read]
        writers = [master] if self._out else []
        readable: list[int] = []
        if self._host_is_quick and not stalled and not writers and timeout != 0.0:
            spin_until = real + SPIN_S
            while not readable and time.monotonic() < spin_until:
                readable, _, _ = select.select(readers, [], [], 0.0)
        if not readable:
            readable, _, _ = select.select(readers, writers, [], timeout)
        if master in readable:
            data = self._read()
            if data:
                arrived = time.monotonic()
                self._host_is_quick = arrived - self._answered_at < SPIN_S
                firmware.receive(data, clock.now(arrived))
        if self._wake_read in readable:
            self._drain_wake()

    def _release(self, real: float) -> float | None:
        """Send held replies up to a stall marker: the real time the stall ends (0 if none); None to disconnect."""
        lines: list[str] = []
        stall_until = 0.0
        held = self._held
        while held:
            item = held.popleft()
            if isinstance(item, str):
                lines.append(item)
            elif isinstance(item, Stall):
                stall_until = real + item.seconds
                break
            elif isinstance(item, Disconnect):
                self._emit(lines)
                return None
        self._emit(lines)
        return stall_until

    def _emit(self, lines: list[str]) -> None:
        if lines:
            self._out += ("\n".join(lines) + "\n").encode("latin-1", "replace")
            if len(self._out) > OUTPUT_LIMIT_BYTES:
                del self._out[: len(self._out) - OUTPUT_LIMIT_BYTES]

    def _write(self) -> None:
        if not self._out:
            return
        self._answered_at = time.monotonic()
        try:
            written = os.write(self._master, self._out)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            return  # nobody holds the port open: the bytes wait for the next host
        del self._out[:written]

    def _read(self) -> bytes:
        try:
            return os.read(self._master, READ_SIZE)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            return b""

    def _drain_wake(self) -> None:
        try:
            while os.read(self._wake_read, 512):
                pass
        except BlockingIOError:
            pass

    def _disconnect(self) -> None:
        """The injected disconnect: what was said before it goes out, then the pty is gone."""
        deadline = time.monotonic() + 0.2
        while self._out and time.monotonic() < deadline:
            self._write()
            if self._out:
                select.select([], [self._master], [], 0.05)
        self._stopping = True

    def _flush_trace(self) -> None:
        if self._trace_file is not None and self._trace:
            self._trace_file.write(format_trace(self._trace))
            self._trace_file.flush()
        self._trace.clear()
