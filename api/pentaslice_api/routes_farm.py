"""/v1/printers and /v1/prints: the printer farm as people see it (the agent's side is routes_agent)."""

from __future__ import annotations

import uuid
from collections.abc import AsyncIterator
from typing import Annotated

import anyio.to_thread
from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.responses import StreamingResponse

from pentaslice_api.auth import Admin, Caller
from pentaslice_api.farm import is_online
from pentaslice_api.farm_match import effective_capabilities, unmet
from pentaslice_api.openapi import AUTH, problems
from pentaslice_api.problems import FieldProblem, ProblemError
from pentaslice_api.routes_jobs import owned_job
from pentaslice_api.sse import HEARTBEAT, RETRY_MS, is_stream_id
from pentaslice_api.state import Services, services
from pentaslice_api.views import PrinterView, PrintView, StoredReport, print_view
from pentaslice_contracts.farm import (
    AgentCommand,
    PrintConstraints,
    PrintCreate,
    PrinterCreate,
    PrinterCreated,
    PrinterRecord,
    PrinterState,
    PrintRecord,
    PrintState,
)
from pentaslice_contracts.jobs import STAGES_BY_MODE, JobRecord, JobStatus, utcnow
from pentaslice_store.tokens import TokenInfo

router = APIRouter(prefix="/v1", tags=["farm"])


# views -------------------------------------------------------------------------------------------


def printer_view(svc: Services, printer: PrinterRecord, current: PrintRecord | None) -> PrinterView:
    online = is_online(printer, utcnow(), svc.farm.times)
    data = printer.model_dump(exclude={"online", "progress", "state"})
    state = printer.state if online else PrinterState.OFFLINE
    progress = current.progress if current is not None and current.id == printer.current_print else None
    return PrinterView.model_validate({**data, "state": state, "online": online, "progress": progress})


async def _printer_views(svc: Services, printers: list[PrinterRecord]) -> list[PrinterView]:
    currents = await svc.farm.store.get_prints([p.current_print for p in printers if p.current_print])
    by_id = {c.id: c for c in currents}
    return [printer_view(svc, p, by_id.get(p.current_print or "")) for p in printers]


async def _printer(svc: Services, printer_id: str) -> PrinterRecord:
    printer = await svc.farm.store.get_printer(printer_id)
    if printer is None:
        raise ProblemError(404, f"there is no printer {printer_id!r}", kind="printer-not-found")
    return printer


async def _idle_printer(svc: Services, printer_id: str) -> PrinterRecord:
    """The printer when no print holds it; 404 when missing, 409 while a print is assigned, printing or paused."""
    printer = await _printer(svc, printer_id)
    current = await svc.farm.store.get_print(printer.current_print) if printer.current_print else None
    if current is not None and current.state.active:
        raise ProblemError(
            409, f"the printer is {current.state.value} print {current.id}; cancel it first", kind="printer-busy"
        )
    return printer


def _invalid(field: str, message: str) -> ProblemError:
    return ProblemError(422, message, kind="invalid-request", errors=[FieldProblem(field=field, message=message)])


def _json(body: str, status: int = 200) -> Response:
    return Response(body, status_code=status, media_type="application/json")


# printers ----------------------------------------------------------------------------------------


@router.post(
    "/printers",
    status_code=201,
    response_model=PrinterCreated,
    responses=problems(*AUTH, 403, 422),
    summary="Add a printer (admin); the answer holds its one-time agent key",
)
async def create_printer(body: PrinterCreate, request: Request, admin: Admin) -> Response:
    svc = services(request)
    record = PrinterRecord(id=uuid.uuid4().hex[:12], name=body.name, tags=body.tags, capabilities=body.capabilities)
    record, key = await svc.farm.store.create_printer(record)
    created = PrinterCreated.model_validate({"printer": record.model_dump(), "agent_key": key})
    response = _json(created.model_dump_json(), 201)
    response.headers["Location"] = f"/v1/printers/{record.id}"
    return response


@router.get("/printers", response_model=list[PrinterView], responses=problems(*AUTH), summary="List the printers")
async def list_printers(request: Request, caller: Caller) -> list[PrinterView]:
    svc = services(request)
    return await _printer_views(svc, await svc.farm.store.printers())


