"""/v1/printers/{id}/agent/...: the printer agent's calls (register, long poll, G-code, reports, outcome).

Authorised by the printer's agent key only: a key of another printer gets 403, an unknown one 401.
"""

from __future__ import annotations

import asyncio
import contextlib
from datetime import timedelta
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response

from pentaslice_api.openapi import AUTH, problems
from pentaslice_api.problems import ProblemError
from pentaslice_api.routes_farm import printer_view
from pentaslice_api.routes_files import artifact_response
from pentaslice_api.state import Services, services
from pentaslice_api.views import PrinterView
from pentaslice_contracts.farm import (
    AGENT_KEY_PREFIX,
    AgentCommand,
    AgentHello,
    Assignment,
    Checkpoint,
    PrinterRecord,
    PrinterState,
    PrintOutcome,
    PrintRecord,
    PrintState,
    ProgressReport,
    Reason,
    ReportBatch,
    ReportReply,
)
from pentaslice_contracts.jobs import utcnow

router = APIRouter(prefix="/v1/printers/{printer_id}/agent", tags=["agent"])

AGENT_SECURITY: dict[str, Any] = {"security": [{"HTTPBearer": []}]}


def _unauthorized(detail: str) -> ProblemError:
    challenge = {"WWW-Authenticate": 'Bearer realm="pentaslice-agent"'}
    return ProblemError(401, detail, kind="unauthorized", headers=challenge)


async def agent_printer(request: Request, printer_id: str) -> PrinterRecord:
    """The printer, when the bearer is its agent key: 401 without a valid agent key, 403 for another printer's."""
    scheme, _, key = request.headers.get("authorization", "").partition(" ")
    key = key.strip()
    if scheme.lower() != "bearer" or not key:
        raise _unauthorized("send 'Authorization: Bearer <agent key>' (the key POST /v1/printers answered)")
    svc = services(request)
    owner = await svc.farm.store.printer_of_key(key)
    if owner is None:
        if not key.startswith(AGENT_KEY_PREFIX) and await svc.token_cache.verify(key) is not None:
            raise ProblemError(403, "agent routes take the printer's agent key, not a user token", kind="forbidden")
        raise _unauthorized("the agent key is unknown (the printer was removed, or the key mistyped)")
    if owner != printer_id:
        raise ProblemError(403, f"this agent key belongs to another printer, not {printer_id!r}", kind="forbidden")
    printer = await svc.farm.store.get_printer(printer_id)
    if printer is None:
        raise _unauthorized("the printer of this agent key was removed")
    return printer


async def _seen(svc: Services, printer_id: str) -> PrinterRecord | None:
    now = utcnow()

    def touch(p: PrinterRecord) -> PrinterRecord | None:
        # One write per call at most every few seconds: 1,000 polling agents must stay cheap.
        if p.last_seen_at is not None and now - p.last_seen_at < timedelta(seconds=2):
            return None
        return p.model_copy(update={"last_seen_at": now, "online": True})

    return await svc.farm.store.update_printer(printer_id, touch)


@router.put(
    "",
    response_model=PrinterView,
    responses=problems(*AUTH, 403, 422),
    openapi_extra=AGENT_SECURITY,
    summary="Agent: register the printer's capabilities and firmware (at start and after reconnects)",
)
async def hello(printer_id: str, body: AgentHello, request: Request) -> PrinterView:
    svc = services(request)
    await agent_printer(request, printer_id)
    now = utcnow()

    def register(p: PrinterRecord) -> PrinterRecord:
        return p.model_copy(
            update={
                "capabilities": body.capabilities,
                "firmware": body.firmware,
                "agent_version": body.agent_version or None,
                "last_seen_at": now,
                "online": True,
            }
        )

    after = await svc.farm.store.update_printer(printer_id, register)
    if after is None:
        raise _unauthorized("the printer of this agent key was removed")
    # An agent that restarted has lost the print it held (it never resumes one on its own).
    if after.current_print is not None and body.printing != after.current_print:
        await _lost_by_agent(svc, after)
        after = await svc.farm.store.get_printer(printer_id) or after
    await svc.farm.run_pass()
    current = await svc.farm.store.get_print(after.current_print) if after.current_print else None
    return printer_view(svc, after, current)


async def _lost_by_agent(svc: Services, printer: PrinterRecord) -> None:
    assert printer.current_print is not None
    print_id = printer.current_print
    detail = "the printer's agent restarted while it held this print; check the printer, then requeue or cancel"

    def interrupt(r: PrintRecord) -> PrintRecord | None:
        # An assignment the agent never took up is still its to take: only a started print is lost.
        if r.state not in (PrintState.PRINTING, PrintState.PAUSED):
            return None
        checkpoint = Checkpoint(line=r.progress.line, layer=r.progress.layer) if r.progress else r.checkpoint
        return r.model_copy(
            update={
                "state": PrintState.INTERRUPTED,
                "reason": Reason(kind="agent_restart", detail=detail),
                "checkpoint": checkpoint,
            }
        )

    if await svc.farm.store.update_print(print_id, interrupt) is not None:
        await svc.farm.store.update_printer(
            printer.id,
            lambda p: p.model_copy(update={"state": PrinterState.INTERRUPTED}) if p.current_print == print_id else None,
        )


