"""Job records, progress events, cancel flags and attempt counters in Redis (sync client).

``AsyncJobStore`` (redis.asyncio, for the API) has the same methods as coroutines. Both accept a
client made with or without ``decode_responses``; ``connect`` in ``embedded`` makes a decoding one.
See ``_records`` for the key layout.
"""

from __future__ import annotations

import builtins
from collections.abc import Collection, Iterable
from typing import Any

import redis

from pentaslice_contracts.jobs import QUEUE, JobEvent, JobRecord, JobStatus, utcnow
from pentaslice_store import _records as R
from pentaslice_store._records import JobExists
from pentaslice_store.jobs_async import AsyncJobStore

__all__ = ["AsyncJobStore", "JobExists", "JobStore"]


class JobStore:
    def __init__(self, client: redis.Redis) -> None:
        self.redis = client
        self._create = client.register_script(R.CREATE_SCRIPT)
        self._cas = client.register_script(R.CAS_SCRIPT)
        self._delete = client.register_script(R.DELETE_SCRIPT)

    # records -----------------------------------------------------------------------------------

    def create(self, record: JobRecord) -> JobRecord:
        """Store a new job and index it; JobExists when the id is taken."""
        keys = [R.record_key(record.id), *R.index_keys(record)]
        if not self._create(keys=keys, args=[record.model_dump_json(), R.score_of(record), record.id]):
            raise JobExists(f"job {record.id} already exists")
        return record

    def get(self, job_id: str) -> JobRecord | None:
        pipe = self.redis.pipeline(transaction=False)
        pipe.get(R.record_key(job_id))
        pipe.exists(R.cancel_key(job_id))
        pipe.hgetall(R.attempts_key(job_id))
        raw, flag, attempts = pipe.execute()
        if raw is None:
            return None
        return R.overlay(R.parse_record(raw), bool(flag), attempts)

    def _raw(self, job_id: str) -> tuple[Any, JobRecord] | None:
        raw = self.redis.get(R.record_key(job_id))
        return None if raw is None else (raw, R.parse_record(raw))

    def transition(
        self, job_id: str, from_statuses: Iterable[JobStatus], to_status: JobStatus, **changes: Any
    ) -> JobRecord | None:
        """Change the status (and ``changes``) only if the current status is one of ``from_statuses``.

        Returns the new record, or None when the job is missing or in another status: the loser of a
        race between cancel and the worker learns it here.
        """
        allowed = set(from_statuses)
        while True:
            current = self._raw(job_id)
            if current is None or current[1].status not in allowed:
                return None
            new = R.apply_changes(current[1], {**changes, "status": to_status})
            if self._swap(current, new):
                return new

    def update(self, job_id: str, **changes: Any) -> JobRecord:
        """Atomic read-modify-write of the given fields (bumps ``updated_at``); KeyError when missing."""
        while True:
            current = self._raw(job_id)
            if current is None:
                raise KeyError(job_id)
            new = R.apply_changes(current[1], changes)
            if self._swap(current, new):
                return new

    def _swap(self, current: tuple[Any, JobRecord], new: JobRecord) -> bool:
        raw, old = current
        args = [raw, new.model_dump_json(), old.id, R.score_of(old)]
        return bool(self._cas(keys=R.cas_keys(old, new), args=args))

    def delete(self, job_id: str) -> bool:
        """Remove the job, its events, flags and index entries (not its artifacts). False if missing."""
        while True:
            current = self._raw(job_id)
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
            if self._delete(keys=keys, args=[raw, job_id]):
                return True

    def list(
        self,
        owner: str | None,
        status: JobStatus | None = None,
        cursor: str | None = None,
        limit: int = 50,
        modes: Collection[str] | None = None,
    ) -> tuple[builtins.list[JobRecord], str | None]:
        """A page of jobs, newest first, and the cursor of the next page (None on the last page).

        ``owner=None`` lists every owner's jobs (admins); ``modes``: only jobs of these modes. InputError
        for a malformed cursor.
        """
        after = R.decode_cursor(cursor) if cursor else None
        key = R.index_key(owner, status)
        top: float | str = "+inf" if after is None else after[0]
        found: builtins.list[tuple[JobRecord, float]] = []
        offset = 0
        batch_size = limit + 1 + 16
        while len(found) <= limit:
            batch = self.redis.zrange(
                key, top, "-inf", desc=True, byscore=True, offset=offset, num=batch_size, withscores=True
            )
            if not batch:
                break
            offset += len(batch)
            members = R.page_after(batch, after)
            raws = self.redis.mget([R.record_key(m) for m, _ in members]) if members else []
            found.extend(R.listed(members, raws, modes))
        return [record for record, _ in found[:limit]], R.next_cursor(found, limit)

    # events ------------------------------------------------------------------------------------

    def append_event(self, job_id: str, event: JobEvent) -> str:
        """Add to the job's stream (trimmed to about 10000 entries); returns the stream id."""
        stream_id = self.redis.xadd(
            R.events_key(job_id), R.event_fields(event), maxlen=R.EVENTS_MAXLEN, approximate=True
        )
        return R.text(stream_id)

    def read_events(
        self, job_id: str, after: str | None = None, block_ms: int | None = None, count: int = 1000
    ) -> builtins.list[JobEvent]:
        """Events after stream id ``after`` (all when None), waiting up to ``block_ms`` for the first."""
        reply: Any = self.redis.xread({R.events_key(job_id): after or "0-0"}, count=count, block=block_ms)
        return [R.parse_event(sid, fields) for _, entries in (reply or []) for sid, fields in entries]

    # cancel and attempts -----------------------------------------------------------------------

    def request_cancel(self, job_id: str) -> JobRecord | None:
        """Flag the job for cancel; a job no stage has started yet is canceled at once.

        Returns the record after the request (None when missing); a finished job is left as it is.
        """
        record = self.get(job_id)
        if record is None or record.status.finished:
            return record
        self.redis.set(R.cancel_key(job_id), "1")
        canceled = self.transition(
            job_id, [JobStatus.QUEUED], JobStatus.CANCELED, cancel_requested=True, finished_at=utcnow()
        )
        if canceled is not None:
            event = JobEvent(type="status", status=JobStatus.CANCELED, progress=canceled.progress)
            self.append_event(job_id, event)
            return canceled
        try:
            self.update(job_id, cancel_requested=True)
        except KeyError:
            return None
        return self.get(job_id)

    def cancel_requested(self, job_id: str) -> bool:
        return bool(self.redis.exists(R.cancel_key(job_id)))

    def count_attempt(self, job_id: str, stage: str) -> int:
        """Count one more delivery of ``stage`` for the job and return the count (1 on the first)."""
        return int(self.redis.hincrby(R.attempts_key(job_id), stage, 1))

    def reset_for_retry(self, job_id: str) -> JobRecord | None:
        """Make a failed or canceled job queued again (stored artifacts are kept, so finished stages
        are skipped); None when the job is missing or not failed/canceled. The caller enqueues it."""
        current = self.get(job_id)
        if current is None:
            return None
        retried = [JobStatus.FAILED, JobStatus.CANCELED]
        record = self.transition(job_id, retried, JobStatus.QUEUED, run=current.run + 1, **R.retry_changes())
        if record is not None:
            self.redis.delete(R.cancel_key(job_id), R.attempts_key(job_id))
        return record

    # metrics -----------------------------------------------------------------------------------

    def record_stage_duration(self, stage: str, seconds: float) -> None:
        pipe = self.redis.pipeline(transaction=True)
        pipe.hincrbyfloat(R.STATS_KEY, f"{stage}:sum", seconds)
        pipe.hincrby(R.STATS_KEY, f"{stage}:count", 1)
        for field in R.duration_fields(stage, seconds):
            pipe.hincrby(R.STATS_KEY, field, 1)
        pipe.execute()

    def stats(self) -> dict[str, Any]:
        """``{"jobs": {status: n}, "stages": {stage: {"count", "sum_s", "buckets"}}, "queue_depth": n}``."""
        statuses = list(JobStatus)
        pipe = self.redis.pipeline(transaction=False)
        for status in statuses:
            pipe.zcard(R.index_key(None, status))
        pipe.hgetall(R.STATS_KEY)
        pipe.llen(QUEUE)
        *cards, raw, depth = pipe.execute()
        return {"jobs": R.status_counts(statuses, cards), "stages": R.stage_stats(raw), "queue_depth": int(depth)}
