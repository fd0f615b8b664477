"""AsyncJobStore: JobStore's methods as coroutines over ``redis.asyncio`` (for the API).

Same keys, scripts and semantics as ``jobs.JobStore`` (see its docstrings); only the I/O differs.
"""

from __future__ import annotations

import builtins
from collections.abc import Collection, Iterable
from typing import Any

import redis.asyncio

from pentaslice_contracts.jobs import QUEUE, JobEvent, JobRecord, JobStatus, utcnow
from pentaslice_store import _records as R
from pentaslice_store._records import JobExists


class AsyncJobStore:
    def __init__(self, client: redis.asyncio.Redis) -> None:
        self.redis = client
        self._create = client.register_script(R.CREATE_SCRIPT)
        self._cas = client.register_script(R.CAS_SCRIPT)
        self._delete = client.register_script(R.DELETE_SCRIPT)

    async def create(self, record: JobRecord) -> JobRecord:
        keys = [R.record_key(record.id), *R.index_keys(record)]
        if not await self._create(keys=keys, args=[record.model_dump_json(), R.score_of(record), record.id]):
            raise JobExists(f"job {record.id} already exists")
        return record

    async def get(self, job_id: str) -> JobRecord | None:
        pipe = self.redis.pipeline(transaction=False)
        pipe.get(R.record_key(job_id))
        pipe.exists(R.cancel_key(job_id))
        pipe.hgetall(R.attempts_key(job_id))
        raw, flag, attempts = await pipe.execute()
        if raw is None:
            return None
        return R.overlay(R.parse_record(raw), bool(flag), attempts)

    async def _raw(self, job_id: str) -> tuple[Any, JobRecord] | None:
        raw = await self.redis.get(R.record_key(job_id))
        return None if raw is None else (raw, R.parse_record(raw))

    async def _swap(self, current: tuple[Any, JobRecord], new: JobRecord) -> bool:
        raw, old = current
        args = [raw, new.model_dump_json(), old.id, R.score_of(old)]
        return bool(await self._cas(keys=R.cas_keys(old, new), args=args))

    async def transition(
        self, job_id: str, from_statuses: Iterable[JobStatus], to_status: JobStatus, **changes: Any
    ) -> JobRecord | None:
        allowed = set(from_statuses)
        while True:
            current = await self._raw(job_id)
            if current is None or current[1].status not in allowed:
                return None
            new = R.apply_changes(current[1], {**changes, "status": to_status})
            if await self._swap(current, new):
                return new

    async def update(self, job_id: str, **changes: Any) -> JobRecord:
        while True:
            current = await self._raw(job_id)
            if current is None:
                raise KeyError(job_id)
            new = R.apply_changes(current[1], changes)
            if await self._swap(current, new):
                return new

    async def delete(self, job_id: str) -> bool:
        while True:
            current = await self._raw(job_id)
            if current is None:
                return False
            raw, record = current
            keys = [
                R.record_key(job_id),
                R.events_key(job_id),
                R.cancel_key(job_id),
                R.attempts_key(job_id),
                *R.index_keys(record),
            ]
            if await self._delete(keys=keys, args=[raw, job_id]):
                return True

    async def list(
        self,
        owner: str | None,
        status: JobStatus | None = None,
        cursor: str | None = None,
        limit: int = 50,
        modes: Collection[str] | None = None,
    ) -> tuple[builtins.list[JobRecord], str | None]:
        after = R.decode_cursor(cursor) if cursor else None
        key = R.index_key(owner, status)
        top: float | str = "+inf" if after is None else after[0]
        found: builtins.list[tuple[JobRecord, float]] = []
        offset = 0
        batch_size = limit + 1 + 16
        while len(found) <= limit:
            batch = await self.redis.zrange(
                key, top, "-inf", desc=True, byscore=True, offset=offset, num=batch_size, withscores=True
            )
            if not batch:
                break
            offset += len(batch)
            members = R.page_after(batch, after)
            raws = await self.redis.mget([R.record_key(m) for m, _ in members]) if members else []
            found.extend(R.listed(members, raws, modes))
        return [record for record, _ in found[:limit]], R.next_cursor(found, limit)

    async def append_event(self, job_id: str, event: JobEvent) -> str:
        stream_id = await self.redis.xadd(
            R.events_key(job_id), R.event_fields(event), maxlen=R.EVENTS_MAXLEN, approximate=True
        )
        return R.text(stream_id)

    async def read_events(
        self, job_id: str, after: str | None = None, block_ms: int | None = None, count: int = 1000
    ) -> builtins.list[JobEvent]:
        reply: Any = await self.redis.xread({R.events_key(job_id): after or "0-0"}, count=count, block=block_ms)
        return [R.parse_event(sid, fields) for _, entries in (reply or []) for sid, fields in entries]

    async def request_cancel(self, job_id: str) -> JobRecord | None:
        record = await self.get(job_id)
        if record is None or record.status.finished:
            return record
        await self.redis.set(R.cancel_key(job_id), "1")
        canceled = await self.transition(
            job_id, [JobStatus.QUEUED], JobStatus.CANCELED, cancel_requested=True, finished_at=utcnow()
        )
        if canceled is not None:
            event = JobEvent(type="status", status=JobStatus.CANCELED, progress=canceled.progress)
            await self.append_event(job_id, event)
            return canceled
        try:
            await self.update(job_id, cancel_requested=True)
        except KeyError:
            return None
        return await self.get(job_id)

    async def cancel_requested(self, job_id: str) -> bool:
        return bool(await self.redis.exists(R.cancel_key(job_id)))

    async def reset_for_retry(self, job_id: str) -> JobRecord | None:
        current = await self.get(job_id)
        if current is None:
            return None
        retried = [JobStatus.FAILED, JobStatus.CANCELED]
        record = await self.transition(job_id, retried, JobStatus.QUEUED, run=current.run + 1, **R.retry_changes())
        if record is not None:
            await self.redis.delete(R.cancel_key(job_id), R.attempts_key(job_id))
        return record

    async def stats(self) -> dict[str, Any]:
        statuses = list(JobStatus)
        pipe = self.redis.pipeline(transaction=False)
        for status in statuses:
            pipe.zcard(R.index_key(None, status))
        pipe.hgetall(R.STATS_KEY)
        pipe.llen(QUEUE)
        *cards, raw, depth = await pipe.execute()
        return {"jobs": R.status_counts(statuses, cards), "stages": R.stage_stats(raw), "queue_depth": int(depth)}
