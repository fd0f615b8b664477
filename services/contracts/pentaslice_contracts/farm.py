"""The printer farm's vocabulary: printers, prints, leases and the messages between API and agent.

The API keeps the queue; a printer agent (one per printer host) long-polls for its next assignment,
leases it, streams the G-code and reports progress. Both sides import these models, so the wire
format is written once. Paths of the agent's calls are here too (``AgentPaths``).

Lease: an assignment carries a lease id and an expiry. Every accepted report renews it. When it
runs out the print becomes ``interrupted`` (reason kind ``lease_expired``): a person decides what
happens next. If the same lease comes back before anyone has decided (the agent was only cut off
from the API), its reports revive the print, because the printer kept printing all along.
"""

from __future__ import annotations

import re
from datetime import datetime
from enum import StrEnum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from pentaslice_contracts.jobs import utcnow

Kinematics = Literal["xyz", "xyzac-trt"]
"""The machine's axes, in the printer profiles' words: ``xyz`` or a tilting and turning table."""

AGENT_KEY_PREFIX = "pa_"
"""Agent keys start with this, user tokens with ``ps_``: a wrong paste is told apart at once."""

TAG_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,63}$"


def _tags(values: list[str]) -> list[str]:
    return sorted(set(values))


class Temperature(BaseModel):
    model_config = ConfigDict(frozen=True)

    actual: float
    target: float = 0.0


class PrinterCapabilities(BaseModel):
    """What a printer can print: the scheduler matches print constraints against this."""

    model_config = ConfigDict(frozen=True)

    kinematics: Kinematics = "xyz"
    build_volume_mm: tuple[float, float, float] = Field((200.0, 200.0, 200.0), description="X, Y, Z extents.")
    nozzle_diameter_mm: float = Field(0.4, gt=0.0, le=3.0)
    material: str | None = Field(None, max_length=32, description="Filament loaded now, e.g. PLA.")
    tags: list[str] = Field(default_factory=list, max_length=32)
    profile: str | None = Field(None, max_length=64, description="The Pentaslice printer profile it matches.")

    @field_validator("tags")
    @classmethod
    def _sorted_tags(cls, values: list[str]) -> list[str]:
        return _tags(values)


class FirmwareInfo(BaseModel):
    """What ``M115`` said: the firmware line's fields and the ``Cap:`` lines."""

    model_config = ConfigDict(frozen=True)

    name: str = Field("", max_length=200, description="FIRMWARE_NAME, e.g. 'Marlin 2.1.2.1'.")
    axis_count: int | None = Field(None, ge=3, le=9, description="AXIS_COUNT (5 for an XYZAC machine).")
    fields: dict[str, str] = Field(default_factory=dict, description="Every KEY:value of the M115 line.")
    capabilities: dict[str, bool] = Field(default_factory=dict, description="Cap:NAME:0|1 lines.")


class PrinterState(StrEnum):
    IDLE = "idle"
    PRINTING = "printing"
    PAUSED = "paused"
    INTERRUPTED = "interrupted"
    OFFLINE = "offline"
    NEEDS_BED_CLEAR = "needs_bed_clear"


class PrintState(StrEnum):
    QUEUED = "queued"
    ASSIGNED = "assigned"  # matched and leased; the agent has not reported yet
    PRINTING = "printing"
    PAUSED = "paused"
    DONE = "done"
    INTERRUPTED = "interrupted"
    CANCELED = "canceled"
    FAILED = "failed"

    @property
    def finished(self) -> bool:
        return self in (PrintState.DONE, PrintState.CANCELED, PrintState.FAILED)

    @property
    def active(self) -> bool:
        """Holding a printer: the printer cannot take another print."""
        return self in (PrintState.ASSIGNED, PrintState.PRINTING, PrintState.PAUSED)


class AgentCommand(StrEnum):
    PAUSE = "pause"  # finish the move, park, keep temperatures
    RESUME = "resume"
    CANCEL = "cancel"  # stop streaming, heaters off, lift
    EMERGENCY_STOP = "emergency_stop"  # M112 out of band