@router.get("/printers/{printer_id}", response_model=PrinterView, responses=problems(*AUTH, 404), summary="A printer")
async def get_printer(printer_id: str, request: Request, caller: Caller) -> PrinterView:
    svc = services(request)
    return (await _printer_views(svc, [await _printer(svc, printer_id)]))[0]


@router.post(
    "/printers/{printer_id}/clear",
    response_model=PrinterView,
    responses=problems(*AUTH, 404, 409),
    summary="Confirm the bed is clear: the printer may take the next print",
)
async def clear_printer(printer_id: str, request: Request, caller: Caller) -> PrinterView:
    svc = services(request)
    printer = await _idle_printer(svc, printer_id)

    def cleared(p: PrinterRecord) -> PrinterRecord | None:
        if p.current_print != printer.current_print:
            return None
        return p.model_copy(update={"state": PrinterState.IDLE, "current_print": None})

    after = await svc.farm.store.update_printer(printer_id, cleared)
    if after is None:
        raise ProblemError(409, "the printer changed meanwhile; fetch it and try again", kind="printer-busy")
    await svc.farm.run_pass()
    return (await _printer_views(svc, [await _printer(svc, printer_id)]))[0]


@router.delete(
    "/printers/{printer_id}",
    status_code=204,
    response_class=Response,
    responses=problems(*AUTH, 403, 404, 409),
    summary="Remove a printer (admin); its agent key stops working",
)
async def delete_printer(printer_id: str, request: Request, admin: Admin) -> Response:
    svc = services(request)
    await _idle_printer(svc, printer_id)
    await svc.farm.store.delete_printer(printer_id)
    return Response(status_code=204)


# prints ------------------------------------------------------------------------------------------


def _constraints(svc: Services, job: JobRecord, body: PrintCreate) -> PrintConstraints:
    """What the G-code needs from a printer: the sliced-for machine's kinematics and nozzle, the part's extent."""
    profile = svc.profiles.get(job.printer)
    report = job.report or {}
    extent: tuple[float, float, float] | None = None
    parts = report.get("parts") or []
    try:
        if parts:
            highs = [[float(o) + float(s) for o, s in zip(p["offset_mm"], p["size_mm"], strict=True)] for p in parts]
            extent = (max(h[0] for h in highs), max(h[1] for h in highs), max(h[2] for h in highs))
    except (KeyError, TypeError, ValueError):
        extent = None
    if extent is None and profile is not None:
        extent = (profile.bed_x_mm, profile.bed_y_mm, profile.height_mm)
    return PrintConstraints(
        kinematics=profile.kinematics if profile is not None else None,
        min_build_volume_mm=extent,
        material=body.material,
        nozzle_diameter_mm=profile.nozzle_diameter_mm if profile is not None else None,
        tags=body.tags,
    )


@router.post(
    "/prints",
    status_code=201,
    response_model=PrintView,
    responses=problems(*AUTH, 404, 409, 422),
    summary="Send a succeeded job's G-code to the farm queue",
)
async def create_print(body: PrintCreate, request: Request, caller: Caller) -> Response:
    svc = services(request)
    job = await owned_job(svc, body.job_id, caller)
    if "gcode" not in STAGES_BY_MODE.get(job.mode, ()):
        message = (
            f"job {job.id} is a {job.mode} job, which makes no G-code (an orient job only previews the"
            " orientation); slice the model in planar or five-axis mode to print it"
        )
        raise ProblemError(
            422, message, kind="job-without-gcode", errors=[FieldProblem(field="body.job_id", message=message)]
        )
    if job.status is not JobStatus.SUCCEEDED or "gcode" not in job.artifacts:
        raise ProblemError(
            409, f"job {job.id} is {job.status.value}: only a succeeded job can be printed", kind="job-not-printable"
        )
    constraints = _constraints(svc, job, body)
    if body.printer_id is not None:
        printer = await svc.farm.store.get_printer(body.printer_id)
        if printer is None:
            message = f"there is no printer {body.printer_id!r}; GET /v1/printers lists them"
            raise ProblemError(
                422, message, kind="invalid-request", errors=[FieldProblem(field="body.printer_id", message=message)]
            )
        caps = effective_capabilities(printer)
        missing = unmet(constraints, caps) if caps is not None else []
        if missing:
            message = f"printer {printer.name} lacks " + "; ".join(missing)
            raise ProblemError(
                422, message, kind="printer-unsuitable", errors=[FieldProblem(field="body.printer_id", message=message)]
            )
    key = job.artifacts["gcode"]
    size = await anyio.to_thread.run_sync(svc.artifacts.size, key)
    record = PrintRecord(
        id=uuid.uuid4().hex,
        owner=caller.id,
        job_id=job.id,
        name=job.source_name,
        requested_printer=body.printer_id,
        constraints=constraints,
        priority=body.priority,
        gcode_key=key,
        gcode_sha256=key,
        gcode_bytes=size,
    )
    await svc.farm.store.create_print(record)
    await svc.farm.run_pass()
    stored = await svc.farm.store.get_print(record.id) or record
    response = _json(print_view(stored).model_dump_json(), 201)
    response.headers["Location"] = f"/v1/prints/{record.id}"
    return response


