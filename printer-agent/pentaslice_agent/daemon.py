"""The agent's main loop: connect the printer, register, long-poll, download, stream, report, deliver.

The G-code download and the streamer run in a ``PrintRun`` thread; the loop's own thread reports
(``reporting``), so a slow or absent API never holds up the printer. A print is never resumed by
itself: a journal without an outcome at start (the agent died mid-print) is reported
``interrupted`` (``agent_restart``) with its checkpoint, for a person to decide; so is a print the
agent was stopped during (SIGTERM: the streamer cancels it, heaters off, ``agent_stopped``).
Journals of finished prints are delivered before anything else, without a hello: their outcome
says more than the API would conclude from a hello that names no print.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pentaslice_agent import __version__
from pentaslice_agent.checkpoint import read_checkpoint
from pentaslice_agent.client import (
    AgentClient,
    ApiRefused,
    ApiUnreachable,
    AuthRejected,
    Backoff,
    GcodeMismatch,
    fetch_gcode,
)
from pentaslice_agent.reporting import ApiSession, Reporter, ReportSchedule, deliver, report_interval_s
from pentaslice_agent.spool import SPOOL_DIR, OutcomeState, PrintSpool, open_spools
from pentaslice_agent.streamer import PrinterConnectError, Streamer
from pentaslice_contracts.farm import (
    AgentCommand,
    AgentHello,
    Assignment,
    Checkpoint,
    FirmwareInfo,
    PrinterCapabilities,
    PrintProgress,
    Reason,
)

log = logging.getLogger("pentaslice_agent")

POLL_WAIT_S = 25.0
DOWNLOAD_GIVE_UP_S = 300.0
"""How long a download keeps retrying through an unreachable API before the print fails."""
GCODE_DIR = "gcode"


@dataclass(frozen=True)
class RunResult:
    state: OutcomeState
    reason: Reason | None = None
    checkpoint: Checkpoint | None = None
    progress: PrintProgress | None = None
    """The streamer's last word; None when streaming never began."""


