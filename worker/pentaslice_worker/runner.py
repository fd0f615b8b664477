"""Run one pipeline stage of one job: the body of every stage task.

A task carries only the job id. The runner reads the record, fetches the stage's input artifacts,
runs ``pipeline.run_stage``, stores the outputs, and only then enqueues the next stage, so a crash at
any point leaves either no outputs (the redelivered task runs the stage again) or complete outputs
(the redelivered task skips it). Failures become a failed job with a reason; the worker lives on.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from celery.exceptions import SoftTimeLimitExceeded, TimeLimitExceeded

from pentaslice import pipeline
from pentaslice_contracts import PentasliceError, Settings, apply_overrides, load_profile
from pentaslice_contracts.jobs import JobError, JobEvent, JobRecord, JobStatus, utcnow
from pentaslice_store import ArtifactStore, JobStore

log = logging.getLogger("pentaslice.worker")

Enqueue = Callable[[str, str, int], None]
"""Queue the task of (stage name, job id, run)."""

EventType = Literal["status", "stage", "progress", "warning"]
ACTIVE = (JobStatus.QUEUED, JobStatus.RUNNING)


class JobCanceled(Exception):
    """Raised from the progress callback to stop a stage whose job was canceled."""


class StageRunner:
    def __init__(
        self,
        jobs: JobStore,
        artifacts: ArtifactStore,
        enqueue: Enqueue,
        max_attempts: int = 3,
        soft_time_limit_s: float = 1500.0,
        progress_interval_s: float = 0.2,
    ) -> None:
        self.jobs = jobs
        self.artifacts = artifacts
        self.enqueue = enqueue
        self.max_attempts = max_attempts
        self.soft_time_limit_s = soft_time_limit_s
        self.progress_interval_s = progress_interval_s

    def run(self, stage_name: str, job_id: str, run: int | None = None) -> str:
        """Run ``stage_name`` for the job; returns what happened: done, skipped, canceled, failed,
        finished (the job was already over), missing (the job was deleted) or stale (the task
        belongs to an earlier submission of a job that was retried since)."""
        record = self.jobs.get(job_id)
        if record is None:
            log.warning("job %s: %s task for a job that no longer exists", job_id, stage_name)
            return "missing"
        if run is not None and run != record.run:
            log.info("job %s: %s task of run %d dropped, the job is on run %d", job_id, stage_name, run, record.run)
            return "stale"
        if record.status.finished:
            log.info("job %s: %s task for a %s job, nothing to do", job_id, stage_name, record.status.value)
            return "finished"
        if record.cancel_requested:
            self._cancel(job_id, stage_name)
            return "canceled"
        try:
            stages = pipeline.stages_for(record.mode)
            index = [s.name for s in stages].index(stage_name)
        except (PentasliceError, ValueError):
            self._fail(job_id, JobError(kind="internal", reason=f"no {stage_name} stage in {record.mode} mode"))
            return "failed"
        if self._outputs_stored(record, stages[index]):
            log.info("job %s: %s outputs already stored, stage skipped", job_id, stage_name)
            return self._guarded(job_id, stage_name, lambda: self._advance(record, stages, index, resumed=True))
        attempt = self.jobs.count_attempt(job_id, stage_name)
        if attempt > self.max_attempts:
            reason = f"the {stage_name} stage stopped its worker {attempt - 1} times (out of memory or a crash?)"
            self._fail(job_id, JobError(kind="resources", reason=reason, stage=stage_name))
            return "failed"
        return self._guarded(job_id, stage_name, lambda: self._run_stage(record, stages, index, attempt))

    def fail_unhandled(self, stage_name: str, job_id: str, error: BaseException, time_limit_s: float) -> None:
        """Fail the job after its task died outside ``run``: the hard time limit killed the stage's
        process, or the runner itself could not record an outcome (Redis unreachable for too long)."""
        if isinstance(error, TimeLimitExceeded):
            reason = f"the {stage_name} stage took longer than {time_limit_s:g} s and was stopped"
            job_error = JobError(kind="resources", reason=reason, stage=stage_name)
        else:
            reason = f"internal error in the {stage_name} stage ({type(error).__name__}: {str(error)[:200]})"
            job_error = JobError(kind="internal", reason=reason, stage=stage_name)
        try:
            self._fail(job_id, job_error)
        except Exception:
            log.exception("job %s: could not record the failure of the %s stage", job_id, stage_name)

    def _guarded(self, job_id: str, stage_name: str, body: Callable[[], str]) -> str:
        """``body()``, with every failure turned into a canceled or failed job (never a dead worker)."""
        try:
            return body()
        except JobCanceled:
            self._cancel(job_id, stage_name)
            return "canceled"
        except PentasliceError as error:
            self._fail(job_id, JobError(kind=error.kind, reason=error.reason, stage=stage_name))
        except MemoryError:
            self._fail(job_id, JobError(kind="resources", reason=f"ran out of memory in the {stage_name} stage"))
        except SoftTimeLimitExceeded:
            reason = f"the {stage_name} stage took longer than {self.soft_time_limit_s:g} s"
            self._fail(job_id, JobError(kind="resources", reason=reason, stage=stage_name))
        except Exception as error:
            log.exception("job %s: the %s stage failed", job_id, stage_name)
            reason = f"internal error in the {stage_name} stage ({type(error).__name__}: {str(error)[:200]})"
            self._fail(job_id, JobError(kind="internal", reason=reason, stage=stage_name))
        return "failed"

    def _outputs_stored(self, record: JobRecord, stage: pipeline.Stage) -> bool:
        keys = [record.artifacts.get(name) for name in stage.outputs]
        return all(key is not None and self.artifacts.exists(key) for key in keys)

    def _run_stage(self, record: JobRecord, stages: tuple[pipeline.Stage, ...], index: int, attempt: int) -> str:
        stage = stages[index]
        started = self._start(record, stage.name, index, len(stages), attempt)
        if started is None:  # canceled (or failed) while this task waited in the queue
            return "canceled"
        inputs = self._inputs(started, stage)
        job = pipeline.Job(apply_overrides(Settings(), started.settings), load_profile(started.printer))
        progress = _Progress(self, started.id, stage.name, index, len(stages))
        clock = time.perf_counter()
        outputs = pipeline.run_stage(stage, job, inputs, started.source_name, progress)
        seconds = round(time.perf_counter() - clock, 4)
        progress.check_cancel(force=True)  # a stage with few progress calls: do not store a canceled job's work
        stored = self._store(started, stage.name, outputs, seconds, (index + 1) / len(stages))
        log.info("job %s: %s stage done in %.2f s (attempt %d)", record.id, stage.name, seconds, attempt)
        self._advance(stored, stages, index)
        return "done"

    def _start(self, record: JobRecord, stage_name: str, index: int, count: int, attempt: int) -> JobRecord | None:
        started = self.jobs.transition(
            record.id,
            ACTIVE,
            JobStatus.RUNNING,
            stage=stage_name,
            progress=index / count,
            started_at=record.started_at or utcnow(),
            attempts={**record.attempts, stage_name: attempt},
        )
        if started is None:
            return None
        if record.status is JobStatus.QUEUED:
            self._event(record.id, "status", JobStatus.RUNNING, stage_name, started.progress)
        self._event(record.id, "stage", JobStatus.RUNNING, stage_name, started.progress, "started")
        return started

    def _inputs(self, record: JobRecord, stage: pipeline.Stage) -> dict[str, bytes]:
        inputs: dict[str, bytes] = {}
        for name in stage.inputs:
            key = record.source_key if name == "sources" else record.artifacts.get(name)
            if key is None or not self.artifacts.exists(key):
                raise RuntimeError(f"the {name} artifact needed by the {stage.name} stage is missing")
            inputs[name] = self.artifacts.get_bytes(key)
        return inputs

    def _store(
        self, record: JobRecord, stage_name: str, outputs: dict[str, bytes], seconds: float, progress: float
    ) -> JobRecord:
        keys = {name: self.artifacts.put_bytes(data) for name, data in outputs.items()}
        stored = self.jobs.update(
            record.id,
            artifacts={**record.artifacts, **keys},
            stage_seconds={**record.stage_seconds, stage_name: seconds},
            progress=progress,
        )
        self.jobs.record_stage_duration(stage_name, seconds)
        self._event(record.id, "stage", JobStatus.RUNNING, stage_name, progress, f"finished in {seconds:.2f} s")
        return stored

    def _advance(self, record: JobRecord, stages: tuple[pipeline.Stage, ...], index: int, resumed: bool = False) -> str:
        names = [stage.name for stage in stages]
        if index + 1 == len(stages):
            self._finish(record.id)
        elif not resumed or (names.index(record.stage) if record.stage in names else -1) <= index:
            # a redelivered task re-sends the next stage only if the chain had not moved past it already
            self.enqueue(names[index + 1], record.id, record.run)
        return "skipped" if resumed else "done"

    def _finish(self, job_id: str) -> None:
        record = self.jobs.get(job_id)
        if record is None or record.status.finished:
            return
        report_key = record.artifacts.get("report")
        if record.report is not None and report_key is not None and self.artifacts.exists(report_key):
            report = record.report
        else:
            names = pipeline.report_inputs(record.mode)
            stored = {name: self.artifacts.get_bytes(record.artifacts[name]) for name in names}
            report = pipeline.report_from_artifacts(record.mode, stored, record.stage_seconds)
            report_key = self.artifacts.put_bytes(json.dumps(report, indent=2).encode())
        final = self.jobs.transition(
            job_id,
            ACTIVE,
            JobStatus.SUCCEEDED,
            report=report,
            artifacts={**record.artifacts, "report": report_key},
            progress=1.0,
            stage=None,
            finished_at=utcnow(),
        )
        if final is None:
            return
        for warning in report.get("warnings", []):
            self._event(job_id, "warning", JobStatus.RUNNING, None, 1.0, str(warning))
        self._event(job_id, "status", JobStatus.SUCCEEDED, None, 1.0)
        log.info("job %s: succeeded", job_id)

    def _cancel(self, job_id: str, stage_name: str) -> None:
        canceled = self.jobs.transition(job_id, ACTIVE, JobStatus.CANCELED, stage=stage_name, finished_at=utcnow())
        if canceled is not None:
            self._event(job_id, "status", JobStatus.CANCELED, stage_name, canceled.progress)
            log.info("job %s: canceled in the %s stage", job_id, stage_name)

    def _fail(self, job_id: str, error: JobError) -> None:
        failed = self.jobs.transition(job_id, ACTIVE, JobStatus.FAILED, error=error, finished_at=utcnow())
        if failed is not None:
            self._event(job_id, "status", JobStatus.FAILED, error.stage, failed.progress, error.reason)
            log.info("job %s: failed (%s): %s", job_id, error.kind, error.reason)

    def _event(
        self,
        job_id: str,
        kind: EventType,
        status: JobStatus,
        stage: str | None,
        progress: float,
        message: str | None = None,
    ) -> str:
        event = JobEvent(type=kind, status=status, stage=stage, progress=progress, message=message)
        return self.jobs.append_event(job_id, event)


@dataclass
class _Progress:
    """The stage's progress callback: throttled progress events, and the cancel check between layers."""

    runner: StageRunner
    job_id: str
    stage: str
    index: int
    count: int
    cancel_check_s: float = 0.05
    _last_event: float = 0.0
    _last_check: float = 0.0

    def __call__(self, fraction: float) -> None:
        now = time.monotonic()
        self.check_cancel(now=now)
        if now - self._last_event < self.runner.progress_interval_s:
            return
        self._last_event = now
        overall = (self.index + min(1.0, max(0.0, fraction))) / self.count
        try:
            self.runner.jobs.update(self.job_id, progress=overall)
        except KeyError:  # deleted while running: stop like a cancel, and leave no orphan event stream
            raise JobCanceled(self.job_id) from None
        self.runner._event(self.job_id, "progress", JobStatus.RUNNING, self.stage, overall)

    def check_cancel(self, force: bool = False, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if force or now - self._last_check >= self.cancel_check_s:
            self._last_check = now
            if self.runner.jobs.cancel_requested(self.job_id):
                raise JobCanceled(self.job_id)
