"""StageRunner in this process (real Redis and artifact store, no Celery): the decisions it makes."""

from collections.abc import Iterator
from pathlib import Path

import pytest
import redis
from billiard.exceptions import TimeLimitExceeded

from pentaslice_contracts.jobs import PLANAR_STAGES, JobRecord, JobStatus
from pentaslice_store import DirectoryStore, JobStore
from pentaslice_worker.runner import StageRunner

Sent = list[tuple[str, str]]


@pytest.fixture
def parts(clean_redis: redis.Redis, tmp_path: Path) -> Iterator[tuple[StageRunner, JobStore, DirectoryStore, Sent]]:
    jobs = JobStore(clean_redis)
    artifacts = DirectoryStore(tmp_path / "artifacts")
    sent: Sent = []
    yield (
        StageRunner(jobs, artifacts, lambda stage, job_id, run: sent.append((stage, job_id)), max_attempts=2),
        jobs,
        artifacts,
        sent,
    )


def make_job(jobs: JobStore, artifacts: DirectoryStore, models_dir: Path, job_id: str = "j1") -> JobRecord:
    data = (models_dir / "y_shape.stl").read_bytes()
    record = JobRecord(id=job_id, owner="t", source_name="y_shape.stl", source_key=artifacts.put_bytes(data))
    return jobs.create(record)


def test_a_stage_runs_stores_its_outputs_and_queues_the_next(parts, models_dir: Path) -> None:
    runner, jobs, artifacts, sent = parts
    make_job(jobs, artifacts, models_dir)
    assert runner.run("ingest", "j1") == "done"
    record = jobs.get("j1")
    assert record is not None and record.status is JobStatus.RUNNING
    assert artifacts.exists(record.artifacts["parts"])
    assert sent == [("orient", "j1")]
    assert runner.run("ingest", "j1") == "skipped"  # redelivered: outputs exist, chain not past it yet
    assert sent == [("orient", "j1"), ("orient", "j1")]
    jobs.update("j1", stage="path")
    assert runner.run("ingest", "j1") == "skipped"
    assert len(sent) == 2  # the chain moved on: no second copy of the next stage


def test_the_last_stage_builds_the_report_and_succeeds_once(parts, models_dir: Path) -> None:
    runner, jobs, artifacts, sent = parts
    make_job(jobs, artifacts, models_dir)
    for stage in PLANAR_STAGES:
        assert runner.run(stage, "j1") == "done"
    record = jobs.get("j1")
    assert record is not None and record.status is JobStatus.SUCCEEDED and record.report is not None
    assert sent == [(stage, "j1") for stage in PLANAR_STAGES[1:]]
    assert runner.run("gcode", "j1") == "finished"
    assert [e.status for e in jobs.read_events("j1") if e.type == "status"] == [JobStatus.RUNNING, JobStatus.SUCCEEDED]


def test_cancel_before_the_stage_starts(parts, models_dir: Path) -> None:
    runner, jobs, artifacts, _ = parts
    make_job(jobs, artifacts, models_dir)
    for stage in ("ingest", "orient", "support"):
        runner.run(stage, "j1")
    jobs.request_cancel("j1")
    assert runner.run("slice", "j1") == "canceled"
    record = jobs.get("j1")
    assert record is not None and record.status is JobStatus.CANCELED and "layers" not in record.artifacts


def test_attempts_past_the_limit_fail_the_job(parts, models_dir: Path) -> None:
    runner, jobs, artifacts, _ = parts
    make_job(jobs, artifacts, models_dir)
    jobs.count_attempt("j1", "ingest")
    jobs.count_attempt("j1", "ingest")  # two deliveries that never finished (their worker died)
    assert runner.run("ingest", "j1") == "failed"
    record = jobs.get("j1")
    assert record is not None and record.error is not None
    assert record.error.reason == "the ingest stage stopped its worker 2 times (out of memory or a crash?)"


def test_unknown_stage_and_missing_job(parts, models_dir: Path) -> None:
    runner, jobs, artifacts, _ = parts
    assert runner.run("ingest", "nobody") == "missing"
    make_job(jobs, artifacts, models_dir)
    assert runner.run("segment", "j1") == "failed"
    record = jobs.get("j1")
    assert record is not None and record.error is not None and "no segment stage in planar mode" in record.error.reason


def test_a_task_killed_by_the_hard_time_limit_fails_its_job(parts, models_dir: Path) -> None:
    runner, jobs, artifacts, _ = parts
    make_job(jobs, artifacts, models_dir)
    runner.run("ingest", "j1")
    runner.fail_unhandled("slice", "j1", TimeLimitExceeded(1800.0), time_limit_s=1800.0)
    record = jobs.get("j1")
    assert record is not None and record.status is JobStatus.FAILED and record.error is not None
    assert (record.error.kind, record.error.reason) == (
        "resources",
        "the slice stage took longer than 1800 s and was stopped",
    )
    runner.fail_unhandled("path", "j1", RuntimeError("late"), time_limit_s=1800.0)  # an over job stays as it is
    again = jobs.get("j1")
    assert again is not None and again.error == record.error


def test_tasks_of_an_earlier_run_are_dropped_after_a_retry(parts, models_dir: Path) -> None:
    runner, jobs, artifacts, sent = parts
    make_job(jobs, artifacts, models_dir)
    jobs.request_cancel("j1")  # canceled while queued: its ingest task is still in the queue
    assert jobs.get("j1").status is JobStatus.CANCELED
    again = jobs.reset_for_retry("j1")
    assert again is not None and again.run == 2
    assert runner.run("ingest", "j1", 1) == "stale"  # the old task: nothing runs twice
    assert sent == []
    assert runner.run("ingest", "j1", 2) == "done"
    assert sent == [("orient", "j1")]


def test_a_job_deleted_while_its_stage_runs_stops_quietly(parts, models_dir: Path) -> None:
    runner, jobs, artifacts, sent = parts
    make_job(jobs, artifacts, models_dir)
    for stage in ("ingest", "orient", "support"):
        assert runner.run(stage, "j1") == "done"
    real_update = jobs.update

    def delete_then_update(job_id: str, **changes: object) -> JobRecord:
        if "progress" in changes and changes["progress"] > 0.25:
            jobs.delete(job_id)
        return real_update(job_id, **changes)

    runner.progress_interval_s = 0.0
    jobs.update = delete_then_update  # type: ignore[method-assign]  # deletes for real, mid-stage
    assert runner.run("slice", "j1") == "canceled"
    assert jobs.get("j1") is None
    assert not jobs.redis.exists("pentaslice:job:j1:events"), "no orphan event stream"
    assert sent == [("orient", "j1"), ("support", "j1"), ("slice", "j1")], "nothing queued after the deleted job"
