"""Server-sent events of a job's progress stream (text/event-stream).

Each event's SSE ``id`` is its Redis stream id, so a reconnecting client that sends
``Last-Event-ID`` (or ``?after=``) gets exactly the events it missed. The stream ends after the
job's final status event; while idle it sends comment lines so proxies keep it open.
"""

from __future__ import annotations

import re
from collections.abc import AsyncIterator

from pentaslice_contracts.jobs import JobEvent, JobRecord
from pentaslice_store.jobs import AsyncJobStore

_STREAM_ID = re.compile(r"^(\d{1,20})(?:-(\d{1,20}))?$")
_U64_MAX = 2**64 - 1
HEARTBEAT = b": heartbeat\n\n"
RETRY_MS = 2000


def is_stream_id(text: str) -> bool:
    """Whether ``text`` is a Redis stream id (``1718000000000-0``; both parts fit in 64 bits)."""
    match = _STREAM_ID.match(text)
    return match is not None and all(int(part) <= _U64_MAX for part in match.groups("0"))


def format_event(event: JobEvent) -> bytes:
    data = event.model_dump_json()
    return f"id: {event.id}\nevent: {event.type}\ndata: {data}\n\n".encode()


def is_final(event: JobEvent) -> bool:
    return event.type == "status" and event.status.finished


async def _finished_or_gone(jobs: AsyncJobStore, job_id: str) -> bool:
    record: JobRecord | None = await jobs.get(job_id)
    return record is None or record.status.finished


async def job_events(jobs: AsyncJobStore, job_id: str, after: str | None, heartbeat_s: float) -> AsyncIterator[bytes]:
    """The SSE byte stream of ``job_id``'s events after stream id ``after`` (None: from the start)."""
    yield f"retry: {RETRY_MS}\n\n".encode()
    block_ms = max(1, int(heartbeat_s * 1000))
    while True:
        events = await jobs.read_events(job_id, after, None)
        if not events:
            if await _finished_or_gone(jobs, job_id):
                # The final event may have landed between the read and the status check: drain once.
                for event in await jobs.read_events(job_id, after, None):
                    yield format_event(event)
                return
            events = await jobs.read_events(job_id, after, block_ms)
            if not events:
                yield HEARTBEAT
                continue
        for event in events:
            yield format_event(event)
            after = event.id
            if is_final(event):
                return
