"""Key layout, Lua scripts and pure record helpers shared by JobStore (sync) and AsyncJobStore.

Layout (everything under ``pentaslice:``):

- ``pentaslice:job:{id}``            the JobRecord as JSON (pydantic ``model_dump_json``)
- ``pentaslice:job:{id}:events``     stream of JobEvents (field ``e`` = JSON), MAXLEN ~ 10000
- ``pentaslice:job:{id}:cancel``     present when a cancel was requested (cheap EXISTS for the stages)
- ``pentaslice:job:{id}:attempts``   hash stage -> deliveries (HINCRBY)
- ``pentaslice:jobs:all[:{status}]`` and ``pentaslice:jobs:owner:{owner}[:{status}]``: sorted sets of job
  ids scored by creation time in microseconds, so a list is one range read whatever the filter
- ``pentaslice:stats:stages``        hash of stage duration sums, counts and histogram buckets

A record changes only through a compare-and-set script (the new JSON is written only if the stored
JSON is still the one the change was computed from), so concurrent writers retry instead of losing
updates, and the status indexes move in the same atomic step.
"""

from __future__ import annotations

import base64
import binascii
from collections.abc import Collection, Mapping, Sequence
from datetime import datetime
from typing import Any

from redis.typing import EncodableT, FieldT

from pentaslice_contracts import InputError
from pentaslice_contracts.jobs import JobEvent, JobRecord, JobStatus, utcnow

PREFIX = "pentaslice:"
STATS_KEY = f"{PREFIX}stats:stages"
EVENTS_MAXLEN = 10_000
DURATION_BUCKETS_S: tuple[float, ...] = (0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 900.0)
"""Upper bounds of the stage-duration histogram (Prometheus ``le`` buckets; ``+Inf`` is the count)."""


class JobExists(ValueError):
    """``create`` was given the id of a job that is already stored."""


IMMUTABLE_FIELDS = frozenset({"id", "owner", "created_at"})

CREATE_SCRIPT = """
if redis.call('EXISTS', KEYS[1]) == 1 then return 0 end
redis.call('SET', KEYS[1], ARGV[1])
for i = 2, #KEYS do redis.call('ZADD', KEYS[i], ARGV[2], ARGV[3]) end
return 1
"""

# KEYS: record, old status indexes (all, owner), new status indexes (all, owner)
# ARGV: expected JSON, new JSON, id, score
CAS_SCRIPT = """
if redis.call('GET', KEYS[1]) ~= ARGV[1] then return 0 end
redis.call('SET', KEYS[1], ARGV[2])
if KEYS[2] ~= KEYS[4] then
  redis.call('ZREM', KEYS[2], ARGV[3])
  redis.call('ZREM', KEYS[3], ARGV[3])
  redis.call('ZADD', KEYS[4], ARGV[4], ARGV[3])
  redis.call('ZADD', KEYS[5], ARGV[4], ARGV[3])
end
return 1
"""

# KEYS: record, events, cancel, attempts, then every index the job is in; ARGV: expected JSON, id
DELETE_SCRIPT = """
if redis.call('GET', KEYS[1]) ~= ARGV[1] then return 0 end
redis.call('DEL', KEYS[1], KEYS[2], KEYS[3], KEYS[4])
for i = 5, #KEYS do redis.call('ZREM', KEYS[i], ARGV[2]) end
return 1
"""


def record_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}"


def events_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}:events"


def cancel_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}:cancel"


def attempts_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}:attempts"


def index_key(owner: str | None, status: JobStatus | None = None) -> str:
    base = f"{PREFIX}jobs:all" if owner is None else f"{PREFIX}jobs:owner:{owner}"
    return base if status is None else f"{base}:{status.value}"


def index_keys(record: JobRecord) -> list[str]:
    """Every sorted set the job is a member of."""
    return [
        index_key(None),
        index_key(record.owner),
        index_key(None, record.status),
        index_key(record.owner, record.status),
    ]


def score_of(record: JobRecord) -> int:
    """Creation time in integer microseconds: exact in a float64 score, so cursors compare exactly."""
    return round(record.created_at.timestamp() * 1_000_000)


def text(value: Any) -> str:
    """A Redis reply as str, whether the client decodes responses or not."""
    return value.decode() if isinstance(value, bytes | bytearray) else str(value)


def parse_record(raw: Any) -> JobRecord:
    return JobRecord.model_validate_json(raw)


def overlay(record: JobRecord, cancel_flag: bool, attempts: Mapping[Any, Any]) -> JobRecord:
    """The record with the live cancel flag and attempt counters (kept in their own keys)."""
    live = {text(stage): int(count) for stage, count in attempts.items()}
    if not live and cancel_flag == record.cancel_requested:
        return record
    return record.model_copy(
        update={"cancel_requested": cancel_flag or record.cancel_requested, "attempts": {**record.attempts, **live}}
    )