def _assignment(svc: Services, printer_id: str, record: PrintRecord) -> Assignment:
    assert record.lease_id is not None and record.lease_expires_at is not None
    return Assignment(
        print_id=record.id,
        job_id=record.job_id,
        name=record.name,
        lease_id=record.lease_id,
        lease_expires_at=record.lease_expires_at,
        lease_s=svc.farm.times.lease_s,
        gcode_sha256=record.gcode_sha256,
        gcode_bytes=record.gcode_bytes,
        gcode_path=f"/v1/printers/{printer_id}/agent/prints/{record.id}/gcode",
    )


async def _pending(svc: Services, printer_id: str) -> PrintRecord | None:
    """The print leased to this printer and not yet taken up by its agent."""
    printer = await svc.farm.store.get_printer(printer_id)
    if printer is None or printer.current_print is None:
        return None
    record = await svc.farm.store.get_print(printer.current_print)
    if record is None or record.state is not PrintState.ASSIGNED or record.printer_id != printer_id:
        return None
    return record


@router.get(
    "/assignment",
    response_model=Assignment,
    responses=problems(*AUTH, 403, extra={204: {"description": "Nothing to print within the wait."}}),
    openapi_extra=AGENT_SECURITY,
    summary="Agent: long-poll for the next print (leased to this printer when it answers 200)",
)
async def assignment(
    printer_id: str,
    request: Request,
    wait: Annotated[float, Query(ge=0.0, le=60.0, description="Seconds to wait for work.")] = 25.0,
) -> Response:
    svc = services(request)
    await agent_printer(request, printer_id)
    printer = await _seen(svc, printer_id)
    wait = min(wait, svc.farm.times.max_wait_s)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + wait
    async with svc.farm.waiter(printer_id) as woken:
        if printer is not None and printer.state is PrinterState.IDLE and await svc.farm.store.count(PrintState.QUEUED):
            await svc.farm.run_pass()
        while True:
            found = await _pending(svc, printer_id)
            if found is not None:
                body = _assignment(svc, printer_id, found).model_dump_json()
                return Response(body, media_type="application/json")
            left = deadline - loop.time()
            if left <= 0 or svc.farm.closing or await request.is_disconnected():
                return Response(status_code=204)
            woken.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(woken.wait(), timeout=min(left, 5.0))


async def _leased_print(svc: Services, printer_id: str, print_id: str, lease_id: str | None = None) -> PrintRecord:
    """The print when this printer holds it (and, given ``lease_id``, still under that lease); else 404 or 409."""
    record = await svc.farm.store.get_print(print_id)
    if record is None or record.printer_id != printer_id:
        raise ProblemError(404, f"print {print_id!r} is not leased to this printer", kind="print-not-found")
    if lease_id is not None and _stale_lease(record, lease_id):
        raise ProblemError(409, "this lease is no longer the print's (it was requeued or canceled)", kind="lease-lost")
    return record


@router.get(
    "/prints/{print_id}/gcode",
    responses=problems(*AUTH, 403, 404, 416),
    openapi_extra=AGENT_SECURITY,
    summary="Agent: the print's G-code (Range requests resume a download)",
)
async def gcode(
    printer_id: str,
    print_id: str,
    request: Request,
    range_header: Annotated[str | None, Header(alias="Range")] = None,
    if_range: Annotated[str | None, Header(alias="If-Range")] = None,
) -> Response:
    svc = services(request)
    await agent_printer(request, printer_id)
    record = await _leased_print(svc, printer_id, print_id)
    filename = f"{record.name.rsplit('.', 1)[0] or 'print'}.gcode"
    return await artifact_response(svc, record.gcode_key, filename, "text/x-gcode", range_header, if_range, None)


def _stale_lease(record: PrintRecord, lease_id: str) -> bool:
    return record.lease_id != lease_id


