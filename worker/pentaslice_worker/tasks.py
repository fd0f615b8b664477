"""One Celery task per pipeline stage, named ``pentaslice.stage.<stage>``, each taking the job id."""

from __future__ import annotations

import os
from typing import Any

from celery import Task

from pentaslice import pipeline
from pentaslice_contracts.jobs import QUEUE, TASK_PREFIX, task_name
from pentaslice_store import JobStore, connect, open_store
from pentaslice_worker.app import app, config
from pentaslice_worker.runner import StageRunner

_runners: dict[int, StageRunner] = {}
"""One runner (Redis connections, artifact store) per process: pool children must not share sockets."""


def enqueue(stage: str, job_id: str, run: int) -> None:
    app.send_task(task_name(stage), args=[job_id, run], queue=QUEUE)


def runner() -> StageRunner:
    pid = os.getpid()
    if pid not in _runners:
        _runners.clear()
        _runners[pid] = StageRunner(
            JobStore(connect(config.redis_url)),
            open_store(config.artifacts_url),
            enqueue,
            max_attempts=config.max_attempts,
            soft_time_limit_s=config.soft_time_limit_s,
            progress_interval_s=config.progress_interval_s,
        )
    return _runners[pid]


class StageTask(Task):  # type: ignore[misc]  # celery is untyped
    """Base of the stage tasks: a task that died outside the runner still fails its job with a reason."""

    def on_failure(self, exc: BaseException, task_id: str, args: Any, kwargs: Any, einfo: Any) -> None:
        # runs in the worker's main process for a hard time limit, in the pool process otherwise
        job_id = args[0] if args else kwargs.get("job_id")
        stage = self.name.removeprefix(TASK_PREFIX)
        if isinstance(job_id, str):
            runner().fail_unhandled(stage, job_id, exc, config.time_limit_s)


def _stage_task(stage: str) -> Task:
    def run_stage(job_id: str, run: int | None = None) -> str:
        return runner().run(stage, job_id, run)

    run_stage.__name__ = run_stage.__qualname__ = f"run_{stage}"
    task: Task = app.task(name=task_name(stage), base=StageTask, ignore_result=True)(run_stage)
    return task


STAGE_TASKS: dict[str, Task] = {
    stage.name: _stage_task(stage.name) for stages in pipeline.MODES.values() for stage in stages
}
