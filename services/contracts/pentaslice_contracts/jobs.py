"""Job records, progress events and task names shared by the API, the worker and the store.

The API enqueues stage tasks by these names (``send_task``), never by importing worker code.
"""

from __future__ import annotations

from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class JobStatus(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELED = "canceled"

    @property
    def finished(self) -> bool:
        return self in (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELED)


JobMode = Literal["planar", "five-axis", "orient"]
"""orient: the orientation preview, ingest and orient only: the placed model (model.stl) and a report of the
chosen build direction and its scores, no G-code (so never a print)."""

# Stage names in pipeline order per mode; the core's pipeline.py is the authority and a test keeps
# these in step with it (the API must know them without importing the core).
PLANAR_STAGES: tuple[str, ...] = ("ingest", "orient", "support", "slice", "path", "gcode")
FIVE_AXIS_STAGES: tuple[str, ...] = ("ingest", "place", "segment", "slice", "path", "gcode", "baseline")
ORIENT_STAGES: tuple[str, ...] = ("ingest", "orient")
STAGES_BY_MODE: dict[str, tuple[str, ...]] = {
    "planar": PLANAR_STAGES,
    "five-axis": FIVE_AXIS_STAGES,
    "orient": ORIENT_STAGES,
}

TASK_PREFIX = "pentaslice.stage."
QUEUE = "pentaslice"


def task_name(stage: str) -> str:
    """The Celery task name of a pipeline stage (``pentaslice.stage.slice``)."""
    return f"{TASK_PREFIX}{stage}"


# Artifacts a client may download: public name -> the stage output key it is stored under.
# preview.json (the G-code's layer index: byte spans, heights, components, table angles) and model.stl
# (the placed model, attribute word = five-axis component + 1) are what the browser's 3D preview loads.
PUBLIC_ARTIFACTS: dict[str, str] = {
    "gcode": "gcode",
    "report.json": "report",
    "layers": "layers",
    "toolpaths": "toolpaths",
    "model": "model",
    "preview.json": "preview",
    "model.stl": "preview_mesh",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


class JobError(BaseModel):
    """Why a job failed: ``kind`` is the error family (input, mesh, settings, resources, internal)."""

    model_config = ConfigDict(frozen=True)

    kind: str
    reason: str
    stage: str | None = None


class JobRecord(BaseModel):
    """One slicing job as stored in Redis and shown by the API."""

    model_config = ConfigDict(frozen=True)

    id: str
    owner: str = Field(description="Id of the token owner who created the job.")
    status: JobStatus = JobStatus.QUEUED
    mode: JobMode = "planar"
    printer: str = "generic-3axis"
    settings: dict[str, Any] = Field(default_factory=dict, description="Flat group.option overrides.")
    source_name: str = Field(description="File name of the upload.")
    source_key: str = Field(description="Artifact key of the uploaded file.")
    source_bytes: int = 0
    stage: str | None = None
    progress: float = Field(0.0, ge=0.0, le=1.0)
    artifacts: dict[str, str] = Field(default_factory=dict, description="Stage output name -> artifact key.")
    stage_seconds: dict[str, float] = Field(default_factory=dict)
    report: dict[str, Any] | None = None
    error: JobError | None = None
    attempts: dict[str, int] = Field(default_factory=dict, description="Deliveries per stage.")
    run: int = Field(1, ge=1, description="Submission number: a retry starts run + 1; tasks of older runs are dropped.")
    cancel_requested: bool = False
    created_at: datetime = Field(default_factory=utcnow)
    updated_at: datetime = Field(default_factory=utcnow)
    started_at: datetime | None = None
    finished_at: datetime | None = None


class JobEvent(BaseModel):
    """One entry of a job's progress stream (``id`` is the Redis stream id, used as SSE id)."""

    model_config = ConfigDict(frozen=True)

    id: str = ""
    type: Literal["status", "stage", "progress", "warning"] = "progress"
    status: JobStatus
    stage: str | None = None
    progress: float = 0.0
    message: str | None = None
    at: datetime = Field(default_factory=utcnow)


class StageMessage(BaseModel):
    """The argument of every stage task: the job id and nothing else (geometry never rides the broker)."""

    model_config = ConfigDict(frozen=True)

    job_id: str