class PrintProgress(BaseModel):
    model_config = ConfigDict(frozen=True)

    line: int = Field(0, ge=0, description="Last G-code line the printer acknowledged (1-based, 0 = none).")
    lines_total: int = Field(0, ge=0)
    percent: float = Field(0.0, ge=0.0, le=100.0)
    layer: int = Field(0, ge=0)
    layers_total: int = Field(0, ge=0)
    temperatures: dict[str, Temperature] = Field(default_factory=dict, description="T0, B, ... as reported.")
    eta_s: float | None = Field(None, ge=0.0)


class Checkpoint(BaseModel):
    """Where a stopped print stood: enough for a person to decide how to go on."""

    model_config = ConfigDict(frozen=True)

    line: int = Field(0, ge=0, description="Last acknowledged line.")
    layer: int = Field(0, ge=0)
    z_mm: float | None = None
    at: datetime = Field(default_factory=utcnow)


class Reason(BaseModel):
    """Why a print stopped: ``kind`` is a stable word (lease_expired, disconnected, firmware_error, ...)."""

    model_config = ConfigDict(frozen=True)

    kind: str = Field(max_length=40)
    detail: str = Field(max_length=2000)


# --- printers --------------------------------------------------------------------------------------


class PrinterCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=64)
    tags: list[str] = Field(default_factory=list, max_length=32)
    capabilities: PrinterCapabilities | None = Field(
        None, description="Declared now or reported by the agent when it registers (the agent's report wins)."
    )

    @field_validator("tags")
    @classmethod
    def _check_tags(cls, values: list[str]) -> list[str]:
        bad = [t for t in values if not re.match(TAG_PATTERN, t)]
        if bad:
            raise ValueError(f"tags must be letters, digits and _.:- (up to 64): {bad[:3]}")
        return _tags(values)


class PrinterRecord(BaseModel):
    """A printer as stored; ``state`` is the stored one (the API shows ``offline`` when it went quiet)."""

    model_config = ConfigDict(frozen=True)

    id: str
    name: str
    tags: list[str] = Field(default_factory=list)
    capabilities: PrinterCapabilities | None = None
    firmware: FirmwareInfo | None = None
    state: PrinterState = PrinterState.IDLE
    online: bool = False
    current_print: str | None = None
    progress: PrintProgress | None = None
    last_seen_at: datetime | None = None
    agent_version: str | None = None
    created_at: datetime = Field(default_factory=utcnow)
    updated_at: datetime = Field(default_factory=utcnow)


class PrinterCreated(BaseModel):
    printer: PrinterRecord
    agent_key: str = Field(description="Shown once: the agent's credential for this printer only.")


# --- prints ----------------------------------------------------------------------------------------


