"""JobStore on a real Redis: records, atomic updates under races, pagination, events, cancel, attempts."""

import asyncio
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime, timedelta

import pytest
import redis
from celery import Celery
from pydantic import ValidationError

from pentaslice_contracts import InputError
from pentaslice_contracts.jobs import QUEUE, JobError, JobEvent, JobRecord, JobStatus, task_name
from pentaslice_store import AsyncJobStore, JobExists, JobStore, celery_broker_url, connect_async

T0 = datetime(2025, 1, 1, tzinfo=UTC)


def job(job_id: str, owner: str = "alice", minutes: float = 0.0, **fields: object) -> JobRecord:
    data = {
        "id": job_id,
        "owner": owner,
        "source_name": "part.stl",
        "source_key": "0" * 64,
        "created_at": T0 + timedelta(minutes=minutes),
        **fields,
    }
    return JobRecord.model_validate(data)


@pytest.fixture
def store(clean_redis: redis.Redis) -> JobStore:
    return JobStore(clean_redis)


def test_create_get_and_duplicate_id(store: JobStore) -> None:
    record = job("j1", settings={"slice.layer_height_mm": 0.1})
    store.create(record)
    assert store.get("j1") == record
    assert store.get("nope") is None
    with pytest.raises(JobExists):
        store.create(job("j1", owner="mallory"))
    assert store.get("j1") == record


def test_update_changes_fields_and_bumps_updated_at(store: JobStore) -> None:
    store.create(job("j1"))
    before = store.get("j1")
    assert before is not None
    after = store.update("j1", progress=0.5, stage="slice", artifacts={"model": "a" * 64})
    assert (after.progress, after.stage, after.artifacts) == (0.5, "slice", {"model": "a" * 64})
    assert after.updated_at > before.updated_at
    assert store.get("j1") == after


def test_update_refuses_missing_jobs_invalid_values_and_identity_fields(store: JobStore) -> None:
    with pytest.raises(KeyError):
        store.update("missing", progress=0.1)
    store.create(job("j1"))
    with pytest.raises(ValidationError):
        store.update("j1", progress=2.0)
    with pytest.raises(ValueError, match="owner"):
        store.update("j1", owner="mallory")
    record = store.get("j1")
    assert record is not None and record.owner == "alice" and record.progress == 0.0


def test_transition_only_from_the_given_statuses(store: JobStore) -> None:
    store.create(job("j1"))
    assert store.transition("j1", [JobStatus.RUNNING], JobStatus.SUCCEEDED) is None
    running = store.transition("j1", [JobStatus.QUEUED], JobStatus.RUNNING, stage="ingest")
    assert running is not None and running.status is JobStatus.RUNNING and running.stage == "ingest"
    assert store.transition("j1", [JobStatus.QUEUED], JobStatus.CANCELED) is None
    assert store.transition("missing", [JobStatus.QUEUED], JobStatus.RUNNING) is None


