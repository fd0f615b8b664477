"""Printers, prints, agent keys and progress reports of the printer farm in Redis (async, for the API).

Layout (under ``pentaslice:``):

- ``printer:{id}``            PrinterRecord JSON;  ``printers`` sorted set of ids by creation time
- ``agentkey:{sha256}``       the printer id an agent key belongs to (keys are stored hashed only)
- ``print:{id}``              PrintRecord JSON;  ``prints:all``, ``prints:owner:{owner}`` and
  ``prints:state:{state}`` sorted sets of ids by creation time (the scheduler reads the queued one)
- ``print:{id}:reports``      stream of the ProgressReports taken, in seq order
- ``farm:events``             stream of FarmEvents (every printer and print change), for live views
- ``farm:lock``               the scheduler's lock (one pass at a time across API processes)
- channel ``farm:wake``       a printer id was given work: its long poll should look again

Records change only by compare-and-set (as jobs do): the new JSON is written only if the stored JSON
is still the one the change was computed from, with the index moves, the reports and the event in
the same script, so a report is stored exactly when the record that counts it is.
"""

from __future__ import annotations

import hashlib
import secrets
import uuid
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Literal, TypeVar

import redis.asyncio
from pydantic import BaseModel, ConfigDict, Field

from pentaslice_contracts.farm import (
    AGENT_KEY_PREFIX,
    PrinterRecord,
    PrintRecord,
    PrintState,
    ProgressReport,
)
from pentaslice_contracts.jobs import utcnow
from pentaslice_store._records import PREFIX, text

PRINTERS_KEY = f"{PREFIX}printers"
EVENTS_KEY = f"{PREFIX}farm:events"
LOCK_KEY = f"{PREFIX}farm:lock"
WAKE_CHANNEL = f"{PREFIX}farm:wake"
EVENTS_MAXLEN = 50_000
REPORTS_MAXLEN = 200_000

# KEYS: record, old index, new index, reports stream, events stream
# ARGV: expected JSON ('' = must not exist), new JSON, id, score, event JSON, report JSONs...
CAS_SCRIPT = f"""
local current = redis.call('GET', KEYS[1])
if ARGV[1] == '' then
  if current then return 0 end
elseif current ~= ARGV[1] then
  return 0
end
redis.call('SET', KEYS[1], ARGV[2])
if KEYS[2] ~= KEYS[3] then
  if KEYS[2] ~= '' then redis.call('ZREM', KEYS[2], ARGV[3]) end
  redis.call('ZADD', KEYS[3], ARGV[4], ARGV[3])
end
for i = 6, #ARGV do
  redis.call('XADD', KEYS[4], 'MAXLEN', '~', {REPORTS_MAXLEN}, '*', 'r', ARGV[i])
end
redis.call('XADD', KEYS[5], 'MAXLEN', '~', {EVENTS_MAXLEN}, '*', 'e', ARGV[5])
return 1
"""

RELEASE_SCRIPT = """
if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('DEL', KEYS[1]) end
return 0
"""


class FarmEvent(BaseModel):
    """One change of the farm, as the live views see it."""

    model_config = ConfigDict(frozen=True)

    id: str | None = Field(None, description="Redis stream id (SSE id).")
    kind: Literal["printer", "print"]
    object_id: str
    state: str
    owner: str | None = Field(None, description="A print's owner (whose view it belongs in); None for printers.")
    at: str = Field(default_factory=lambda: utcnow().isoformat())