class PrintConstraints(BaseModel):
    """What the printer must have; filled from the job (kinematics, volume, nozzle) and the request."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kinematics: Kinematics | None = None
    min_build_volume_mm: tuple[float, float, float] | None = None
    material: str | None = Field(None, max_length=32)
    nozzle_diameter_mm: float | None = Field(None, gt=0.0, le=3.0)
    tags: list[str] = Field(default_factory=list, max_length=32)

    @field_validator("tags")
    @classmethod
    def _sorted_tags(cls, values: list[str]) -> list[str]:
        return _tags(values)


class PrintCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    job_id: str = Field(min_length=1, max_length=64)
    printer_id: str | None = Field(None, description="Only this printer may take it.")
    priority: int = Field(0, ge=-100, le=100, description="Higher prints first; oldest first within a priority.")
    material: str | None = Field(None, max_length=32)
    tags: list[str] = Field(default_factory=list, max_length=32)


class PrintRecord(BaseModel):
    model_config = ConfigDict(frozen=True)

    id: str
    owner: str
    job_id: str
    name: str = Field(description="The job's source file name.")
    requested_printer: str | None = None
    printer_id: str | None = Field(None, description="The printer holding (or that last held) it.")
    constraints: PrintConstraints = PrintConstraints()
    priority: int = 0
    state: PrintState = PrintState.QUEUED
    progress: PrintProgress | None = None
    checkpoint: Checkpoint | None = None
    reason: Reason | None = None
    gcode_key: str = Field(description="Artifact key of the G-code.")
    gcode_sha256: str
    gcode_bytes: int
    lease_id: str | None = None
    lease_expires_at: datetime | None = None
    last_seq: int = Field(0, description="Sequence number of the last progress report taken.")
    pending_commands: list[AgentCommand] = Field(default_factory=list)
    created_at: datetime = Field(default_factory=utcnow)
    updated_at: datetime = Field(default_factory=utcnow)
    started_at: datetime | None = None
    finished_at: datetime | None = None


# --- agent <-> API ---------------------------------------------------------------------------------


class AgentHello(BaseModel):
    """An agent's registration: sent at start and after every reconnect to the printer."""

    model_config = ConfigDict(extra="forbid")

    capabilities: PrinterCapabilities
    firmware: FirmwareInfo = FirmwareInfo()
    agent_version: str = Field("", max_length=40)
    printing: str | None = Field(None, description="The print id the agent is still streaming, if any.")


class Assignment(BaseModel):
    """The answer of a long poll that found work: the print is leased to this agent."""

    model_config = ConfigDict(frozen=True)

    print_id: str
    job_id: str
    name: str
    lease_id: str
    lease_expires_at: datetime
    lease_s: float = Field(description="Report at least this often (a third of it is a good rhythm).")
    gcode_sha256: str
    gcode_bytes: int
    gcode_path: str = Field(description="GET it (with Range to resume) under the API base URL.")


class ProgressReport(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    seq: int = Field(ge=1, description="Per print, increasing: the API drops a report it already has.")
    at: datetime = Field(default_factory=utcnow)
    state: Literal["printing", "paused"] = "printing"
    progress: PrintProgress


class ReportBatch(BaseModel):
    """Reports in order, possibly many when the agent buffered them while the API was away."""

    model_config = ConfigDict(extra="forbid")

    lease_id: str
    reports: list[ProgressReport] = Field(max_length=10_000)


class ReportReply(BaseModel):
    state: PrintState
    lease_expires_at: datetime | None
    accepted: int = Field(description="Reports stored now (duplicates are not counted).")
    last_seq: int
    commands: list[AgentCommand] = Field(default_factory=list, description="Do these, in order.")


class PrintOutcome(BaseModel):
    """How the print ended on the printer; ``seq`` orders it after the last report."""

    model_config = ConfigDict(extra="forbid")

    lease_id: str
    seq: int = Field(ge=1)
    state: Literal["done", "failed", "canceled", "interrupted"]
    reason: Reason | None = None
    checkpoint: Checkpoint | None = None
    progress: PrintProgress | None = None


class AgentPaths:
    """The agent's calls, relative to the API base URL (bearer = the agent key)."""

    @staticmethod
    def hello(printer_id: str) -> str:  # PUT AgentHello -> PrinterRecord
        return f"/v1/printers/{printer_id}/agent"

    @staticmethod
    def assignment(printer_id: str) -> str:  # GET ?wait=S -> 200 Assignment | 204
        return f"/v1/printers/{printer_id}/agent/assignment"

    @staticmethod
    def gcode(printer_id: str, print_id: str) -> str:  # GET (Range) -> bytes
        return f"/v1/printers/{printer_id}/agent/prints/{print_id}/gcode"

    @staticmethod
    def reports(printer_id: str, print_id: str) -> str:  # POST ReportBatch -> ReportReply
        return f"/v1/printers/{printer_id}/agent/prints/{print_id}/reports"

    @staticmethod
    def outcome(printer_id: str, print_id: str) -> str:  # POST PrintOutcome -> ReportReply
        return f"/v1/printers/{printer_id}/agent/prints/{print_id}/outcome"
