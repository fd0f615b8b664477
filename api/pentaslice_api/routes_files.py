"""/v1/jobs/{id}/events (server-sent events) and /v1/jobs/{id}/artifacts/{name} (downloads, ranges)."""

from __future__ import annotations

from typing import Annotated, Any
from urllib.parse import quote

import anyio.to_thread
from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.responses import StreamingResponse

from pentaslice_api.auth import Caller
from pentaslice_api.openapi import AUTH, problems
from pentaslice_api.problems import FieldProblem, ProblemError
from pentaslice_api.ranges import ByteRange, UnsatisfiableRange, parse_range
from pentaslice_api.routes_jobs import owned_job
from pentaslice_api.sse import is_stream_id, job_events
from pentaslice_api.state import Services, services
from pentaslice_contracts.jobs import PUBLIC_ARTIFACTS, JobRecord
from pentaslice_store.artifacts import ArtifactStore

router = APIRouter(prefix="/v1", tags=["jobs"])

MEDIA_TYPES = {
    "gcode": "text/x-gcode",
    "report.json": "application/json",
    "preview.json": "application/json",
    "model.stl": "model/stl",
}
SUFFIXES = {
    "gcode": ".gcode",
    "report.json": ".report.json",
    "preview.json": ".preview.json",
    "model.stl": ".model.stl",
}
DOWNLOAD_CHUNK = 1 << 20
_BYTES: dict[str, Any] = {"schema": {"type": "string", "format": "binary"}}
DOWNLOAD_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": "The artifact.",
        "content": {
            "application/octet-stream": _BYTES,
            "text/x-gcode": _BYTES,
            "application/json": _BYTES,
            "model/stl": _BYTES,
        },
    },
    206: {"description": "The byte range asked for (Content-Range).", "content": {"application/octet-stream": _BYTES}},
    304: {"description": "Not modified (If-None-Match matched the ETag)."},
}


@router.get(
    "/jobs/{job_id}/events",
    response_class=StreamingResponse,
    responses=problems(
        *AUTH, 404, 422, extra={200: {"description": "The job's events.", "content": {"text/event-stream": {}}}}
    ),
    summary="Progress events (server-sent events); replays from Last-Event-ID",
)
async def events(
    job_id: str,
    request: Request,
    caller: Caller,
    after: Annotated[str | None, Query(max_length=42, description="Replay the events after this event id.")] = None,
    last_event_id: Annotated[str | None, Header(alias="Last-Event-ID", max_length=42)] = None,
) -> StreamingResponse:
    svc = services(request)
    await owned_job(svc, job_id, caller)
    start = last_event_id if last_event_id is not None else after
    if start is not None and start.strip() and not is_stream_id(start.strip()):
        field = "header.Last-Event-ID" if last_event_id is not None else "query.after"
        message = "an event id looks like 1718000000000-0 (the id: line of an event)"
        raise ProblemError(422, message, kind="invalid-request", errors=[FieldProblem(field=field, message=message)])
    first = start.strip() if start and start.strip() else None
    stream = job_events(svc.ajobs, job_id, first, svc.config.sse_heartbeat_s)
    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return StreamingResponse(stream, media_type="text/event-stream", headers=headers)


def _download_name(record: JobRecord, name: str) -> str:
    stem = record.source_name.rsplit(".", 1)[0] or "model"
    return stem + SUFFIXES.get(name, f".{name}")


def _disposition(filename: str) -> str:
    ascii_name = filename.encode("ascii", "replace").decode().replace('"', "_").replace("?", "_")
    return f"attachment; filename=\"{ascii_name}\"; filename*=UTF-8''{quote(filename)}"


def _artifact_key(record: JobRecord, name: str) -> str:
    if name not in PUBLIC_ARTIFACTS:
        raise ProblemError(
            404, f"no artifact named {name!r}; artifacts are {', '.join(PUBLIC_ARTIFACTS)}", kind="artifact-not-found"
        )
    key = record.artifacts.get(PUBLIC_ARTIFACTS[name])
    if key is None:
        where = f"status {record.status.value}" + (f", stage {record.stage}" if record.stage else "")
        raise ProblemError(404, f"the job has no {name} yet ({where})", kind="artifact-not-found")
    return key


def _size(store: ArtifactStore, key: str) -> int:
    try:
        return store.size(key)
    except KeyError:
        raise ProblemError(404, "the artifact is no longer stored; retry the job", kind="artifact-not-found") from None


@router.get(
    "/jobs/{job_id}/artifacts/{name}",
    response_class=StreamingResponse,
    responses=problems(*AUTH, 404, 416, extra=DOWNLOAD_RESPONSES),
    summary="Download an artifact: gcode, report.json, layers, toolpaths, model, model.stl, preview.json (ranges)",
)
async def artifact(
    job_id: str,
    name: str,
    request: Request,
    caller: Caller,
    range_header: Annotated[str | None, Header(alias="Range")] = None,
    if_range: Annotated[str | None, Header(alias="If-Range")] = None,
    if_none_match: Annotated[str | None, Header(alias="If-None-Match")] = None,
) -> Response:
    svc = services(request)
    record = await owned_job(svc, job_id, caller)
    key = _artifact_key(record, name)
    media_type = MEDIA_TYPES.get(name, "application/octet-stream")
    return await artifact_response(
        svc, key, _download_name(record, name), media_type, range_header, if_range, if_none_match
    )


async def artifact_response(
    svc: Services,
    key: str,
    filename: str,
    media_type: str,
    range_header: str | None,
    if_range: str | None,
    if_none_match: str | None,
) -> Response:
    """Stream a stored artifact with its ETag, honouring Range, If-Range and If-None-Match."""
    size = await anyio.to_thread.run_sync(_size, svc.artifacts, key)
    etag = f'"{key}"'  # the key is the content's sha256: a perfect entity tag
    headers = {"ETag": etag, "Accept-Ranges": "bytes", "Cache-Control": "private, no-cache"}
    if if_none_match is not None and etag in {tag.strip() for tag in if_none_match.split(",")} | {"*"}:
        return Response(status_code=304, headers=headers)
    headers["Content-Disposition"] = _disposition(filename)
    wanted: ByteRange | None = None
    if if_range is None or if_range.strip() == etag:
        try:
            wanted = parse_range(range_header, size)
        except UnsatisfiableRange as exc:
            unsatisfiable = {"Content-Range": f"bytes */{size}"}
            raise ProblemError(416, str(exc), kind="range-not-satisfiable", headers=unsatisfiable) from None
    start, end = (wanted.start, wanted.end) if wanted else (0, size)
    headers["Content-Length"] = str(end - start)
    if wanted is not None:
        headers["Content-Range"] = wanted.content_range(size)
    try:
        body = svc.artifacts.iter_range(key, start, end, DOWNLOAD_CHUNK)
    except KeyError:
        raise ProblemError(404, "the artifact is no longer stored; retry the job", kind="artifact-not-found") from None
    return StreamingResponse(body, status_code=206 if wanted else 200, media_type=media_type, headers=headers)