def apply_changes(record: JobRecord, changes: Mapping[str, Any]) -> JobRecord:
    """A validated copy of ``record`` with ``changes`` and a new ``updated_at``."""
    fixed = IMMUTABLE_FIELDS.intersection(changes)
    if fixed:
        raise ValueError(f"job fields {sorted(fixed)} cannot change")
    data = record.model_dump()
    data.update(changes)
    data["updated_at"] = max(utcnow(), record.updated_at)
    return JobRecord.model_validate(data)


def cas_keys(old: JobRecord, new: JobRecord) -> list[str]:
    return [
        record_key(old.id),
        index_key(None, old.status),
        index_key(old.owner, old.status),
        index_key(None, new.status),
        index_key(new.owner, new.status),
    ]


def event_fields(event: JobEvent) -> dict[FieldT, EncodableT]:
    return {"e": event.model_dump_json(exclude={"id"})}


def parse_event(stream_id: Any, fields: Mapping[Any, Any]) -> JobEvent:
    data = {text(k): v for k, v in fields.items()}
    return JobEvent.model_validate_json(data["e"]).model_copy(update={"id": text(stream_id)})


def encode_cursor(score: float, job_id: str) -> str:
    return base64.urlsafe_b64encode(f"{int(score)}:{job_id}".encode()).decode().rstrip("=")


def decode_cursor(cursor: str) -> tuple[int, str]:
    """(score, id) of the last job of the previous page; InputError for anything else."""
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode()
        score, job_id = raw.split(":", 1)
        return int(score), job_id
    except (ValueError, UnicodeDecodeError, binascii.Error):
        raise InputError("the cursor is not valid: pass the next_cursor of the previous page") from None


def page_after(batch: Sequence[Any], after: tuple[int, str] | None) -> list[tuple[str, float]]:
    """The members of a newest-first batch that come after the cursor.

    Equal scores are ordered by member, descending (ZRANGE ... REV), so the members already shown with
    the cursor's score are those at or above the cursor's id.
    """
    members = [(text(member), float(score)) for member, score in batch]
    if after is None:
        return members
    return [(m, s) for m, s in members if not (int(s) == after[0] and m >= after[1])]


def listed(
    members: Sequence[tuple[str, float]], raws: Sequence[Any], modes: Collection[str] | None
) -> list[tuple[JobRecord, float]]:
    """The (record, score) of ``members`` whose record still exists (None: deleted meanwhile) and, with
    ``modes``, is of one of them."""
    out = []
    for (_, score), raw in zip(members, raws, strict=True):
        if raw is None:
            continue
        record = parse_record(raw)
        if modes is None or record.mode in modes:
            out.append((record, score))
    return out


def next_cursor(found: Sequence[tuple[JobRecord, float]], limit: int) -> str | None:
    """The cursor after a page of ``limit`` of ``found``, or None when ``found`` holds no more."""
    if len(found) <= limit or limit == 0:
        return None
    record, score = found[limit - 1]
    return encode_cursor(score, record.id)


def status_counts(statuses: list[JobStatus], cards: list[Any]) -> dict[str, int]:
    return {status.value: int(card) for status, card in zip(statuses, cards, strict=True)}


def stage_stats(raw: Mapping[Any, Any]) -> dict[str, dict[str, Any]]:
    """``{stage: {"count": n, "sum_s": x, "buckets": {"0.05": n, ..., "+Inf": n}}}`` from the stats hash."""
    stages: dict[str, dict[str, Any]] = {}
    for field, value in raw.items():
        stage, kind, *bound = text(field).split(":")
        entry = stages.setdefault(stage, {"count": 0, "sum_s": 0.0, "buckets": {}})
        if kind == "count":
            entry["count"] = int(value)
        elif kind == "sum":
            entry["sum_s"] = float(value)
        elif kind == "le" and bound:
            entry["buckets"][bound[0]] = int(value)
    for entry in stages.values():
        buckets = {_bucket_name(b): entry["buckets"].get(_bucket_name(b), 0) for b in DURATION_BUCKETS_S}
        entry["buckets"] = {**buckets, "+Inf": entry["count"]}
    return stages


def _bucket_name(bound: float) -> str:
    return f"{bound:g}"


def duration_fields(stage: str, seconds: float) -> list[str]:
    """The histogram bucket fields a duration counts in (cumulative, as Prometheus expects)."""
    return [f"{stage}:le:{_bucket_name(b)}" for b in DURATION_BUCKETS_S if seconds <= b]


def retry_changes() -> dict[str, Any]:
    """What a retry resets: the job runs again from the first stage whose outputs are missing."""
    return {
        "status": JobStatus.QUEUED,
        "error": None,
        "progress": 0.0,
        "stage": None,
        "report": None,
        "cancel_requested": False,
        "attempts": {},
        "started_at": None,
        "finished_at": None,
    }


def finished_changes(status: JobStatus, now: datetime | None = None) -> dict[str, Any]:
    return {"status": status, "finished_at": now or utcnow()}
