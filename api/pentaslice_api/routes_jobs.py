"""/v1/jobs: upload, list, status, cancel, retry, delete."""

from __future__ import annotations

import logging
import uuid
from typing import Annotated, Any

import anyio.to_thread
from fastapi import APIRouter, Query, Request, Response

from pentaslice_api.auth import BEARER_SECURITY, Caller, authenticate
from pentaslice_api.openapi import AUTH, problems
from pentaslice_api.problems import FieldProblem, ProblemError
from pentaslice_api.state import Services, services
from pentaslice_api.upload import FIELD_LIMITS, check_content_length, receive_upload
from pentaslice_api.validation import (
    MODES,
    check_complete,
    check_kind,
    check_mode,
    check_mode_printer,
    check_printer,
    parse_settings,
    sniff,
)
from pentaslice_api.views import JobList, JobView, job_view
from pentaslice_contracts import InputError
from pentaslice_contracts.jobs import STAGES_BY_MODE, JobError, JobEvent, JobMode, JobRecord, JobStatus, utcnow
from pentaslice_store.artifacts import ArtifactTooLarge
from pentaslice_store.tokens import TokenInfo

log = logging.getLogger("pentaslice_api")
router = APIRouter(prefix="/v1", tags=["jobs"])

DEFAULT_PRINTER: str = JobRecord.model_fields["printer"].default
DEFAULT_MODE: str = JobRecord.model_fields["mode"].default
REFERENCE_PAGE = 500

UPLOAD_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["file"],
                    "additionalProperties": False,
                    "properties": {
                        "file": {"type": "string", "format": "binary", "description": "STL, OBJ, PLY or 3MF."},
                        "settings": {
                            "type": "string",
                            "maxLength": FIELD_LIMITS["settings"],
                            "description": 'JSON object of overrides, nested ({"slice": {"layer_height_mm": 0.1}})'
                            ' or flat ({"slice.layer_height_mm": 0.1}); GET /v1/settings/schema lists them.',
                        },
                        "printer": {"type": "string", "default": DEFAULT_PRINTER, "description": "GET /v1/profiles."},
                        "mode": {
                            "type": "string",
                            "enum": list(MODES),
                            "default": DEFAULT_MODE,
                            "description": "orient: only choose and place the orientation (model.stl and a report"
                            " of the direction chosen and its scores, no G-code), to preview it before slicing.",
                        },
                    },
                }
            }
        },
    }
}


def json_response(body: str, status: int = 200, headers: dict[str, str] | None = None) -> Response:
    return Response(body, status_code=status, media_type="application/json", headers=headers)


def job_response(record: JobRecord, status: int = 200) -> Response:
    return json_response(job_view(record).model_dump_json(), status)


def not_found(job_id: str) -> ProblemError:
    return ProblemError(404, f"there is no job {job_id!r} of yours", kind="job-not-found")


async def owned_job(svc: Services, job_id: str, caller: TokenInfo) -> JobRecord:
    """The job when the caller owns it (or is an admin); 404 otherwise, so ids of others leak nothing."""
    record = await svc.ajobs.get(job_id)
    if record is None or not (caller.admin or record.owner == caller.id):
        raise not_found(job_id)
    return record


class _FormChecks:
    """Validates each form field the moment the parser finishes it (fields may come in any order)."""

    def __init__(self, svc: Services) -> None:
        self.profiles = svc.profiles
        self.mode: str | None = None
        self.printer = DEFAULT_PRINTER
        self.settings: dict[str, Any] = {}
        self.format: str | None = None
        self.head = b""

    def on_field(self, name: str, value: str) -> None:
        if name == "mode" and value.strip():
            self.mode = check_mode(value)
        elif name == "printer" and value.strip():
            self.printer = check_printer(value, self.profiles)
        elif name == "settings":
            self.settings = parse_settings(value)

    def on_head(self, filename: str, head: bytes) -> None:
        if not head:
            message = f"{filename} is empty"
            raise ProblemError(422, message, kind="empty-file", errors=[FieldProblem(field="file", message=message)])
        self.format = sniff(filename, head)
        self.head = head
        if self.mode is not None:
            check_kind(filename, self.format, self.mode)

    def finish(self, filename: str, size: int) -> str:
        """The job's mode, once every field and the whole file are in (the mode may follow the file)."""
        mode = self.mode or DEFAULT_MODE
        check_mode_printer(mode, self.printer, self.profiles)
        if self.format is not None:
            check_kind(filename, self.format, mode)
            check_complete(filename, self.format, self.head, size)
        return mode


