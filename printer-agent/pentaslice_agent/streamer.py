"""The serial loop: a printer behind a ``Transport``, the protocol, the job and the watchdogs joined.

    streamer = Streamer(SerialTransport("/dev/ttyUSB0", 250000))
    firmware = streamer.connect()                     # M110 N0, M115, M155 S1 when offered
    result = streamer.run(Path("part.gcode"), checkpoint_path=Path("part.checkpoint.json"))
    # from other threads, meanwhile: streamer.progress(), streamer.command(AgentCommand.PAUSE)

``run`` blocks until the print ends: ``done``, ``canceled`` (a cancel or an emergency stop),
``failed`` (the firmware, the protocol or a watchdog gave up: heaters are switched off as far as the
port still listens) or ``interrupted`` (the port went away: the checkpoint says where it stood, and
nothing resumes by itself). The checkpoint file is rewritten every ``checkpoint_every_lines`` lines
or ``checkpoint_every_s``, whichever comes first, and at the end.

Threads: ``run`` and ``connect`` in one thread; ``progress`` and ``command`` from any. Commands are
queued for the loop, except the emergency stop: ``M112`` is written at once, between two lines,
even while the loop waits for an ok (Marlin's emergency parser acts on it whatever is running).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pentaslice_agent.checkpoint import write_checkpoint
from pentaslice_agent.firmware import parse_m115
from pentaslice_agent.gcode import GcodeError, GcodeProgram, load_gcode
from pentaslice_agent.job import JobConfig, Phase, PrintJob
from pentaslice_agent.progress import progress_of
from pentaslice_agent.protocol import HostProtocol, ProtocolConfig
from pentaslice_agent.responses import Kind, has_temperatures, parse_temperatures
from pentaslice_agent.transport import Link, LinkClosed, Transport
from pentaslice_agent.watchdog import TemperatureWatchdog, WatchdogConfig
from pentaslice_agent.wire import Acked, Event, Failed, Message, Resending
from pentaslice_contracts.farm import AgentCommand, Checkpoint, FirmwareInfo, PrintProgress, Reason, Temperature

log = logging.getLogger(__name__)

StreamState = Literal["done", "failed", "canceled", "interrupted"]
_ACTIONS = {"pause": AgentCommand.PAUSE, "resume": AgentCommand.RESUME, "cancel": AgentCommand.CANCEL}
_TAG_REQUEST = -10
_LINE_LIMIT = 4096
_SAFE_OFF = b"\nM104 S0\nM140 S0\n"
"""Unnumbered (Marlin takes those whatever its line counter says): the last word after a failure."""


@dataclass(frozen=True)
class StreamerConfig:
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    job: JobConfig = field(default_factory=JobConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    connect_timeout_s: float = 30.0
    autoreport_interval_s: int = 1
    checkpoint_every_lines: int = 1000
    checkpoint_every_s: float = 0.5
    tick_s: float = 0.05
    """The longest the loop waits for bytes before looking at commands and clocks again."""


@dataclass(frozen=True)
class StreamResult:
    state: StreamState
    reason: Reason | None
    checkpoint: Checkpoint
    progress: PrintProgress
    resends: int = 0
    """Lines sent again (a Resend or a missing ok)."""


class PrinterConnectError(Exception):
    def __init__(self, reason: Reason) -> None:
        super().__init__(f"{reason.kind}: {reason.detail}")
        self.reason = reason


@dataclass
class _Run:
    """One print's state inside ``run``."""

    program: GcodeProgram
    job: PrintJob
    watchdog: TemperatureWatchdog
    checkpoint_path: Path | None
    checkpoint_at: float
    active_s: float = 0.0
    resends: int = 0
    checkpointed: int = -1
    checkpoint: Checkpoint = field(default_factory=Checkpoint)
    end: tuple[StreamState, Reason | None] | None = None


