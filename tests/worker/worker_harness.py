"""Submit jobs the way the API does (artifact store + JobStore + send_task by name) and watch them."""

import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from celery import Celery

from pentaslice_contracts.jobs import QUEUE, JobEvent, JobRecord, JobStatus, task_name
from pentaslice_store import DirectoryStore, JobStore, celery_broker_url, connect

# Settings that make the dragon's slice stage long enough (about 3 s here) to act in the middle of it
# while its later stages stay short: thin layers sectioned twice (contour "inside"), one bare wall.
SLOW_SLICE = {
    "slice.layer_height_mm": 0.05,
    "slice.first_layer_height_mm": 0.05,
    "slice.contour_mode": "inside",
    "path.wall_count": 1,
    "path.infill_density_ratio": 0,
    "path.top_layers": 0,
    "path.bottom_layers": 0,
    "path.gap_fill": False,
}


class Harness:
    """A client of the stack: what the API does to create a job, and ways to wait on its progress."""

    def __init__(self, redis_url: str, data_dir: Path) -> None:
        self.redis = connect(redis_url)
        self.jobs = JobStore(self.redis)
        self.artifacts = DirectoryStore(data_dir / "artifacts")
        self.celery = Celery("pentaslice-test-client", broker=celery_broker_url(redis_url))
        self.celery.conf.update(task_ignore_result=True, broker_connection_retry_on_startup=True)

    def submit(
        self,
        source: Path | bytes,
        name: str | None = None,
        settings: dict[str, Any] | None = None,
        printer: str = "generic-3axis",
        owner: str = "tester",
        mode: str = "planar",
    ) -> str:
        data = source.read_bytes() if isinstance(source, Path) else source
        source_name = name or (source.name if isinstance(source, Path) else "upload.stl")
        key = self.artifacts.put_bytes(data)
        job_id = uuid.uuid4().hex
        record = JobRecord(
            id=job_id,
            owner=owner,
            printer=printer,
            settings=settings or {},
            source_name=source_name,
            source_key=key,
            source_bytes=len(data),
            mode=mode,
        )
        self.jobs.create(record)
        self.send("ingest", job_id)
        return job_id

    def send(self, stage: str, job_id: str) -> None:
        self.celery.send_task(task_name(stage), args=[job_id], queue=QUEUE)

    def record(self, job_id: str) -> JobRecord:
        record = self.jobs.get(job_id)
        assert record is not None, f"job {job_id} is gone"
        return record

    def wait_finished(self, job_id: str, timeout_s: float) -> JobRecord:
        deadline = time.monotonic() + timeout_s
        while True:
            record = self.record(job_id)
            if record.status.finished:
                return record
            if time.monotonic() > deadline:
                raise AssertionError(f"job {job_id} still {record.status.value} ({record.stage}) after {timeout_s} s")
            time.sleep(0.05)

    def wait_event(self, job_id: str, matches: Callable[[JobEvent], bool], timeout_s: float) -> JobEvent:
        """The first event (from the start of the stream) that ``matches``; fails after the timeout."""
        deadline = time.monotonic() + timeout_s
        after: str | None = None
        while (left := deadline - time.monotonic()) > 0:
            for event in self.jobs.read_events(job_id, after=after, block_ms=max(1, int(min(left, 0.5) * 1000))):
                after = event.id
                if matches(event):
                    return event
        raise AssertionError(f"no matching event of job {job_id} within {timeout_s} s")

    def events(self, job_id: str) -> list[JobEvent]:
        return self.jobs.read_events(job_id)

    def close(self) -> None:
        self.celery.close()
        self.redis.close()


def in_stage(stage: str) -> Callable[[JobEvent], bool]:
    """An event that proves the stage is under way: its first progress report."""
    return lambda e: e.type == "progress" and e.stage == stage


def stage_finished_counts(events: list[JobEvent]) -> dict[str, int]:
    """How many times each stage stored its outputs (one 'finished' stage event per store)."""
    counts: dict[str, int] = {}
    for event in events:
        if event.type == "stage" and (event.message or "").startswith("finished") and event.stage:
            counts[event.stage] = counts.get(event.stage, 0) + 1
    return counts


def status_counts(events: list[JobEvent], status: JobStatus) -> int:
    return sum(1 for e in events if e.type == "status" and e.status is status)