def key_hash(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8", errors="surrogateescape")).hexdigest()


def new_agent_key() -> str:
    return AGENT_KEY_PREFIX + secrets.token_urlsafe(32)


def printer_key(printer_id: str) -> str:
    return f"{PREFIX}printer:{printer_id}"


def agentkey_key(digest: str) -> str:
    return f"{PREFIX}agentkey:{digest}"


def print_key(print_id: str) -> str:
    return f"{PREFIX}print:{print_id}"


def reports_key(print_id: str) -> str:
    return f"{PREFIX}print:{print_id}:reports"


def print_index(state: PrintState | None = None, owner: str | None = None) -> str:
    if owner is not None:
        return f"{PREFIX}prints:owner:{owner}"
    return f"{PREFIX}prints:all" if state is None else f"{PREFIX}prints:state:{state.value}"


def _score(record: PrinterRecord | PrintRecord) -> int:
    return round(record.created_at.timestamp() * 1_000_000)


R = TypeVar("R", PrinterRecord, PrintRecord)
Change = Callable[[R], R | None]
"""Computes the new record from the current one; None leaves it as it is (the change does not apply)."""


class FarmStore:
    def __init__(self, client: redis.asyncio.Redis) -> None:
        self.redis = client
        self._cas = client.register_script(CAS_SCRIPT)
        self._release = client.register_script(RELEASE_SCRIPT)

    # printers ----------------------------------------------------------------------------------

    async def create_printer(self, record: PrinterRecord) -> tuple[PrinterRecord, str]:
        """Store a new printer and its freshly made agent key (returned once, stored hashed)."""
        key = new_agent_key()
        await self.redis.set(agentkey_key(key_hash(key)), record.id)
        stored = await self._write(record, None, PRINTERS_KEY, "", PRINTERS_KEY)
        if not stored:
            raise ValueError(f"printer {record.id} already exists")
        return record, key

    async def printer_of_key(self, key: str) -> str | None:
        found = await self.redis.get(agentkey_key(key_hash(key)))
        return None if found is None else text(found)

    async def get_printer(self, printer_id: str) -> PrinterRecord | None:
        raw = await self.redis.get(printer_key(printer_id))
        return None if raw is None else PrinterRecord.model_validate_json(raw)

    async def printers(self) -> list[PrinterRecord]:
        ids = [text(i) for i in await self.redis.zrange(PRINTERS_KEY, 0, -1)]
        if not ids:
            return []
        raws = await self.redis.mget([printer_key(i) for i in ids])
        return [PrinterRecord.model_validate_json(raw) for raw in raws if raw is not None]

    async def update_printer(self, printer_id: str, change: Change[PrinterRecord]) -> PrinterRecord | None:
        """Apply ``change`` atomically; None when the printer is missing or the change declined."""

        async def read() -> tuple[Any, PrinterRecord] | None:
            raw = await self.redis.get(printer_key(printer_id))
            return None if raw is None else (raw, PrinterRecord.model_validate_json(raw))

        async def write(raw: Any, old: PrinterRecord, new: PrinterRecord) -> bool:
            return await self._write(new, raw, PRINTERS_KEY, PRINTERS_KEY, PRINTERS_KEY)

        return await _cas_loop(read, write, change)

    async def delete_printer(self, printer_id: str) -> None:
        pipe = self.redis.pipeline(transaction=True)
        pipe.delete(printer_key(printer_id))
        pipe.zrem(PRINTERS_KEY, printer_id)
        await pipe.execute()
        async for key in self.redis.scan_iter(match=f"{PREFIX}agentkey:*", count=500):
            if text(await self.redis.get(key) or "") == printer_id:
                await self.redis.delete(key)

    # prints ------------------------------------------------------------------------------------

    async def create_print(self, record: PrintRecord) -> PrintRecord:
        if not await self._write(record, None, print_index(), "", print_index(record.state)):
            raise ValueError(f"print {record.id} already exists")
        score = _score(record)
        pipe = self.redis.pipeline(transaction=False)
        pipe.zadd(print_index(), {record.id: score})
        pipe.zadd(print_index(owner=record.owner), {record.id: score})
        await pipe.execute()
        return record

    async def get_print(self, print_id: str) -> PrintRecord | None:
        raw = await self.redis.get(print_key(print_id))
        return None if raw is None else PrintRecord.model_validate_json(raw)

    async def get_prints(self, ids: Sequence[str]) -> list[PrintRecord]:
        if not ids:
            return []
        raws = await self.redis.mget([print_key(i) for i in ids])
        return [PrintRecord.model_validate_json(raw) for raw in raws if raw is not None]

    async def prints(
        self, state: PrintState | None = None, owner: str | None = None, limit: int = 1000
    ) -> list[PrintRecord]:
        """Prints oldest first, filtered by state and owner (the owner filter reads the owner's index)."""
        index = print_index(owner=owner) if owner is not None else print_index(state)
        ids = [text(i) for i in await self.redis.zrange(index, 0, -1)]
        records = await self.get_prints(ids)
        chosen = [r for r in records if state is None or r.state is state]
        return chosen[-limit:] if len(chosen) > limit else chosen

    async def count(self, state: PrintState) -> int:
        return int(await self.redis.zcard(print_index(state)))

    async def update_print(
        self,
        print_id: str,
        change: Change[PrintRecord],
        reports: Callable[[PrintRecord], list[ProgressReport]] | None = None,
    ) -> PrintRecord | None:
        """Apply ``change`` atomically; ``reports(old)`` are the reports stored with it (same script)."""

        async def read() -> tuple[Any, PrintRecord] | None:
            raw = await self.redis.get(print_key(print_id))
            return None if raw is None else (raw, PrintRecord.model_validate_json(raw))

        async def write(raw: Any, old: PrintRecord, new: PrintRecord) -> bool:
            extra = reports(old) if reports is not None else []
            jsons = [r.model_dump_json() for r in extra]
            return await self._write(new, raw, print_index(), print_index(old.state), print_index(new.state), jsons)

        return await _cas_loop(read, write, change)

    async def reports(self, print_id: str, after: str = "-", count: int = 10_000) -> list[tuple[str, ProgressReport]]:
        """Stored reports in order, with their stream ids (``after`` = exclusive stream id, '-' = start)."""
        start = "-" if after == "-" else f"({after}"
        entries: Any = await self.redis.xrange(reports_key(print_id), start, "+", count=count)
        out: list[tuple[str, ProgressReport]] = []
        for sid, fields in entries:
            data = {text(k): v for k, v in fields.items()}
            out.append((text(sid), ProgressReport.model_validate_json(data["r"])))
        return out

    # events, lock, wake ------------------------------------------------------------------------

    async def events(self, after: str | None, block_ms: int | None, count: int = 500) -> list[FarmEvent]:
        start = after or "0-0"
        if block_ms is None:
            entries: Any = await self.redis.xrange(EVENTS_KEY, f"({start}" if after else "-", "+", count=count)
            pairs = list(entries)
        else:
            reply: Any = await self.redis.xread({EVENTS_KEY: start if after else "$"}, count=count, block=block_ms)
            pairs = [(sid, fields) for _, batch in reply for sid, fields in batch]
        out: list[FarmEvent] = []
        for sid, fields in pairs:
            data = {text(k): v for k, v in fields.items()}
            out.append(FarmEvent.model_validate_json(data["e"]).model_copy(update={"id": text(sid)}))
        return out

    async def last_event_id(self) -> str | None:
        entries: Any = await self.redis.xrevrange(EVENTS_KEY, "+", "-", count=1)
        return text(entries[0][0]) if entries else None

    async def lock(self, ttl_ms: int) -> str | None:
        """The scheduler lock's token when this caller got it, else None (another pass is running)."""
        token = uuid.uuid4().hex
        got = await self.redis.set(LOCK_KEY, token, nx=True, px=ttl_ms)
        return token if got else None

    async def unlock(self, token: str) -> None:
        await self._release(keys=[LOCK_KEY], args=[token])

    async def wake(self, printer_id: str) -> None:
        await self.redis.publish(WAKE_CHANNEL, printer_id)

    # ------------------------------------------------------------------------------------------

    async def _write(
        self,
        new: PrinterRecord | PrintRecord,
        expected: Any,
        _all_index: str,
        old_index: str,
        new_index: str,
        report_jsons: Sequence[str] = (),
    ) -> bool:
        is_printer = isinstance(new, PrinterRecord)
        key = printer_key(new.id) if is_printer else print_key(new.id)
        stream = reports_key(new.id) if not is_printer else f"{PREFIX}printer:{new.id}:unused"
        owner = None if isinstance(new, PrinterRecord) else new.owner
        event = FarmEvent(
            kind="printer" if is_printer else "print", object_id=new.id, state=new.state.value, owner=owner
        )
        args: list[Any] = [
            "" if expected is None else expected,
            new.model_dump_json(),
            new.id,
            _score(new),
            event.model_dump_json(exclude={"id"}),
            *report_jsons,
        ]
        return bool(await self._cas(keys=[key, old_index, new_index, stream, EVENTS_KEY], args=args))


async def _cas_loop(
    read: Callable[[], Awaitable[tuple[Any, R] | None]],
    write: Callable[[Any, R, R], Awaitable[bool]],
    change: Change[R],
) -> R | None:
    while True:
        current = await read()
        if current is None:
            return None
        raw, old = current
        new = change(old)
        if new is None:
            return None
        new = new.model_copy(update={"updated_at": max(utcnow(), old.updated_at)})
        if await write(raw, old, new):
            return new