async def _receive(request: Request, svc: Services, checks: _FormChecks) -> tuple[str, int, str, str]:
    """Stream the upload into the artifact store: (key, size, file name, mode); nothing is kept on refusal."""
    limit = svc.config.max_upload_bytes
    check_content_length(request, limit)
    writer = svc.artifacts.writer(max_bytes=limit)
    try:
        upload = await receive_upload(request, writer, limit, checks.on_field, checks.on_head)
        mode = checks.finish(upload.filename, upload.size)
        key, size = await anyio.to_thread.run_sync(writer.commit)
    except ArtifactTooLarge as exc:
        writer.abort()
        raise ProblemError(413, exc.reason, kind="upload-too-large", title="Upload too large") from None
    except BaseException:
        writer.abort()
        raise
    return key, size, upload.filename, mode


@router.post(
    "/jobs",
    status_code=201,
    response_model=JobView,
    responses=problems(400, *AUTH, 413, 415, 422),
    openapi_extra=UPLOAD_BODY,
    summary="Upload a model and start slicing it",
)
async def create_job(request: Request, caller: Caller) -> Response:
    svc = services(request)
    checks = _FormChecks(svc)
    key, size, filename, mode = await _receive(request, svc, checks)
    record = JobRecord(
        id=uuid.uuid4().hex,
        owner=caller.id,
        mode=mode,
        printer=checks.printer,
        settings=checks.settings,
        source_name=filename,
        source_key=key,
        source_bytes=size,
    )
    await svc.ajobs.create(record)
    await svc.ajobs.append_event(record.id, JobEvent(type="status", status=JobStatus.QUEUED))
    await _enqueue(svc, record, STAGES_BY_MODE[mode][0])
    response = job_response(record, 201)
    response.headers["Location"] = f"/v1/jobs/{record.id}"
    return response


async def _enqueue(svc: Services, record: JobRecord, stage: str) -> None:
    try:
        await anyio.to_thread.run_sync(svc.enqueue, record.id, stage, record.run)
    except Exception as exc:
        log.exception("could not queue job %s", record.id)
        reason = "the job could not be queued (broker unreachable); retry it"
        error = JobError(kind="internal", reason=reason)
        failed = await svc.ajobs.transition(
            record.id, [JobStatus.QUEUED], JobStatus.FAILED, error=error, finished_at=utcnow()
        )
        if failed is not None:
            await svc.ajobs.append_event(record.id, JobEvent(type="status", status=JobStatus.FAILED, message=reason))
        raise ProblemError(503, reason, kind="queue-unavailable", headers={"Retry-After": "2"}) from exc


@router.get("/jobs", response_model=JobList, responses=problems(*AUTH, 422), summary="List your jobs, newest first")
async def list_jobs(
    request: Request,
    caller: Caller,
    status: Annotated[JobStatus | None, Query(description="Only jobs in this status.")] = None,
    mode: Annotated[
        list[JobMode] | None,
        Query(
            description="Only jobs of these modes (repeat the parameter for several): mode=planar&mode=five-axis"
            " lists the jobs that make G-code, without the orientation previews."
        ),
    ] = None,
    cursor: Annotated[str | None, Query(max_length=512, description="next_cursor of the previous page.")] = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
) -> Response:
    svc = services(request)
    owner = None if caller.admin else caller.id
    try:
        records, next_cursor = await svc.ajobs.list(owner, status, cursor, limit, modes=mode)
    except InputError as exc:
        problem = FieldProblem(field="query.cursor", message=exc.reason)
        raise ProblemError(422, exc.reason, kind="invalid-request", errors=[problem]) from None
    page = JobList.model_construct(items=[job_view(r) for r in records], next_cursor=next_cursor)
    return json_response(page.model_dump_json())