async def owned_print(svc: Services, print_id: str, caller: TokenInfo) -> PrintRecord:
    record = await svc.farm.store.get_print(print_id)
    if record is None or not (caller.admin or record.owner == caller.id):
        raise ProblemError(404, f"there is no print {print_id!r} of yours", kind="print-not-found")
    return record


@router.get(
    "/prints", response_model=list[PrintView], responses=problems(*AUTH, 422), summary="The queue and past prints"
)
async def list_prints(
    request: Request,
    caller: Caller,
    state: Annotated[PrintState | None, Query(description="Only prints in this state.")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
) -> list[PrintView]:
    svc = services(request)
    records = await svc.farm.store.prints(state, None if caller.admin else caller.id, limit)
    return [print_view(r) for r in records]


@router.get("/prints/{print_id}", response_model=PrintView, responses=problems(*AUTH, 404), summary="A print")
async def get_print(print_id: str, request: Request, caller: Caller) -> PrintView:
    return print_view(await owned_print(services(request), print_id, caller))


@router.get(
    "/prints/{print_id}/reports",
    response_model=list[StoredReport],
    responses=problems(*AUTH, 404, 422),
    summary="The progress reports the print's agent sent, in order",
)
async def print_reports(
    print_id: str,
    request: Request,
    caller: Caller,
    after: Annotated[str | None, Query(max_length=42, description="Stream id of the last report you have.")] = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> list[StoredReport]:
    svc = services(request)
    await owned_print(svc, print_id, caller)
    if after is not None and not is_stream_id(after):
        message = "a report id looks like 1718000000000-0"
        raise _invalid("query.after", message)
    found = await svc.farm.store.reports(print_id, after or "-", limit)
    return [StoredReport(id=sid, report=report) for sid, report in found]


_COMMANDS = {
    "pause": AgentCommand.PAUSE,
    "resume": AgentCommand.RESUME,
    "cancel": AgentCommand.CANCEL,
    "emergency-stop": AgentCommand.EMERGENCY_STOP,
}


@router.post(
    "/prints/{print_id}/{action}",
    response_model=PrintView,
    responses=problems(*AUTH, 404, 409, 422, extra={202: {"description": "Sent to the agent.", "model": PrintView}}),
    summary="pause, resume, cancel, emergency-stop (sent to the printer's agent) or requeue an interrupted print",
)
async def print_action(print_id: str, action: str, request: Request, caller: Caller) -> Response:
    svc = services(request)
    record = await owned_print(svc, print_id, caller)
    if action == "requeue":
        return await _requeue(svc, record)
    command = _COMMANDS.get(action)
    if command is None:
        message = f"unknown action {action!r}: use pause, resume, cancel, emergency-stop or requeue"
        raise _invalid("path.action", message)
    if command is AgentCommand.CANCEL and record.state in (PrintState.QUEUED, PrintState.INTERRUPTED):
        return await _cancel_now(svc, record)
    if not record.state.active:
        raise ProblemError(409, f"the print is {record.state.value}: nothing to {action}", kind="print-state-conflict")

    def queue_command(r: PrintRecord) -> PrintRecord | None:
        if not r.state.active:
            return None
        return r.model_copy(update={"pending_commands": [*r.pending_commands, command]})

    after = await svc.farm.store.update_print(print_id, queue_command)
    if after is None:
        raise ProblemError(409, "the print ended meanwhile; fetch it", kind="print-state-conflict")
    return _json(print_view(after).model_dump_json(), 202)


async def _cancel_now(svc: Services, record: PrintRecord) -> Response:
    def cancel(r: PrintRecord) -> PrintRecord | None:
        if r.state not in (PrintState.QUEUED, PrintState.INTERRUPTED):
            return None
        return r.model_copy(update={"state": PrintState.CANCELED, "finished_at": utcnow()})

    after = await svc.farm.store.update_print(record.id, cancel)
    if after is None:
        raise ProblemError(409, "the print changed meanwhile; fetch it and try again", kind="print-state-conflict")
    if record.state is PrintState.INTERRUPTED and record.printer_id is not None:
        await _printer_needs_clear(svc, record)
    return _json(print_view(after).model_dump_json())


async def _printer_needs_clear(svc: Services, record: PrintRecord) -> None:
    """The printer of a stopped print keeps whatever is on its bed until a person clears it."""
    assert record.printer_id is not None

    def needs_clear(p: PrinterRecord) -> PrinterRecord | None:
        if p.current_print != record.id:
            return None
        return p.model_copy(update={"state": PrinterState.NEEDS_BED_CLEAR})

    await svc.farm.store.update_printer(record.printer_id, needs_clear)


async def _requeue(svc: Services, record: PrintRecord) -> Response:
    def requeue(r: PrintRecord) -> PrintRecord | None:
        if r.state is not PrintState.INTERRUPTED:
            return None
        return r.model_copy(
            update={
                "state": PrintState.QUEUED,
                "lease_id": None,
                "lease_expires_at": None,
                "pending_commands": [],
                "progress": None,
                "started_at": None,
                "last_seq": 0,  # the next lease's agent numbers its reports from 1 again
            }
        )

    after = await svc.farm.store.update_print(record.id, requeue)
    if after is None:
        raise ProblemError(
            409,
            f"only an interrupted print can be requeued; this one is {record.state.value}",
            kind="print-state-conflict",
        )
    if record.printer_id is not None:
        await _printer_needs_clear(svc, record)
    await svc.farm.run_pass()
    return _json(print_view(await svc.farm.store.get_print(record.id) or after).model_dump_json(), 202)


# live --------------------------------------------------------------------------------------------


@router.get(
    "/farm/events",
    response_class=StreamingResponse,
    responses=problems(*AUTH, 422, extra={200: {"description": "Farm changes.", "content": {"text/event-stream": {}}}}),
    summary="Every printer and print change (server-sent events); replays from Last-Event-ID",
)
async def farm_events(
    request: Request,
    caller: Caller,
    last_event_id: Annotated[str | None, Header(alias="Last-Event-ID", max_length=42)] = None,
) -> StreamingResponse:
    svc = services(request)
    start = (last_event_id or "").strip() or None
    if start is not None and not is_stream_id(start):
        message = "an event id looks like 1718000000000-0 (the id: line of an event)"
        raise ProblemError(
            422, message, kind="invalid-request", errors=[FieldProblem(field="header.Last-Event-ID", message=message)]
        )
    after = start or await svc.farm.store.last_event_id() or "0-0"
    return StreamingResponse(
        _farm_stream(svc, after, request, caller), media_type="text/event-stream", headers={"Cache-Control": "no-cache"}
    )


async def _farm_stream(svc: Services, after: str, request: Request, caller: TokenInfo) -> AsyncIterator[bytes]:
    """The farm's changes as SSE: every printer's, and the prints the caller may see (an admin: all; a user:
    their own, as ``GET /v1/prints`` lists them)."""
    yield f"retry: {RETRY_MS}\n\n".encode()
    block_ms = max(1, int(svc.config.sse_heartbeat_s * 1000))
    while not await request.is_disconnected():
        events = await svc.farm.store.events(after, block_ms)
        if not events:
            yield HEARTBEAT
            continue
        for event in events:
            after = event.id or after
            if event.kind == "print" and not caller.admin and event.owner != caller.id:
                continue
            yield f"id: {event.id}\nevent: {event.kind}\ndata: {event.model_dump_json()}\n\n".encode()