def _take_reports(record: PrintRecord, reports: list[ProgressReport], lease_s: float) -> PrintRecord | None:
    """The record after ``reports``: newer seqs only, lease renewed, a lease-expired interruption revived."""
    fresh = [r for r in reports if r.seq > record.last_seq]
    revivable = record.state is PrintState.INTERRUPTED and record.reason is not None
    revivable = revivable and record.reason is not None and record.reason.kind == "lease_expired"
    if not (record.state.active or revivable):
        return None
    update: dict[str, object] = {"lease_expires_at": utcnow() + timedelta(seconds=lease_s)}
    if fresh:
        last = max(fresh, key=lambda r: r.seq)
        update.update(
            {
                "last_seq": last.seq,
                "progress": last.progress,
                "state": PrintState.PAUSED if last.state == "paused" else PrintState.PRINTING,
                "started_at": record.started_at or min(r.at for r in fresh),
            }
        )
        if revivable:
            update["reason"] = None
    elif revivable:
        return None
    return record.model_copy(update=update)


@router.post(
    "/prints/{print_id}/reports",
    response_model=ReportReply,
    responses=problems(*AUTH, 403, 404, 409, 422),
    openapi_extra=AGENT_SECURITY,
    summary="Agent: progress reports (renew the lease; the answer carries pause, resume, cancel, stop commands)",
)
async def reports(printer_id: str, print_id: str, body: ReportBatch, request: Request) -> Response:
    svc = services(request)
    await agent_printer(request, printer_id)
    record = await _leased_print(svc, printer_id, print_id, body.lease_id)
    ordered = sorted(body.reports, key=lambda r: r.seq)
    taken_commands: list[AgentCommand] = []

    def apply(r: PrintRecord) -> PrintRecord | None:
        if _stale_lease(r, body.lease_id):
            return None
        after = _take_reports(r, ordered, svc.farm.times.lease_s)
        if after is None:
            return None
        taken_commands[:] = list(after.pending_commands)
        return after.model_copy(update={"pending_commands": []})

    def stored(old: PrintRecord) -> list[ProgressReport]:
        return [r for r in ordered if r.seq > old.last_seq]

    before_seq = record.last_seq
    after = await svc.farm.store.update_print(print_id, apply, stored)
    await _seen(svc, printer_id)
    current = after or await svc.farm.store.get_print(print_id) or record
    if after is not None and after.state is not record.state:
        await _printer_follows(svc, printer_id, after)
    reply = ReportReply(
        state=current.state,
        lease_expires_at=current.lease_expires_at,
        accepted=max(0, current.last_seq - before_seq) if after is not None else 0,
        last_seq=current.last_seq,
        commands=taken_commands,
    )
    return Response(reply.model_dump_json(), media_type="application/json")


async def _printer_follows(svc: Services, printer_id: str, record: PrintRecord) -> None:
    state = {
        PrintState.PRINTING: PrinterState.PRINTING,
        PrintState.PAUSED: PrinterState.PAUSED,
        PrintState.ASSIGNED: PrinterState.PRINTING,
    }.get(record.state)
    if state is None:
        return
    def follow(p: PrinterRecord) -> PrinterRecord | None:
        if p.current_print != record.id or p.state is state:
            return None
        return p.model_copy(update={"state": state})

    await svc.farm.store.update_printer(printer_id, follow)


@router.post(
    "/prints/{print_id}/outcome",
    response_model=ReportReply,
    responses=problems(*AUTH, 403, 404, 409, 422),
    openapi_extra=AGENT_SECURITY,
    summary="Agent: how the print ended (done, failed, canceled, interrupted)",
)
async def outcome(printer_id: str, print_id: str, body: PrintOutcome, request: Request) -> Response:
    svc = services(request)
    await agent_printer(request, printer_id)
    record = await _leased_print(svc, printer_id, print_id, body.lease_id)
    final = PrintState(body.state)
    now = utcnow()

    def finish(r: PrintRecord) -> PrintRecord | None:
        if _stale_lease(r, body.lease_id) or r.state.finished:
            return None
        if r.state is PrintState.INTERRUPTED and final is PrintState.INTERRUPTED:
            return None
        update: dict[str, object] = {
            "state": final,
            "lease_expires_at": None,
            "pending_commands": [],
            "last_seq": max(r.last_seq, body.seq),
            "reason": body.reason,
            "checkpoint": body.checkpoint or r.checkpoint,
        }
        if body.progress is not None:
            update["progress"] = body.progress
        if final.finished:
            update["finished_at"] = now
        return r.model_copy(update=update)

    after = await svc.farm.store.update_print(print_id, finish)
    current = after or await svc.farm.store.get_print(print_id) or record
    if after is not None:
        printer_state = PrinterState.INTERRUPTED if final is PrintState.INTERRUPTED else PrinterState.NEEDS_BED_CLEAR
        await svc.farm.store.update_printer(
            printer_id,
            lambda p: p.model_copy(update={"state": printer_state}) if p.current_print == print_id else None,
        )
    reply = ReportReply(
        state=current.state, lease_expires_at=None, accepted=1 if after else 0, last_seq=current.last_seq
    )
    return Response(reply.model_dump_json(), media_type="application/json")