@router.get(
    "/jobs/{job_id}",
    response_model=JobView,
    responses=problems(*AUTH, 404),
    openapi_extra=BEARER_SECURITY,
    summary="A job's status",
)
async def get_job(job_id: str, request: Request) -> Response:
    # The status-polling path: one Redis round trip, no Celery, the token from the in-process cache,
    # and no dependency injection (it cost half the time of this handler).
    caller = await authenticate(request)
    return job_response(await owned_job(services(request), job_id, caller))


@router.post(
    "/jobs/{job_id}/cancel",
    response_model=JobView,
    responses=problems(*AUTH, 404, 409, extra={202: {"description": "Cancel requested.", "model": JobView}}),
    summary="Cancel a job (a queued job at once, a running one at its next layer)",
)
async def cancel_job(job_id: str, request: Request, caller: Caller) -> Response:
    svc = services(request)
    record = await owned_job(svc, job_id, caller)
    if record.status.finished:
        raise _conflict(f"the job is already {record.status.value}")
    after = await svc.ajobs.request_cancel(job_id)
    if after is None:
        raise not_found(job_id)
    if after.status.finished and after.status is not JobStatus.CANCELED:
        raise _conflict(f"the job {after.status.value} before the cancel arrived")
    return job_response(after, 200 if after.status is JobStatus.CANCELED else 202)


@router.post(
    "/jobs/{job_id}/retry",
    status_code=202,
    response_model=JobView,
    responses=problems(*AUTH, 404, 409),
    summary="Run a failed or canceled job again from the first stage whose outputs are missing",
)
async def retry_job(job_id: str, request: Request, caller: Caller) -> Response:
    svc = services(request)
    record = await owned_job(svc, job_id, caller)
    if record.status not in (JobStatus.FAILED, JobStatus.CANCELED):
        raise _conflict(f"only a failed or canceled job can be retried; this one is {record.status.value}")
    again = await svc.ajobs.reset_for_retry(job_id)
    if again is None:
        raise _conflict("the job changed while retrying it; fetch it and try again")
    await svc.ajobs.append_event(job_id, JobEvent(type="status", status=JobStatus.QUEUED, message="retry"))
    # Stages whose outputs are stored are skipped by the worker, so the chain resumes where it stopped.
    await _enqueue(svc, again, STAGES_BY_MODE[again.mode][0])
    return job_response(again, 202)


@router.delete(
    "/jobs/{job_id}",
    status_code=204,
    response_class=Response,
    responses=problems(*AUTH, 404),
    summary="Delete a job (canceling it if it runs), its events and the artifacts no other job uses",
)
async def delete_job(job_id: str, request: Request, caller: Caller) -> Response:
    svc = services(request)
    record = await owned_job(svc, job_id, caller)
    if not record.status.finished:
        record = await svc.ajobs.request_cancel(job_id) or record
    if not await svc.ajobs.delete(job_id):
        raise not_found(job_id)
    keys = {record.source_key, *record.artifacts.values()}
    unused = keys - await _referenced_keys(svc, keys)
    await anyio.to_thread.run_sync(_delete_artifacts, svc, unused)
    return Response(status_code=204)


async def _referenced_keys(svc: Services, keys: set[str]) -> set[str]:
    """Which of ``keys`` other jobs still use (artifacts are content-addressed: uploads and outputs are shared).

    Reads every job record, a page at a time: O(jobs), paid only on delete.
    """
    used: set[str] = set()
    cursor: str | None = None
    while True:
        records, cursor = await svc.ajobs.list(None, None, cursor, REFERENCE_PAGE)
        for other in records:
            used.update(keys.intersection({other.source_key, *other.artifacts.values()}))
        if cursor is None or used == keys:
            return used


def _delete_artifacts(svc: Services, keys: set[str]) -> None:
    for key in keys:
        svc.artifacts.delete(key)


def _conflict(detail: str) -> ProblemError:
    return ProblemError(409, detail, kind="job-state-conflict")
