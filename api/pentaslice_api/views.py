"""Request and response bodies of the API (the OpenAPI schemas), built from the stored records."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from pentaslice_contracts.farm import (
    AgentCommand,
    Checkpoint,
    FirmwareInfo,
    PrintConstraints,
    PrinterCapabilities,
    PrinterState,
    PrintProgress,
    PrintRecord,
    PrintState,
    ProgressReport,
    Reason,
)
from pentaslice_contracts.jobs import PUBLIC_ARTIFACTS, JobError, JobMode, JobRecord, JobStatus


class JobLinks(BaseModel):
    self: str
    events: str
    cancel: str
    retry: str


class JobView(BaseModel):
    """A job as clients see it: ``artifacts`` maps each downloadable artifact name to its URL path."""

    model_config = ConfigDict(frozen=True)

    id: str
    owner: str
    status: JobStatus
    mode: JobMode
    printer: str
    settings: dict[str, Any]
    source_name: str
    source_bytes: int
    stage: str | None
    progress: float = Field(ge=0.0, le=1.0)
    error: JobError | None
    artifacts: dict[str, str] = Field(description="Artifact name -> download path, for those produced so far.")
    report: dict[str, Any] | None
    cancel_requested: bool
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    links: JobLinks


class JobList(BaseModel):
    items: list[JobView]
    next_cursor: str | None = Field(description="Pass as ?cursor= for the next page; null on the last page.")


def job_view(record: JobRecord) -> JobView:
    base = f"/v1/jobs/{record.id}"
    stored = record.artifacts
    artifacts = {name: f"{base}/artifacts/{name}" for name, output in PUBLIC_ARTIFACTS.items() if output in stored}
    # model_construct: the record was validated when it was read; this runs on every status poll.
    links = JobLinks.model_construct(self=base, events=f"{base}/events", cancel=f"{base}/cancel", retry=f"{base}/retry")
    return JobView.model_construct(
        id=record.id,
        owner=record.owner,
        status=record.status,
        mode=record.mode,
        printer=record.printer,
        settings=record.settings,
        source_name=record.source_name,
        source_bytes=record.source_bytes,
        stage=record.stage,
        progress=record.progress,
        error=record.error,
        artifacts=artifacts,
        report=record.report,
        cancel_requested=record.cancel_requested,
        created_at=record.created_at,
        updated_at=record.updated_at,
        started_at=record.started_at,
        finished_at=record.finished_at,
        links=links,
    )


class TokenRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    name: str = Field(min_length=1, max_length=100, description="Who or what the token is for.")
    admin: bool = Field(False, description="Whether the token may manage tokens and see every job.")


class TokenView(BaseModel):
    id: str
    name: str
    admin: bool
    created_at: datetime


class TokenCreated(TokenView):
    token: str = Field(description="The secret; shown only in this response (only its hash is stored).")


class ProfileView(BaseModel):
    name: str
    description: str
    bed_x_mm: float
    bed_y_mm: float
    height_mm: float
    dialect: str
    kinematics: str
    nozzle_diameter_mm: float
    filament_diameter_mm: float


class Health(BaseModel):
    status: str


class Readiness(BaseModel):
    status: str
    redis: bool
    workers: int


class PrinterView(BaseModel):
    """A printer as clients see it: ``state`` is ``offline`` when its agent went quiet."""

    model_config = ConfigDict(frozen=True)

    id: str
    name: str
    tags: list[str]
    state: PrinterState
    online: bool
    capabilities: PrinterCapabilities | None
    firmware: FirmwareInfo | None
    current_print: str | None
    progress: PrintProgress | None = Field(description="The current print's last reported progress.")
    last_seen_at: datetime | None
    agent_version: str | None
    created_at: datetime
    updated_at: datetime


class PrintView(BaseModel):
    """A print in the farm queue (the lease id stays between the API and the agent)."""

    model_config = ConfigDict(frozen=True)

    id: str
    owner: str
    job_id: str
    name: str
    requested_printer: str | None
    printer_id: str | None
    constraints: PrintConstraints
    priority: int
    state: PrintState
    progress: PrintProgress | None
    checkpoint: Checkpoint | None
    reason: Reason | None
    gcode_sha256: str
    gcode_bytes: int
    lease_expires_at: datetime | None
    pending_commands: list[AgentCommand]
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


def print_view(record: PrintRecord) -> PrintView:
    return PrintView.model_validate(record.model_dump(exclude={"lease_id", "gcode_key", "last_seq"}))


class StoredReport(BaseModel):
    id: str = Field(description="Stream id: pass as ?after= for the next page.")
    report: ProgressReport