class Streamer:
    def __init__(
        self, transport: Transport, config: StreamerConfig | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.config = config or StreamerConfig()
        self._transport = transport
        self._clock = clock
        self._link: Link | None = None
        self._protocol = HostProtocol(self.config.protocol)
        self._write_lock = threading.Lock()
        self._commands: deque[AgentCommand] = deque()
        self._emergency = False
        self._firmware: FirmwareInfo | None = None
        self._autoreport = False
        self._temperatures: dict[str, Temperature] = {}
        self._run: _Run | None = None
        self._pending = b""

    # --- connection ----------------------------------------------------------------------------------

    @property
    def firmware(self) -> FirmwareInfo | None:
        return self._firmware

    @property
    def connected(self) -> bool:
        return self._link is not None

    def connect(self) -> FirmwareInfo:
        """Open the port, ``M110 N0``, ``M115``, and ``M155 S<n>`` when the firmware auto-reports.
        Raises PrinterConnectError (the port cannot be opened, or the printer does not answer)."""
        self.close()
        try:
            self._link = self._transport.open()
        except LinkClosed as error:
            raise PrinterConnectError(Reason(kind="port_unavailable", detail=str(error))) from error
        self._emergency = False
        self._pending = b""
        deadline = self._clock() + self.config.connect_timeout_s
        try:
            while self._link.read(0.0):
                pass  # what the port held from before (a previous session's replies) is not ours
            self._protocol.reset(self._clock())
            self._flush()
            self._pump_until(lambda: self._protocol.synced, deadline, "the M110 handshake")
            firmware = parse_m115(self._request(b"M115", deadline))
            self._autoreport = firmware.capabilities.get("AUTOREPORT_TEMP", False)
            if self._autoreport:
                self._request(b"M155 S%d" % self.config.autoreport_interval_s, deadline)
        except LinkClosed as error:
            self.close()
            raise PrinterConnectError(Reason(kind="disconnected", detail=str(error))) from error
        except PrinterConnectError:
            self.close()
            raise
        self._firmware = firmware
        return firmware

    def listen(self, seconds: float) -> None:
        """Between prints: read what the printer says for ``seconds`` (temperatures stay fresh in
        ``progress()``, and a port that went away shows). Raises PrinterConnectError then."""
        if self._link is None:
            raise PrinterConnectError(Reason(kind="disconnected", detail="not connected"))
        if self._run is not None:
            raise RuntimeError("listen() while a print runs: run() reads the port itself")
        deadline = self._clock() + seconds
        try:
            while True:
                left = deadline - self._clock()
                if left <= 0:
                    return
                for event in self._receive(min(left, self.config.tick_s)):
                    if isinstance(event, Failed):
                        raise PrinterConnectError(event.reason)
                    if isinstance(event, Message):
                        self._remember_temperatures(event.response.text)
        except LinkClosed as error:
            self.close()
            raise PrinterConnectError(Reason(kind="disconnected", detail=str(error))) from error

    def close(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            link.close()

    def _request(self, payload: bytes, deadline: float) -> list[str]:
        """Send one line outside a print and wait for its ok: the output lines printed before it."""
        output: list[str] = []
        done: list[bool] = []
        self._pump_until(self._protocol.can_send, deadline, "the line to be free")
        self._protocol.send(payload, _TAG_REQUEST, self._clock())
        self._flush()

        def on_event(event: Event) -> None:
            if isinstance(event, Acked) and event.tag == _TAG_REQUEST:
                done.append(True)
            elif isinstance(event, Message) and event.response.kind in (Kind.OTHER, Kind.ECHO):
                output.append(event.response.text)

        self._pump_until(lambda: bool(done), deadline, payload.decode(), on_event)
        return output

    def _pump_until(
        self, condition: Callable[[], bool], deadline: float, what: str, on_event: Callable[[Event], None] | None = None
    ) -> None:
        protocol = self._protocol
        while not condition():
            now = self._clock()
            if now > deadline:
                raise PrinterConnectError(Reason(kind="no_answer", detail=f"no answer from the printer to {what}"
                                                 " (is it on, and is the baud rate the firmware's?)"))
            events = [*self._receive(self.config.tick_s), *protocol.poll(self._clock())]
            self._flush()
            for event in events:
                if isinstance(event, Failed):
                    raise PrinterConnectError(event.reason)
                if isinstance(event, Message):
                    self._remember_temperatures(event.response.text)
                if on_event is not None:
                    on_event(event)

    # --- I/O ----------------------------------------------------------------------------------------

    def _flush(self) -> None:
        out = self._protocol.take_output()
        if out:
            self._write(out)

    def _write(self, data: bytes) -> None:
        link = self._link
        if link is None:
            raise LinkClosed("not connected")
        with self._write_lock:
            link.write(data)

    def _receive(self, timeout_s: float) -> list[Event]:
        """Read what arrived (waiting up to ``timeout_s``) and hand each complete line to the protocol."""
        link = self._link
        if link is None:
            raise LinkClosed("not connected")
        data = link.read(timeout_s)
        if not data:
            return []
        now = self._clock()
        lines = (self._pending + data).split(b"\n")
        self._pending = lines.pop()[-_LINE_LIMIT:]  # no line end for that long: noise (a wrong baud rate?)
        receive = self._protocol.receive
        events: list[Event] = []
        for raw in lines:
            text = raw.decode("latin-1").strip()
            if text:
                events += receive(text, now)
        return events

    # --- the print ----------------------------------------------------------------------------------

    def run(self, gcode_path: Path, checkpoint_path: Path | None = None) -> StreamResult:
        """Print ``gcode_path`` (after ``connect``); blocks until it ends (see the module doc)."""
        if self._link is None or self._firmware is None or self._protocol.failure is not None:
            raise RuntimeError("run() needs a connected printer: call connect() first (again after a failure)")
        if self._run is not None:
            raise RuntimeError("a print is running already")
        now = self._clock()
        try:
            program = load_gcode(gcode_path)
        except GcodeError as error:
            empty = GcodeProgram([], [], [], None, None)
            bad = Reason(kind="bad_gcode", detail=str(error)[:2000])
            return StreamResult("failed", bad, Checkpoint(), progress_of(empty, 0, self._temperatures, 0.0))
        self._commands.clear()
        job = PrintJob(program, self.config.job, polling=not self._autoreport, now=now)
        watchdog = TemperatureWatchdog(self.config.watchdog, last_report=now)
        state = _Run(program, job, watchdog, checkpoint_path, now)
        self._run = state
        try:
            self._loop(state)
        finally:
            self._run = None
            self._checkpoint(state, force=True)
        assert state.end is not None
        end_state, reason = state.end
        if end_state in ("failed", "interrupted"):
            self._firmware = None  # the line's state is unknown: connect() again before the next print
        final = progress_of(program, job.acked, self._temperatures, state.active_s)
        return StreamResult(end_state, reason, state.checkpoint, final, state.resends)

    def _loop(self, state: _Run) -> None:
        protocol, job, config = self._protocol, state.job, self.config
        tick = config.tick_s
        last_check = next_check = self._clock()
        every_lines = config.checkpoint_every_lines
        try:
            while state.end is None:
                now = self._clock()
                if self._commands:
                    self._take_commands(job)
                if self._emergency:
                    self._firmware = None  # halted: only a reset and a new connect() bring it back
                    state.end = ("canceled", Reason(kind="emergency_stop", detail="M112 sent: the printer halted"
                                                    " and needs a reset"))
                    return
                while protocol.can_send():
                    item = job.next_line(now, protocol.idle)
                    if item is None:
                        break
                    protocol.send(item[0], item[1], now)
                if job.finished:
                    state.end = ("done", None) if job.phase is Phase.DONE else ("canceled", _canceled())
                    return
                self._flush()
                wake = protocol.wake_at
                for event in self._receive(tick if wake is None else min(tick, max(0.0, wake - now))):
                    self._handle(event, state)
                for event in protocol.poll(self._clock()):
                    self._handle(event, state)
                if job.acked - state.checkpointed >= every_lines:
                    self._checkpoint(state)
                if now >= next_check:
                    self._check(state, now, now - last_check)
                    last_check, next_check = now, now + tick
        except LinkClosed as error:
            self.close()
            state.end = ("interrupted", Reason(kind="disconnected", detail=str(error)[:2000]))

    def _handle(self, event: Event, state: _Run) -> None:
        if isinstance(event, Acked):
            state.job.on_acked(event.tag)
            if len(event.reply) > 2:
                self._on_temperatures(event.reply, state)
            return
        if isinstance(event, Message):
            response = event.response
            kind = response.kind
            if kind is Kind.TEMPERATURE:
                self._on_temperatures(response.text, state)
            elif kind is Kind.BUSY:
                if state.job.polling:
                    state.watchdog.alive(self._clock())
            elif kind is Kind.OTHER:
                state.job.on_output(response.text)
            elif kind is Kind.ACTION and response.text in _ACTIONS:
                state.job.request(_ACTIONS[response.text])  # the printer's own panel asked
            elif kind in (Kind.ECHO, Kind.LINE_ERROR):
                log.debug("printer: %s", response.text)
            return
        if isinstance(event, Resending):
            state.resends += 1
            log.info("line %d again (attempt %d): %s", event.n, event.attempt, event.why)
            return
        self._fail(state, event.reason)

    def _remember_temperatures(self, text: str) -> dict[str, Temperature]:
        """The readings in ``text`` (none when it is no report), kept for ``progress()``."""
        readings = parse_temperatures(text) if has_temperatures(text) else {}
        if readings:
            self._temperatures = {**self._temperatures, **readings}  # replaced whole: readers see one or the other
        return readings

    def _on_temperatures(self, text: str, state: _Run) -> None:
        readings = self._remember_temperatures(text)
        if readings:
            state.watchdog.report(readings, self._clock(), self._protocol.waiting_for_heat)
            state.job.heaters.update(readings)

    def _check(self, state: _Run, now: float, elapsed: float) -> None:
        """Every tick: the watchdogs, the auto-report fallback, the time-based checkpoint, the ETA clock."""
        job, watchdog = state.job, state.watchdog
        if job.reported_state == "printing":
            state.active_s += elapsed
        if not job.polling and now - watchdog.last_report > 3.0 * self.config.autoreport_interval_s + 1.0:
            log.warning("temperature auto-reports stopped: polling with M105")
            job.polling = True
        reason = watchdog.check(now, self._protocol.waiting_for_heat)
        if reason is not None:
            self._fail(state, reason)
        if now - state.checkpoint_at >= self.config.checkpoint_every_s and job.acked != state.checkpointed:
            self._checkpoint(state)

    def _fail(self, state: _Run, reason: Reason) -> None:
        if state.end is not None or self._emergency:
            return  # after M112 the firmware's "Printer halted" is the stop we asked for
        state.end = ("failed", reason)
        log.error("print failed: %s: %s", reason.kind, reason.detail)
        with contextlib.suppress(LinkClosed):  # else nothing more can be said to it
            self._write(_SAFE_OFF)

    # --- commands and progress (any thread) ---------------------------------------------------------

    def command(self, command: AgentCommand) -> bool:
        """Pause, resume, cancel or emergency-stop the running print; False when no print runs (an
        emergency stop is sent anyway when the port is open)."""
        if command is AgentCommand.EMERGENCY_STOP:
            self._emergency = True
            if self._link is None:
                return False
            try:
                self._write(b"\nM112\n")
            except LinkClosed:
                return False
            return self._run is not None
        if self._run is None:
            return False
        self._commands.append(command)
        return True

    def _take_commands(self, job: PrintJob) -> None:
        while self._commands:
            job.request(self._commands.popleft())

    @property
    def print_state(self) -> Literal["idle", "printing", "paused"]:
        """What a progress report says: ``paused`` from the pause request until the resume."""
        state = self._run
        if state is None:
            return "idle"
        return "paused" if state.job.reported_state == "paused" else "printing"

    @property
    def parked(self) -> bool:
        """Paused and parked: nothing of the file goes until a resume."""
        state = self._run
        return state is not None and state.job.phase is Phase.PAUSED

    def progress(self) -> PrintProgress:
        """A snapshot: the running print's, or only the temperatures between prints."""
        state = self._run
        if state is None:
            return PrintProgress(temperatures=dict(self._temperatures))
        return progress_of(state.program, state.job.acked, self._temperatures, state.active_s)

    # --- checkpoints --------------------------------------------------------------------------------

    def _checkpoint(self, state: _Run, force: bool = False) -> None:
        """Take (and write, when there is a file) the checkpoint if the print moved on since the last."""
        done = state.job.acked
        if done == state.checkpointed and not force:
            return
        program = state.program
        state.checkpoint = Checkpoint(line=done, layer=program.layer_at(done), z_mm=program.z_at(done))
        state.checkpointed = done
        state.checkpoint_at = self._clock()
        if state.checkpoint_path is None:
            return
        try:
            write_checkpoint(state.checkpoint_path, state.checkpoint)
        except OSError as error:
            log.error("cannot write the checkpoint %s: %s", state.checkpoint_path, error)


def _canceled() -> Reason:
    return Reason(kind="canceled", detail="canceled: heaters off, head lifted")
