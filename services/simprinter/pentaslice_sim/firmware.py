"""The virtual printer's firmware, pure: bytes in, reply lines out, simulated time passed in by the caller.

It works like Marlin 2.1's main loop: received lines go through the emergency parser at once
(M112, M108, M410 act even while a command blocks); between commands, up to ``BUFSIZE`` lines are
read and checked (line number, checksum: see :mod:`wire`) into the command queue; the oldest one
runs and, when it is done, answers ``ok`` (``ok N<n> P<free blocks> B<free slots>`` with
ADVANCED_OK). A command that has to wait (a move into a full planner, M400, G4, G28, M109, M190)
is a generator that yields the simulated time it next needs to look again; :meth:`Firmware.run`
resumes it when that time has come. Nothing is read while a command waits, like Marlin.

The caller owns real time: it turns its clock into simulated seconds, sends the replies, adds the
host keep-alive (``echo:busy: processing``) and the M155 auto-reports (see :mod:`pty_server`).
With ``instant`` (time scale 0) nothing takes simulated time: heaters are at their target as soon
as it is set, moves leave the planner at once, and no command ever waits.
"""

from __future__ import annotations

from collections import deque

from pentaslice_sim.commands import Commands, FirmwareConfig, Output, Wait
from pentaslice_sim.faults import Disconnect, FaultPlan, Faults, Stall
from pentaslice_sim.gcode import parse_command
from pentaslice_sim.heaters import Heater, bed_spec, hotend_spec
from pentaslice_sim.motion import Motion, MotionSpec
from pentaslice_sim.planner import Planner
from pentaslice_sim.reports import heater_states
from pentaslice_sim.wire import Accepted, LineNumbers, emergency_command, split_lines, strip_line

__all__ = ["BUFSIZE", "BUSY_LINE", "Firmware", "FirmwareConfig", "Output", "Wait"]

BUFSIZE = 4
"""Marlin's command queue: lines read ahead of the one running."""
RX_LIMIT_LINES = 4096
"""Lines held unread; a host that sends more without waiting for ``ok`` loses them, like an RX overflow."""
KILL_LINES = ("echo:M112 Shutdown", "Error:Printer halted. kill() called!")
BUSY_LINE = "echo:busy: processing"
_PROGRESS_S = 1e-6
"""A waiting command is looked at again at least this much later, so rounding can never spin the loop."""


