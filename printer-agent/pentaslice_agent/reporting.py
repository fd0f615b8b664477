"""What the agent tells the API about a print, and when: progress reports, commands back, the outcome.

``ReportSchedule`` and ``commands_to_apply`` are pure (the caller's clock, no I/O) so the rhythm,
the back-off and the command rules are unit-tested; ``Reporter`` and ``deliver`` join them to the
journal (``spool``) and the client. Every report is journaled before it is sent, so an API outage
only delays reports: they go out in order when it is back, and the API drops any it already has.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol, TypeVar

from pentaslice_agent.client import AgentClient, ApiRefused, ApiUnreachable, Backoff
from pentaslice_agent.spool import PrintSpool
from pentaslice_contracts.farm import AgentCommand, AgentHello, PrintProgress, PrintState, ReportBatch, ReportReply

log = logging.getLogger("pentaslice_agent")

REPORT_INTERVAL_MAX_S = 1.0
"""While printing, progress goes out at least this often (the farm view stays live)."""
REPORT_INTERVAL_MIN_S = 0.05
BATCH_LIMIT = 2_000
"""Reports per request when a backlog is sent (the contract allows 10,000)."""
T = TypeVar("T")
STOP_COMMANDS = frozenset({AgentCommand.CANCEL, AgentCommand.EMERGENCY_STOP})


def report_interval_s(lease_s: float) -> float:
    """A quarter of the lease (three reports may be lost before it runs out), and at most a second."""
    return max(REPORT_INTERVAL_MIN_S, min(lease_s / 4.0, REPORT_INTERVAL_MAX_S))


@dataclass
class ReportSchedule:
    """When to take a progress report and when to try sending what is pending.

    Reports keep their rhythm whatever the API does (they pile up in the journal while it is away).
    Sending happens as soon as something is pending, after a failure only when the back-off says so.
    Times are the caller's clock, in seconds.
    """

    interval_s: float
    backoff: Backoff = field(default_factory=Backoff)
    next_report_at: float = 0.0
    next_send_at: float = 0.0

    def report_due(self, now: float) -> bool:
        return now >= self.next_report_at

    def reported(self, now: float) -> None:
        self.next_report_at = now + self.interval_s

    def send_due(self, now: float, pending: bool) -> bool:
        return pending and now >= self.next_send_at

    def sent(self, now: float) -> None:
        self.backoff.reset()
        self.next_send_at = now

    def send_failed(self, now: float) -> float:
        """Schedule the next try; the delay chosen."""
        delay = self.backoff.next_delay_s()
        self.next_send_at = now + delay
        return delay

    def wait_s(self, now: float, pending: bool) -> float:
        """How long until something is due."""
        due = min(self.next_report_at, self.next_send_at) if pending else self.next_report_at
        return max(0.0, due - now)


def commands_to_apply(reply: ReportReply, canceling: bool) -> list[AgentCommand]:
    """The API's commands in order; a print the API shows canceled is canceled here too (once)."""
    commands = list(reply.commands)
    if reply.state == PrintState.CANCELED and not canceling and not STOP_COMMANDS & set(commands):
        commands.append(AgentCommand.CANCEL)
    return commands


class ApiSession:
    """Calls through the client with a hello first whenever the API was away (or ``registered`` was reset
    because the printer reconnected); logs an outage once when it starts and once when it ends.

    ``hello_first=False`` is for a finished print's journal: its reports and outcome say everything
    about it, and a hello (which names the print being streamed: none) would make the API write the
    print off on its own before the agent's outcome, with a coarser checkpoint."""

    def __init__(self, client: AgentClient, make_hello: Callable[[], AgentHello]) -> None:
        self.client = client
        self._make_hello = make_hello
        self.registered = False
        self._down_since: float | None = None

    def call(self, request: Callable[[], T], hello_first: bool = True) -> T:
        try:
            if hello_first and not self.registered:
                self.client.hello(self._make_hello())
                self.registered = True
                log.info("registered with the API as printer %s", self.client.printer_id)
            answer = request()
        except ApiUnreachable as error:
            self.registered = False
            if self._down_since is None:
                self._down_since = time.monotonic()
                log.warning("the API is unreachable (%s); retrying, a print goes on and its reports are kept", error)
            raise
        if self._down_since is not None:
            log.info("the API is back after %.1f s", time.monotonic() - self._down_since)
            self._down_since = None
        return answer


class RunControl(Protocol):
    """The running print, as the reporter sees it (``daemon.PrintRun``)."""

    @property
    def paused(self) -> bool: ...
    @property
    def canceling(self) -> bool: ...
    def progress(self) -> PrintProgress: ...
    def command(self, command: AgentCommand) -> None: ...
    def retry_commands(self) -> None: ...


class Reporter:
    """Journals a progress report every interval and sends the pending ones; runs the API's commands."""

    def __init__(self, api: ApiSession, spool: PrintSpool, run: RunControl, schedule: ReportSchedule) -> None:
        self.api = api
        self.spool = spool
        self.run = run
        self.schedule = schedule
        self.lease_lost = False

    def _pending(self) -> bool:
        return not self.lease_lost and bool(self.spool.pending_reports(1))

    def step(self, now: float) -> float:
        """One round (a report if due, a send if due); the seconds until the next one is due."""
        self.run.retry_commands()
        if self.schedule.report_due(now):
            state: Literal["printing", "paused"] = "paused" if self.run.paused else "printing"
            self.spool.add_report(self.run.progress(), state)
            self.schedule.reported(now)
        if self.schedule.send_due(now, self._pending()):
            self._send(now)
        return self.schedule.wait_s(now, self._pending())

    def _send(self, now: float) -> None:
        self.spool.sync()  # a seq the API has seen must be on disk, or a restart could number another with it
        spool = self.spool
        batch = ReportBatch(lease_id=spool.assignment.lease_id, reports=spool.pending_reports(BATCH_LIMIT))
        print_id = spool.assignment.print_id
        try:
            reply = self.api.call(lambda: self.api.client.send_reports(print_id, batch))
        except ApiUnreachable:
            self.schedule.send_failed(now)
            return
        except ApiRefused as error:
            log.error("print %s: the API refuses its reports (%s); stopping the print", print_id, error)
            self.lease_lost = True
            self.run.command(AgentCommand.CANCEL)
            return
        spool.ack(reply.last_seq)
        self.schedule.sent(now)
        for command in commands_to_apply(reply, self.run.canceling):
            self.run.command(command)


def deliver(api: ApiSession, spool: PrintSpool) -> None:
    """Send a finished print's pending reports, then its outcome, then drop the journal.

    ``ApiUnreachable`` leaves the journal for a later try; a refusal drops it (it could never be taken).
    """
    print_id = spool.assignment.print_id
    try:
        while reports := spool.pending_reports(BATCH_LIMIT):
            batch = ReportBatch(lease_id=spool.assignment.lease_id, reports=reports)
            reply = api.call(lambda: api.client.send_reports(print_id, batch), hello_first=False)  # noqa: B023
            spool.ack(reply.last_seq)
            if reply.last_seq < reports[-1].seq:
                break  # the API did not take them all (the print moved on): the outcome says the rest
        outcome = spool.renumber_outcome()
        if outcome is not None:
            api.call(lambda: api.client.send_outcome(print_id, outcome), hello_first=False)
            log.info("print %s: outcome %s delivered", print_id, outcome.state)
    except ApiRefused as error:
        log.error("print %s: the API refuses its outcome (%s); dropping its journal", print_id, error)
    spool.remove()