class PrintRun:
    """One print in its own thread: the G-code download (retried through outages), then the streamer."""

    def __init__(
        self, assignment: Assignment, fetch: Callable[[], Path], printer: Streamer, checkpoint_path: Path
    ) -> None:
        self.assignment = assignment
        self._fetch = fetch
        self._printer = printer
        self._checkpoint_path = checkpoint_path
        self._unsent: list[AgentCommand] = []
        self._lock = threading.Lock()
        self._streaming = False
        self._cancel = threading.Event()
        self.done = threading.Event()
        self.result = RunResult("failed", Reason(kind="agent_error", detail="the print thread did not finish"))
        self._thread = threading.Thread(target=self._main, name=f"print-{assignment.print_id}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout_s: float | None = None) -> None:
        self._thread.join(timeout_s)

    @property
    def paused(self) -> bool:
        """As the streamer has it: a pause from the API or from the printer's own panel, until the resume."""
        with self._lock:
            streaming = self._streaming
        return streaming and self._printer.print_state == "paused"

    @property
    def canceling(self) -> bool:
        return self._cancel.is_set()

    def progress(self) -> PrintProgress:
        with self._lock:
            streaming = self._streaming
        return self._printer.progress() if streaming else PrintProgress()

    def command(self, command: AgentCommand) -> None:
        """Forward an API command. Before streaming begins a stop ends the run (and an emergency stop
        goes to the printer at once anyway); pause and resume wait for the streamer."""
        with self._lock:
            if command in (AgentCommand.CANCEL, AgentCommand.EMERGENCY_STOP):
                self._cancel.set()
            if self.done.is_set() or not (self._streaming or command is AgentCommand.EMERGENCY_STOP):
                return
        log.info("print %s: %s", self.assignment.print_id, command.value)
        if not self._printer.command(command) and command is not AgentCommand.EMERGENCY_STOP:
            with self._lock:
                self._unsent.append(command)  # the streamer is still loading the file: try again soon

    def retry_commands(self) -> None:
        """Commands that arrived while the streamer was loading the file, in order."""
        with self._lock:
            unsent, self._unsent = self._unsent, []
        for index, command in enumerate(unsent):
            if not self.done.is_set() and not self._printer.command(command):
                with self._lock:
                    self._unsent = unsent[index:] + self._unsent
                return

    def _main(self) -> None:
        try:
            self.result = self._download_and_stream()
        except Exception as error:  # a bug below must still end in an outcome, not in a silent thread
            log.exception("print %s: the print thread failed", self.assignment.print_id)
            self.result = RunResult("failed", Reason(kind="agent_error", detail=f"{type(error).__name__}: {error}"))
        finally:
            self.done.set()

    def _download_and_stream(self) -> RunResult:
        path = self._download()
        if isinstance(path, RunResult):
            return path
        with self._lock:
            if self._cancel.is_set():
                return RunResult("canceled", Reason(kind="canceled", detail="canceled before streaming began"))
            self._streaming = True
        log.info("print %s: streaming %s", self.assignment.print_id, path.name)
        result = self._printer.run(path, self._checkpoint_path)
        return RunResult(result.state, result.reason, result.checkpoint, result.progress)

    def _download(self) -> Path | RunResult:
        backoff = Backoff(base_s=1.0, cap_s=30.0)
        deadline = time.monotonic() + DOWNLOAD_GIVE_UP_S
        while True:
            try:
                return self._fetch()
            except ApiUnreachable as error:
                if time.monotonic() > deadline:
                    detail = f"gave up after {DOWNLOAD_GIVE_UP_S:g} s: {error}"
                    return RunResult("failed", Reason(kind="download", detail=detail))
                log.warning("print %s: download interrupted (%s), resuming", self.assignment.print_id, error)
            except (GcodeMismatch, ApiRefused, AuthRejected, OSError) as error:
                return RunResult("failed", Reason(kind="download", detail=str(error)[:2000]))
            if self._cancel.wait(backoff.next_delay_s()):
                return RunResult("canceled", Reason(kind="canceled", detail="canceled during the download"))


class AgentStopped(BaseException):
    """Raised by a signal handler after ``Daemon.request_stop`` to leave an idle long poll at once
    (a BaseException, like KeyboardInterrupt, so no ``except Exception`` on the way swallows it)."""


@dataclass(frozen=True)
class AgentSettings:
    capabilities: PrinterCapabilities
    state_dir: Path
    poll_wait_s: float = POLL_WAIT_S


class Daemon:
    """One printer's agent. ``run`` returns the exit code: 0 when stopped, 2 when the API refuses the agent."""

    def __init__(
        self,
        settings: AgentSettings,
        client: AgentClient,
        download_client: AgentClient,
        printer: Streamer,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings
        self.printer = printer
        self.firmware = FirmwareInfo()
        self.api = ApiSession(client, self._hello)
        self._download_client = download_client
        self._clock = clock
        self._stop = threading.Event()
        self._backoff = Backoff()
        self._run: PrintRun | None = None
        self._leftovers: list[PrintSpool] = []
        self._stopped_mid_print = False

    @property
    def prints_dir(self) -> Path:
        return self.settings.state_dir / SPOOL_DIR

    @property
    def gcode_dir(self) -> Path:
        return self.settings.state_dir / GCODE_DIR

    def _hello(self) -> AgentHello:
        run = self._run
        printing = run.assignment.print_id if run is not None and not run.done.is_set() else None
        return AgentHello(
            capabilities=self.settings.capabilities,
            firmware=self.firmware,
            agent_version=__version__,
            printing=printing,
        )

    def request_stop(self) -> bool:
        """End the loop: a running print is stopped (heaters off) and reported interrupted.

        True when no print is on, so the caller may break an idle long poll (raise ``AgentStopped``);
        a print that is ending is left to journal its outcome first.
        """
        self._stop.set()
        run = self._run
        if run is None:
            return True
        if not run.done.is_set():
            self._stopped_mid_print = True
            run.command(AgentCommand.CANCEL)
        return False

    def run(self) -> int:
        self._recover()
        try:
            while not self._stop.is_set():
                if self._leftovers:  # first: they need the API only, not the printer
                    self._deliver_leftovers()
                elif not self.printer.connected:
                    self._connect_printer()
                elif (assignment := self._poll()) is not None:
                    self._print(assignment)
        except AuthRejected as error:
            log.error("%s; check --key or PENTASLICE_AGENT_KEY and --printer-id", error)
            return 2
        except ApiRefused as error:
            log.error("%s; check --printer-id and the capabilities", error)
            return 2
        except AgentStopped:
            pass
        finally:
            for spool in self._leftovers:
                spool.close()
        log.info("agent stopped")
        return 0

    def _wait_backoff(self, what: str, error: Exception) -> None:
        delay = self._backoff.next_delay_s()
        log.debug("%s failed (%s); next try in %.1f s", what, error, delay)
        self._stop.wait(delay)

    def _recover(self) -> None:
        """Journals of an earlier run: an unfinished print is reported interrupted, never resumed."""
        for spool in open_spools(self.prints_dir, lambda path, error: log.error("ignoring %s: %s", path, error)):
            if spool.outcome is None:
                log.warning("print %s was running when the agent stopped: reporting it interrupted",
                            spool.assignment.print_id)  # fmt: skip
                checkpoint = read_checkpoint(self._checkpoint_path(spool))
                reported = spool.last_progress.line if spool.last_progress is not None else 0
                if checkpoint is not None and checkpoint.line >= reported:
                    spool.add_checkpoint(checkpoint)  # the streamer's own knows the Z too; else the last report's
                spool.interrupt_if_unfinished(
                    Reason(kind="agent_restart", detail="the agent restarted during the print; it was not resumed")
                )
            self._checkpoint_path(spool).unlink(missing_ok=True)
            self._leftovers.append(spool)
        for stale in self.gcode_dir.glob("*") if self.gcode_dir.is_dir() else ():
            stale.unlink()  # downloads of prints that are over: never resumed, so never needed

    def _checkpoint_path(self, spool: PrintSpool) -> Path:
        return self.prints_dir / f"{spool.assignment.print_id}.checkpoint.json"

    def _connect_printer(self) -> None:
        try:
            self.firmware = self.printer.connect()
        except PrinterConnectError as error:  # unplugged, switched off, halted: waited out the same way
            log.warning("cannot reach the printer on its port (%s); retrying", error)
            self._wait_backoff("printer connect", error)
            return
        firmware = self.firmware
        log.info("printer connected: %s (axes: %s)", firmware.name or "unknown firmware", firmware.axis_count)
        self._backoff.reset()
        self.api.registered = False  # the firmware may have changed: say hello again

    def _deliver_leftovers(self) -> None:
        spool = self._leftovers[0]
        try:
            deliver(self.api, spool)
        except ApiUnreachable as error:
            self._wait_backoff("outcome delivery", error)
            return
        self._backoff.reset()
        self._leftovers.pop(0)

    def _poll(self) -> Assignment | None:
        try:
            assignment = self.api.call(lambda: self.api.client.next_assignment(self.settings.poll_wait_s))
        except ApiUnreachable as error:
            self._wait_backoff("assignment poll", error)
            return None
        self._backoff.reset()
        return assignment

    def _print(self, assignment: Assignment) -> None:
        log.info("print %s (%s): assigned, lease %g s", assignment.print_id, assignment.name, assignment.lease_s)
        spool = PrintSpool.create(self.prints_dir, assignment)
        fetch = lambda: fetch_gcode(self._download_client, assignment, self.gcode_dir)  # noqa: E731
        run = PrintRun(assignment, fetch, self.printer, self._checkpoint_path(spool))
        self._run = run
        run.start()
        reporter = Reporter(self.api, spool, run, ReportSchedule(report_interval_s(assignment.lease_s)))
        try:
            while not run.done.is_set():
                run.done.wait(max(0.01, reporter.step(self._clock())))
        except AuthRejected:
            run.command(AgentCommand.CANCEL)  # the printer no longer belongs to this key: stop it safely
            run.join()
            self._finish(run, spool)
            spool.close()
            raise
        self._finish(run, spool)
        try:
            deliver(self.api, spool)
        except ApiUnreachable:
            self._leftovers.append(spool)

    def _finish(self, run: PrintRun, spool: PrintSpool) -> None:
        """Journal the outcome of a run that ended."""
        result = run.result
        state, reason = result.state, result.reason
        if self._stopped_mid_print and state == "canceled":  # canceled by the stop, not by a person
            state = "interrupted"
            reason = Reason(kind="agent_stopped", detail="the agent was stopped during the print; it was not resumed")
        spool.set_outcome(state, reason, result.checkpoint, result.progress)
        self._run = None
        why = f" ({reason.kind}: {reason.detail})" if reason else ""
        log.info("print %s: %s%s", run.assignment.print_id, state, why)
        (self.gcode_dir / f"{run.assignment.gcode_sha256}.gcode").unlink(missing_ok=True)
        self._checkpoint_path(spool).unlink(missing_ok=True)
        if result.progress is not None and (state == "failed" or _halted(reason)):
            self.printer.close()  # the firmware may be halted or out of step: a fresh handshake before the next


def _halted(reason: Reason | None) -> bool:
    """After an emergency stop Marlin needs a reset: the next print starts with a new handshake."""
    return reason is not None and reason.kind == "emergency_stop"