class Firmware(Commands):
    def __init__(self, config: FirmwareConfig | None = None, faults: FaultPlan | None = None, now: float = 0.0) -> None:
        self.config = config or FirmwareConfig()
        self.motion = Motion(MotionSpec(axes=self.config.axes))
        self.planner = Planner(self.config.buffer_blocks)
        self.hotend = Heater(hotend_spec(self.config.heat_rate_c_s), now)
        self.bed = Heater(bed_spec(self.config.heat_rate_c_s), now)
        self.lines = LineNumbers()
        self.faults = Faults(faults) if faults is not None else None
        self.halted = False
        """M112 ran: nothing is read or answered any more (Marlin waits for a reset)."""
        self.disconnected = False
        self.autoreport_interval_s = 0.0
        self.fan_speed = 0
        self.message = ""
        self._partial = b""
        self._rx: deque[bytes] = deque()
        self._queue: deque[Accepted] = deque()
        self._job: Wait | None = None
        self._wake = 0.0
        self._interrupt = False
        self._break_wait = False
        self._ok_text: str | None = None
        self._out: list[Output] = []
        self._trace: list[tuple[int | None, str]] = []
        self._timed = not self.config.instant
        self._extrude_ok = False
        """The hotend is hot enough and will stay so until its target changes (saves a look per move)."""
        self._handlers = self._handler_table()

    # --- the caller's side ---------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> None:
        """Bytes from the host. The emergency parser acts here, whatever is running."""
        if self.halted or self.disconnected:
            return
        lines, self._partial = split_lines(self._partial, data)
        for raw in lines:
            emergency = emergency_command(raw)
            if emergency is not None:
                self._emergency(emergency, now)
                if self.halted:
                    return
            elif self.faults is not None:
                raw = self.faults.on_wire(raw)
            if len(self._rx) < RX_LIMIT_LINES:
                self._rx.append(raw)

    def run(self, now: float) -> None:
        """Do everything that is due at simulated time ``now``: resume a wait, read and run lines."""
        while not (self.halted or self.disconnected):
            job = self._job
            if job is not None:
                if now < self._wake and not self._interrupt:
                    return
                self._interrupt = False
                try:
                    self._wake = max(job.send(now), now + _PROGRESS_S)
                except StopIteration:
                    self._job = None
                    self._finish(now)
                continue
            self._read_lines()
            if not self._queue:
                return
            self._begin(now)

    @property
    def busy(self) -> bool:
        """A command is running and waiting (the host gets keep-alives)."""
        return self._job is not None and not self.halted

    @property
    def wake_time(self) -> float | None:
        """The simulated time the running command needs to be looked at again (None when idle)."""
        return self._wake if self.busy else None

    def take_output(self) -> list[Output]:
        out, self._out = self._out, []
        return out

    def take_trace(self) -> list[tuple[int | None, str]]:
        """Commands executed since the last call: (host line number or None, command text)."""
        trace, self._trace = self._trace, []
        return trace

    def temperature_report(self, now: float) -> str:
        """An M155 auto-report line."""
        return heater_states(self.hotend, self.bed, now)

    # --- the main loop ---------------------------------------------------------------------------

    def _read_lines(self) -> None:
        rx, queue, check = self._rx, self._queue, self.lines.check
        while rx and len(queue) < BUFSIZE:
            verdict = check(strip_line(rx.popleft()))
            if verdict is None:
                continue
            if isinstance(verdict, Accepted):
                queue.append(verdict)
            else:
                self._out.extend(verdict.replies)
                rx.clear()  # Marlin empties its receive buffer before asking for the resend
                return

    def _begin(self, now: float) -> None:
        line = self._queue[0]
        self._trace.append((line.number, line.text))
        command = parse_command(line.text)
        handler = self._handlers.get((command.letter, command.code))
        if handler is None:
            self._out.append(f'echo:Unknown command: "{line.text}"')
            self._finish(now)
            return
        wait = handler(command, now)
        if self.halted:
            return
        if wait is None:
            self._finish(now)
            return
        try:
            self._wake = max(next(wait), now + _PROGRESS_S)
            self._job = wait
        except StopIteration:
            self._finish(now)

    def _finish(self, now: float) -> None:
        line = self._queue[0]
        ok = self._ok_text or self._ok(line.number, now)
        self._ok_text = None
        self._queue.popleft()
        faults = self.faults
        if faults is not None:
            if faults.disconnect_after(line.number):
                self._out.append(Disconnect())
                self.disconnected = True
                return
            stall_s = faults.stall_after(line.number)
            if stall_s is not None:
                self._out.append(Stall(stall_s))
            if faults.drop_ok(line.number):
                return
        self._out.append(ok)

    def _ok(self, number: int | None, now: float) -> str:
        if not self.config.advanced_ok:
            return "ok"
        line = "" if number is None else f" N{number}"
        return f"ok{line} P{self.planner.free(now)} B{BUFSIZE - len(self._queue)}"

    def _emergency(self, command: str, now: float) -> None:
        if command == "M112":
            self._kill()
        elif command == "M108":
            self._break_wait = self._interrupt = True
        else:  # M410: quick stop, every planned move is dropped
            self.planner.clear(now)
            self._interrupt = True

    def _kill(self) -> None:
        self.halted = True
        self._job = None
        self._rx.clear()
        self._queue.clear()
        self.hotend.target_c = self.bed.target_c = 0.0
        self.autoreport_interval_s = 0.0
        self._out.extend(KILL_LINES)