def test_transition_race_has_exactly_one_winner(store: JobStore) -> None:
    for round_ in range(30):
        job_id = f"race{round_}"
        store.create(job(job_id, status=JobStatus.RUNNING))
        barrier = threading.Barrier(2)
        results: dict[str, JobRecord | None] = {}

        def attempt(
            target: JobStatus,
            job_id: str = job_id,
            barrier: threading.Barrier = barrier,
            results: dict[str, JobRecord | None] = results,
        ) -> None:
            barrier.wait(5)
            results[target.value] = store.transition(job_id, [JobStatus.RUNNING], target)

        threads = [threading.Thread(target=attempt, args=(s,)) for s in (JobStatus.CANCELED, JobStatus.SUCCEEDED)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(10)
        winners = [status for status, record in results.items() if record is not None]
        assert len(winners) == 1, results
        final = store.get(job_id)
        assert final is not None and final.status.value == winners[0]
        # the status indexes moved with the record: the job is listed under its final status only
        for status in JobStatus:
            ids = [r.id for r in store.list("alice", status, limit=100)[0]]
            assert (job_id in ids) == (status.value == winners[0])


def test_concurrent_updates_of_different_fields_lose_nothing(store: JobStore) -> None:
    store.create(job("j1"))
    rounds = 150

    def set_progress() -> None:
        for i in range(1, rounds + 1):
            store.update("j1", progress=i / rounds)

    def set_stage_seconds() -> None:
        for i in range(1, rounds + 1):
            store.update("j1", stage=f"s{i}")

    threads = [threading.Thread(target=set_progress), threading.Thread(target=set_stage_seconds)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(30)
    final = store.get("j1")
    assert final is not None
    assert (final.progress, final.stage) == (1.0, f"s{rounds}")


def test_list_pages_newest_first_with_status_filter_and_owner_isolation(store: JobStore) -> None:
    statuses = [JobStatus.QUEUED, JobStatus.RUNNING, JobStatus.SUCCEEDED]
    for i in range(25):
        store.create(job(f"a{i:02d}", minutes=i, status=statuses[i % 3]))
    for i in range(5):
        store.create(job(f"b{i}", owner="bob", minutes=i))
    # several jobs created in the same microsecond: the cursor still never repeats or skips one
    for i in range(7):
        store.create(job(f"tie{i}", minutes=100))

    def walk(owner: str | None, status: JobStatus | None, limit: int) -> list[str]:
        seen: list[str] = []
        cursor = None
        for _ in range(100):
            page, cursor = store.list(owner, status, cursor, limit)
            assert len(page) <= limit
            seen.extend(r.id for r in page)
            if cursor is None:
                return seen
        raise AssertionError("pagination did not end")

    alice = walk("alice", None, 4)
    assert len(alice) == len(set(alice)) == 32
    assert alice[:7] == sorted((f"tie{i}" for i in range(7)), reverse=True)
    assert alice[7:] == [f"a{i:02d}" for i in reversed(range(25))]  # newest first
    succeeded = walk("alice", JobStatus.SUCCEEDED, 3)
    assert succeeded == [f"a{i:02d}" for i in reversed(range(25)) if i % 3 == 2]
    assert walk("bob", None, 2) == [f"b{i}" for i in reversed(range(5))]
    assert walk("carol", None, 10) == []
    assert len(walk(None, None, 10)) == 37  # admins see everyone's
    first, cursor = store.list("alice", None, None, 32)
    assert len(first) == 32 and cursor is None


def test_list_by_mode_pages_past_the_other_modes(store: JobStore, redis_url: str) -> None:
    # two sliced jobs, one at each end, with 40 orientation previews between them and one mid-way
    modes = ["planar"] + ["orient"] * 20 + ["five-axis"] + ["orient"] * 20 + ["planar"]
    for i, mode in enumerate(modes):
        store.create(job(f"m{i:02d}", minutes=i, mode=mode))
    sliced = [f"m{i:02d}" for i in reversed(range(len(modes))) if modes[i] != "orient"]

    def walk(list_page: Callable[[str | None], tuple[list[JobRecord], str | None]]) -> list[list[str]]:
        pages, cursor = [], None
        for _ in range(20):
            page, cursor = list_page(cursor)
            pages.append([r.id for r in page])
            if cursor is None:
                return pages
        raise AssertionError("pagination did not end")

    wanted = ("planar", "five-axis")
    assert walk(lambda c: store.list("alice", None, c, 2, modes=wanted)) == [sliced[:2], sliced[2:]]
    assert walk(lambda c: store.list("alice", None, c, 3, modes=wanted)) == [sliced]
    previews = walk(lambda c: store.list("alice", None, c, 10, modes=["orient"]))
    assert [len(p) for p in previews] == [10, 10, 10, 10]
    assert [j for p in previews for j in p] == [
        f"m{i:02d}" for i in reversed(range(len(modes))) if modes[i] == "orient"
    ]
    assert store.list("bob", None, None, 10, modes=wanted) == ([], None)

    async def listed_async() -> list[str]:
        client = connect_async(redis_url)
        try:
            page, cursor = await AsyncJobStore(client).list("alice", None, None, 2, modes=wanted)
            assert cursor is not None
            rest, last = await AsyncJobStore(client).list("alice", None, cursor, 2, modes=wanted)
            assert last is None
            return [r.id for r in page + rest]
        finally:
            await client.aclose()

    assert asyncio.run(listed_async()) == sliced


def test_list_rejects_a_forged_cursor(store: JobStore) -> None:
    with pytest.raises(InputError, match="cursor"):
        store.list("alice", None, "not-a-cursor!", 10)


def test_delete_removes_the_job_everywhere(store: JobStore, clean_redis: redis.Redis) -> None:
    store.create(job("j1"))
    store.append_event("j1", JobEvent(status=JobStatus.QUEUED))
    store.request_cancel("j1")
    store.count_attempt("j1", "slice")
    assert store.delete("j1") is True
    assert store.get("j1") is None
    assert store.list("alice")[0] == [] and store.list(None, JobStatus.CANCELED)[0] == []
    assert store.read_events("j1") == []
    assert not store.cancel_requested("j1")
    assert [k for k in clean_redis.scan_iter("pentaslice:*") if "j1" in k] == []
    assert store.delete("j1") is False


def test_events_append_and_read_after(store: JobStore) -> None:
    ids = [
        store.append_event("j1", JobEvent(status=JobStatus.RUNNING, stage="slice", progress=i / 10)) for i in range(5)
    ]
    events = store.read_events("j1")
    assert [e.id for e in events] == ids
    assert [e.progress for e in events] == [0.0, 0.1, 0.2, 0.3, 0.4]
    later = store.read_events("j1", after=ids[1])
    assert [e.id for e in later] == ids[2:]
    assert store.read_events("j1", after=ids[-1]) == []
    assert len(store.read_events("j1", count=2)) == 2


def test_blocking_read_waits_for_the_next_event(store: JobStore) -> None:
    last = store.append_event("j1", JobEvent(status=JobStatus.RUNNING))
    start = time.monotonic()
    assert store.read_events("j1", after=last, block_ms=200) == []
    assert time.monotonic() - start >= 0.15
    timer = threading.Timer(0.2, lambda: store.append_event("j1", JobEvent(type="status", status=JobStatus.SUCCEEDED)))
    timer.start()
    woken = store.read_events("j1", after=last, block_ms=5000)
    timer.join()
    assert [e.status for e in woken] == [JobStatus.SUCCEEDED]


def test_cancel_of_a_queued_job_is_immediate(store: JobStore) -> None:
    store.create(job("j1"))
    record = store.request_cancel("j1")
    assert record is not None and record.status is JobStatus.CANCELED and record.finished_at is not None
    assert store.cancel_requested("j1")
    assert [e.status for e in store.read_events("j1")] == [JobStatus.CANCELED]


def test_cancel_of_a_running_job_sets_the_flag_for_the_stage(store: JobStore) -> None:
    store.create(job("j1", status=JobStatus.RUNNING))
    assert not store.cancel_requested("j1")
    record = store.request_cancel("j1")
    assert record is not None and record.status is JobStatus.RUNNING and record.cancel_requested
    assert store.cancel_requested("j1")
    listed = store.list("alice")[0][0]
    assert listed.cancel_requested  # also in the stored JSON, not only the flag key


def test_cancel_of_a_finished_or_missing_job_changes_nothing(store: JobStore) -> None:
    store.create(job("j1", status=JobStatus.SUCCEEDED))
    record = store.request_cancel("j1")
    assert record is not None and record.status is JobStatus.SUCCEEDED and not record.cancel_requested
    assert not store.cancel_requested("j1")
    assert store.request_cancel("missing") is None


def test_attempts_are_counted_per_stage(store: JobStore) -> None:
    store.create(job("j1"))
    assert [store.count_attempt("j1", "slice") for _ in range(3)] == [1, 2, 3]
    assert store.count_attempt("j1", "path") == 1
    record = store.get("j1")
    assert record is not None and record.attempts == {"slice": 3, "path": 1}


def test_retry_resets_a_failed_job_but_keeps_its_artifacts(store: JobStore) -> None:
    store.create(job("j1", status=JobStatus.RUNNING, artifacts={"model": "a" * 64}))
    assert store.reset_for_retry("j1") is None  # only failed or canceled jobs
    store.count_attempt("j1", "slice")
    store.request_cancel("j1")
    error = JobError(kind="resources", reason="ran out of memory in the slice stage", stage="slice")
    store.transition("j1", [JobStatus.RUNNING], JobStatus.FAILED, error=error)
    record = store.reset_for_retry("j1")
    assert record is not None
    fresh = store.get("j1")
    assert fresh is not None
    assert (fresh.status, fresh.error, fresh.attempts, fresh.cancel_requested) == (JobStatus.QUEUED, None, {}, False)
    assert fresh.artifacts == {"model": "a" * 64}
    assert [r.id for r in store.list("alice", JobStatus.QUEUED)[0]] == ["j1"]


def test_stats_count_jobs_by_status_and_stage_durations(store: JobStore) -> None:
    store.create(job("j1"))
    store.create(job("j2", status=JobStatus.FAILED))
    store.create(job("j3", status=JobStatus.FAILED))
    for seconds in (0.07, 0.3, 4.0):
        store.record_stage_duration("slice", seconds)
    stats = store.stats()
    assert stats["jobs"] == {"queued": 1, "running": 0, "succeeded": 0, "failed": 2, "canceled": 0}
    slice_stats = stats["stages"]["slice"]
    assert slice_stats["count"] == 3
    assert slice_stats["sum_s"] == pytest.approx(4.37)
    buckets = slice_stats["buckets"]
    assert (buckets["0.05"], buckets["0.1"], buckets["0.5"], buckets["5"], buckets["+Inf"]) == (0, 1, 2, 3, 3)
    assert stats["queue_depth"] == 0


def test_async_store_sees_and_changes_the_same_records(redis_url: str, store: JobStore) -> None:
    store.create(job("sync-made", minutes=1))

    async def scenario() -> None:
        client = connect_async(redis_url)
        jobs = AsyncJobStore(client)
        try:
            await jobs.create(job("async-made", minutes=2))
            with pytest.raises(JobExists):
                await jobs.create(job("async-made"))
            page, cursor = await jobs.list("alice", None, None, 1)
            assert [r.id for r in page] == ["async-made"] and cursor is not None
            page, cursor = await jobs.list("alice", None, cursor, 1)
            assert [r.id for r in page] == ["sync-made"] and cursor is None
            running = await jobs.transition("sync-made", [JobStatus.QUEUED], JobStatus.RUNNING)
            assert running is not None
            await jobs.update("sync-made", progress=0.25)
            event_id = await jobs.append_event("sync-made", JobEvent(status=JobStatus.RUNNING))
            assert [e.id for e in await jobs.read_events("sync-made")] == [event_id]
            canceled = await jobs.request_cancel("async-made")
            assert canceled is not None and canceled.status is JobStatus.CANCELED
            assert await jobs.cancel_requested("async-made")
            assert (await jobs.stats())["jobs"]["canceled"] == 1
            assert await jobs.reset_for_retry("async-made") is not None
            assert await jobs.delete("async-made")
            assert await jobs.get("async-made") is None
        finally:
            await client.aclose()

    asyncio.run(scenario())
    record = store.get("sync-made")
    assert record is not None and (record.status, record.progress) == (JobStatus.RUNNING, 0.25)


def test_stats_report_the_depth_of_the_stage_task_queue(store: JobStore, redis_url: str) -> None:
    client = Celery("depth-probe", broker=celery_broker_url(redis_url))
    try:
        for _ in range(3):
            client.send_task(task_name("ingest"), args=["no-such-job"], queue=QUEUE)
    finally:
        client.close()
    assert store.stats()["queue_depth"] == 3
