"""The farm's moving parts inside one API process: the scheduling pass, lease expiry and long-poll waiters.

Any API process may run a pass (under the store's lock); each also runs one every ``farm_tick_s`` so
an expired lease or a printer gone quiet is noticed without a request. A long poll does not hold a
Redis connection while it waits: it waits on an in-process event that the one pub/sub subscriber of
the process sets when a pass (in any process) gives its printer work.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from datetime import datetime, timedelta

from pentaslice_api.farm_match import match
from pentaslice_contracts.farm import (
    Checkpoint,
    PrinterRecord,
    PrinterState,
    PrintRecord,
    PrintState,
    Reason,
)
from pentaslice_contracts.jobs import utcnow
from pentaslice_store._records import text
from pentaslice_store.farm import WAKE_CHANNEL, FarmStore

log = logging.getLogger("pentaslice_api.farm")

LOCK_TTL_MS = 10_000


@dataclass(frozen=True)
class FarmTimes:
    lease_s: float = 60.0
    """An assignment's lease: renewed by every report; when it runs out the print is interrupted."""
    online_s: float = 40.0
    """A printer whose agent has not called for this long is offline (longer than a long poll)."""
    tick_s: float = 1.0
    max_wait_s: float = 30.0


def is_online(printer: PrinterRecord, now: datetime, times: FarmTimes) -> bool:
    return printer.last_seen_at is not None and now - printer.last_seen_at <= timedelta(seconds=times.online_s)


def lease_expired_changes(record: PrintRecord, now: datetime) -> PrintRecord | None:
    if not record.state.active or record.lease_expires_at is None or record.lease_expires_at > now:
        return None
    progress = record.progress
    checkpoint = Checkpoint(line=progress.line, layer=progress.layer, at=now) if progress else record.checkpoint
    detail = "the printer's agent stopped reporting and its lease ran out; check the printer, then requeue or cancel"
    return record.model_copy(
        update={
            "state": PrintState.INTERRUPTED,
            "reason": Reason(kind="lease_expired", detail=detail),
            "checkpoint": checkpoint,
        }
    )


