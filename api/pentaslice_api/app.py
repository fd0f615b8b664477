"""The FastAPI application: ``create_app(config)`` wires stores, routes, problem handlers and OpenAPI."""

from __future__ import annotations

import gc
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import anyio.to_thread
from fastapi import FastAPI

from pentaslice_api import routes_admin, routes_agent, routes_farm, routes_files, routes_jobs, routes_ops
from pentaslice_api.config import ApiConfig
from pentaslice_api.openapi import install_openapi
from pentaslice_api.problems import install_problem_handlers
from pentaslice_api.routes_web import install_web
from pentaslice_api.state import Services
from pentaslice_store.tokens import ADMIN_TOKEN_FILE, ensure_admin

DESCRIPTION = """Upload a mesh, follow its slicing job, download the G-code.

Every `/v1` route takes `Authorization: Bearer <token>`. Errors are RFC 9457 `application/problem+json`."""


def _announce_admin_token(token: str, config: ApiConfig) -> None:
    # Printed once, when generated: the operator's only look at it besides the 0600 file.
    sys.stdout.write(
        f"pentaslice admin token (saved in {config.data_dir / ADMIN_TOKEN_FILE}, shown once): {token}\n"
    )
    sys.stdout.flush()


def create_app(config: ApiConfig | None = None) -> FastAPI:
    """The API app; ``config`` defaults to ``ApiConfig.from_env()`` (read now, so a bad env fails early)."""
    config = config or ApiConfig.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        svc = await anyio.to_thread.run_sync(Services.open, config)
        token, created_now = await anyio.to_thread.run_sync(
            ensure_admin, svc.tokens, config.data_dir, config.admin_token
        )
        if created_now:
            _announce_admin_token(token, config)
        app.state.services = svc
        svc.farm.start()
        gc.freeze()  # the objects of imports and startup never die: keep them out of GC passes (tail latency)
        try:
            yield
        finally:
            await svc.close()

    app = FastAPI(
        title="Pentaslice",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        openapi_url="/openapi.json",
        docs_url="/docs",
        redoc_url=None,
    )
    install_problem_handlers(app)
    for module in (routes_jobs, routes_files, routes_farm, routes_agent, routes_admin, routes_ops):
        app.include_router(module.router)
    install_web(app, config)
    install_openapi(app)
    return app
