"""Probes and metrics (no auth: /healthz, /readyz, /metrics) and the read-only catalogues under /v1."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST

from pentaslice_api.auth import Caller
from pentaslice_api.metrics import render_metrics
from pentaslice_api.openapi import AUTH, problems
from pentaslice_api.problems import ProblemError
from pentaslice_api.state import services
from pentaslice_api.views import Health, ProfileView, Readiness
from pentaslice_contracts import settings_schema

router = APIRouter()


@router.get("/healthz", response_model=Health, tags=["ops"], summary="The API process is up")
async def healthz() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Readiness,
    responses=problems(503),
    tags=["ops"],
    summary="Redis answers and at least one worker answers a ping",
)
async def readyz(request: Request) -> Readiness:
    svc = services(request)
    try:
        redis_ok = bool(await asyncio.wait_for(svc.aredis.ping(), timeout=svc.config.worker_ping_timeout_s))
    except Exception:  # any failure to ping is "not ready", never a 500
        redis_ok = False
    if not redis_ok:
        raise ProblemError(503, "Redis does not answer", kind="not-ready", headers={"Retry-After": "2"})
    workers = await svc.probe.workers()
    if workers == 0:
        detail = f"no worker answered a ping within {svc.config.worker_ping_timeout_s:g} s"
        raise ProblemError(503, detail, kind="not-ready", headers={"Retry-After": "2"})
    return Readiness(status="ready", redis=True, workers=workers)


@router.get(
    "/metrics",
    response_class=Response,
    responses=problems(503, extra={200: {"description": "Prometheus text format.", "content": {"text/plain": {}}}}),
    tags=["ops"],
    summary="Jobs by status, stage durations, queue depth (Prometheus)",
)
async def metrics(request: Request) -> Response:
    stats = await services(request).ajobs.stats()
    return Response(render_metrics(stats), media_type=CONTENT_TYPE_LATEST)


@router.get("/v1/profiles", response_model=list[ProfileView], responses=problems(*AUTH), tags=["catalogue"])
async def profiles(request: Request, caller: Caller) -> list[ProfileView]:
    """The built-in printer profiles a job may name as ``printer``."""
    fields = set(ProfileView.model_fields)
    return [ProfileView(**p.model_dump(include=fields)) for p in services(request).profiles.values()]


@router.get("/v1/settings/schema", responses=problems(*AUTH), tags=["catalogue"])
async def schema(caller: Caller) -> dict[str, Any]:
    """JSON schema of every setting (groups, types, units in the names, bounds, defaults)."""
    return settings_schema()