@dataclass
class Farm:
    store: FarmStore
    times: FarmTimes
    _waiters: dict[str, set[asyncio.Event]] = field(default_factory=dict)
    _tasks: list[asyncio.Task[None]] = field(default_factory=list)
    closing: bool = False

    # long-poll waiters -----------------------------------------------------------------------

    @contextlib.asynccontextmanager
    async def waiter(self, printer_id: str) -> AsyncIterator[asyncio.Event]:
        event = asyncio.Event()
        self._waiters.setdefault(printer_id, set()).add(event)
        try:
            yield event
        finally:
            group = self._waiters.get(printer_id)
            if group is not None:
                group.discard(event)
                if not group:
                    del self._waiters[printer_id]

    def _wake_local(self, printer_id: str) -> None:
        for event in self._waiters.get(printer_id, ()):
            event.set()

    @property
    def waiting(self) -> int:
        return sum(len(group) for group in self._waiters.values())

    # background --------------------------------------------------------------------------------

    def start(self) -> None:
        self._tasks = [asyncio.create_task(self._listen()), asyncio.create_task(self._tick())]

    async def stop(self) -> None:
        self.closing = True  # pending long polls answer 204 now, so the server can stop
        for group in list(self._waiters.values()):
            for event in group:
                event.set()
        for task in self._tasks:
            task.cancel()
        # A Redis client may turn a cancellation inside a read into a connection error; the loops see
        # ``closing`` and end, and a task that still lingers is not waited for past this bound.
        if self._tasks:
            await asyncio.wait(self._tasks, timeout=2.0)

    async def _listen(self) -> None:
        while not self.closing:
            try:
                pubsub = self.store.redis.pubsub()
                await pubsub.subscribe(WAKE_CHANNEL)
                async for message in pubsub.listen():
                    if message.get("type") == "message":
                        self._wake_local(text(message["data"]))
            except asyncio.CancelledError:
                raise
            except Exception:  # Redis away: the tick still runs passes; listen again shortly
                if self.closing:
                    return
                log.warning("farm wake channel lost; reconnecting", exc_info=True)
                # Waiters re-check on their own timeout, so a wake missed now costs at most one tick.
                for group in list(self._waiters.values()):
                    for event in group:
                        event.set()
                await asyncio.sleep(1.0)

    async def _tick(self) -> None:
        while not self.closing:
            await asyncio.sleep(self.times.tick_s)
            try:
                await self.run_pass()
            except asyncio.CancelledError:
                raise
            except Exception:
                if self.closing:
                    return
                log.warning("farm scheduling pass failed; the next tick tries again", exc_info=True)

    # the pass ----------------------------------------------------------------------------------

    async def run_pass(self) -> int:
        """Expire leases, then match queued prints to idle online printers; the number matched."""
        token = await self.store.lock(LOCK_TTL_MS)
        if token is None:
            return 0
        try:
            now = utcnow()
            await self._expire_leases(now)
            return await self._assign(now)
        finally:
            await self.store.unlock(token)

    async def _expire_leases(self, now: datetime) -> None:
        for state in (PrintState.ASSIGNED, PrintState.PRINTING, PrintState.PAUSED):
            for record in await self.store.prints(state):
                if record.lease_expires_at is None or record.lease_expires_at > now:
                    continue
                expire = functools.partial(lease_expired_changes, now=now)
                changed = await self.store.update_print(record.id, expire)
                if changed is not None and changed.printer_id is not None:
                    log.info("print %s interrupted: lease expired", changed.id)
                    interrupted = functools.partial(_printer_interrupted, print_id=changed.id)
                    await self.store.update_printer(changed.printer_id, interrupted)

    async def _assign(self, now: datetime) -> int:
        queued = await self.store.prints(PrintState.QUEUED)
        if not queued:
            return 0
        printers = await self.store.printers()
        idle = [p for p in printers if p.state is PrinterState.IDLE and is_online(p, now, self.times)]
        if not idle:
            return 0
        holding = (PrintState.ASSIGNED, PrintState.PRINTING, PrintState.PAUSED)
        active = [r for s in holding for r in await self.store.prints(s)]
        made = 0
        for pair in match(queued, idle, active):
            if await self._lease(pair.print_id, pair.printer_id, now):
                made += 1
        return made

    async def _lease(self, print_id: str, printer_id: str, now: datetime) -> bool:
        taken = await self.store.update_printer(
            printer_id,
            lambda p: p.model_copy(update={"state": PrinterState.PRINTING, "current_print": print_id})
            if p.state is PrinterState.IDLE
            else None,
        )
        if taken is None:
            return False
        lease_id = uuid.uuid4().hex
        expires = now + timedelta(seconds=self.times.lease_s)
        leased = await self.store.update_print(
            print_id,
            lambda r: r.model_copy(
                update={
                    "state": PrintState.ASSIGNED,
                    "printer_id": printer_id,
                    "lease_id": lease_id,
                    "lease_expires_at": expires,
                    "reason": None,
                    "pending_commands": [],
                }
            )
            if r.state is PrintState.QUEUED
            else None,
        )
        if leased is None:  # canceled meanwhile: give the printer back
            await self.store.update_printer(
                printer_id,
                lambda p: p.model_copy(update={"state": PrinterState.IDLE, "current_print": None})
                if p.current_print == print_id
                else None,
            )
            return False
        log.info("print %s leased to printer %s", print_id, printer_id)
        await self.store.wake(printer_id)
        return True


def _printer_interrupted(printer: PrinterRecord, print_id: str) -> PrinterRecord | None:
    if printer.current_print != print_id:
        return None
    return printer.model_copy(update={"state": PrinterState.INTERRUPTED})
