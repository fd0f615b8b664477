"""Crashes and outages: a killed worker, a stage that keeps killing its worker, Redis restarting mid-job."""

import os
import signal
import time
from pathlib import Path

from worker_harness import SLOW_SLICE, Harness, in_stage, stage_finished_counts, status_counts

from pentaslice.gcode_reader import read_gcode
from pentaslice_contracts.jobs import PLANAR_STAGES, JobRecord, JobStatus
from pentaslice_store import EmbeddedRedis

SHORT_VISIBILITY = {"PENTASLICE_VISIBILITY_TIMEOUT_S": "5"}
"""The broker hands an unacknowledged task to another worker after 5 s (3600 s in production)."""


def test_worker_killed_mid_slice_then_a_new_worker_finishes_the_job_once(
    harness: Harness, worker_process, models_dir: Path
) -> None:
    first = worker_process(env=SHORT_VISIBILITY)
    job_id = harness.submit(models_dir / "3DBenchy.stl", settings=SLOW_SLICE)
    harness.wait_event(job_id, in_stage("slice"), timeout_s=60)
    first.kill()
    killed = harness.record(job_id)
    assert (killed.status, killed.stage) == (JobStatus.RUNNING, "slice")
    assert "layers" not in killed.artifacts  # killed in the middle of the stage, not after it

    worker_process(env=SHORT_VISIBILITY)
    record = harness.wait_finished(job_id, timeout_s=90)
    assert record.status is JobStatus.SUCCEEDED, record.error
    assert record.attempts == {**dict.fromkeys(PLANAR_STAGES, 1), "slice": 2}
    events = harness.events(job_id)
    assert stage_finished_counts(events) == dict.fromkeys(PLANAR_STAGES, 1)  # each stage's outputs stored once
    assert status_counts(events, JobStatus.SUCCEEDED) == 1
    assert record.report is not None
    moves = read_gcode(harness.artifacts.get_bytes(record.artifacts["gcode"]).decode())
    assert moves.layer_count == record.report["layers"]


def kill_pool(worker_pid: int, pool_pids: list[int]) -> None:
    """SIGKILL the pool processes (not the worker's main process), as the kernel's OOM killer would."""
    assert pool_pids, f"worker {worker_pid} has no pool process"
    for pid in pool_pids:
        os.kill(pid, signal.SIGKILL)


def test_a_stage_that_keeps_killing_its_worker_fails_after_max_attempts(
    harness: Harness, worker_process, models_dir: Path
) -> None:
    worker = worker_process(env={"PENTASLICE_MAX_ATTEMPTS": "2"})
    job_id = harness.submit(models_dir / "3DBenchy.stl", settings=SLOW_SLICE)
    seen: set[str] = set()
    for attempt in (1, 2):
        event = harness.wait_event(job_id, lambda e: in_stage("slice")(e) and e.id not in seen, timeout_s=60)
        assert harness.record(job_id).attempts["slice"] == attempt
        seen.update(e.id for e in harness.events(job_id))
        kill_pool(worker.pid, worker.pool_pids())
        assert event.stage == "slice"
    record = harness.wait_finished(job_id, timeout_s=60)
    assert record.status is JobStatus.FAILED
    assert record.error is not None
    assert record.error.kind == "resources" and record.error.stage == "slice"
    assert record.error.reason == "the slice stage stopped its worker 2 times (out of memory or a crash?)"
    assert worker.process.poll() is None  # the worker itself lived on
    follow_up = harness.submit(models_dir / "y_shape.stl")
    assert harness.wait_finished(follow_up, timeout_s=60).status is JobStatus.SUCCEEDED


def test_redis_restart_mid_job_loses_no_record_and_the_job_finishes(
    worker_process, models_dir: Path, tmp_path: Path, data_dir: Path
) -> None:
    server = EmbeddedRedis(tmp_path / "own-redis")
    url = server.start()
    stack = Harness(url, data_dir)
    worker = None
    try:
        waiting = JobRecord(id="never-sent", owner="tester", source_name="x.stl", source_key="0" * 64)
        stack.jobs.create(waiting)
        worker = worker_process(redis_url=url)
        job_id = stack.submit(models_dir / "3DBenchy.stl", settings=SLOW_SLICE)
        stack.wait_event(job_id, in_stage("slice"), timeout_s=60)
        server.stop()
        time.sleep(1.0)  # the worker's stage keeps computing; its Redis calls wait and retry
        server.start()
        record = stack.wait_finished(job_id, timeout_s=90)
        assert record.status is JobStatus.SUCCEEDED, record.error
        assert stack.jobs.get("never-sent") == waiting
        assert [r.id for r in stack.jobs.list("tester", JobStatus.QUEUED)[0]] == ["never-sent"]
        assert status_counts(stack.events(job_id), JobStatus.SUCCEEDED) == 1
    finally:
        stack.close()
        if worker is not None:
            worker.stop()  # before its Redis goes away for good
        server.stop()
