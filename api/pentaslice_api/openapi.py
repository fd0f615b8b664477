"""OpenAPI that describes the responses the API really sends: problem+json on every error code."""

from __future__ import annotations

from http import HTTPStatus
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from pentaslice_api.problems import PROBLEM_MEDIA_TYPE, Problem

PROBLEM_REF = {"$ref": "#/components/schemas/Problem"}
_UNUSED_DEFAULTS = ("HTTPValidationError", "ValidationError")


def problems(*codes: int, extra: dict[int | str, dict[str, Any]] | None = None) -> dict[int | str, dict[str, Any]]:
    """The ``responses=`` entry of a route: its error codes as problems, plus ``extra`` success responses."""
    errors: dict[int | str, dict[str, Any]] = {
        code: {"description": HTTPStatus(code).phrase, "content": {PROBLEM_MEDIA_TYPE: {"schema": PROBLEM_REF}}}
        for code in codes
    }
    return {**(extra or {}), **errors}


AUTH = (401, 503)
"""Errors every authenticated route may answer (bad token; Redis unreachable)."""


def install_openapi(app: FastAPI) -> None:
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title, version=app.version, description=app.description, routes=app.routes
            )
            _add_problem_schemas(schema)
            _problems_on_errors(schema)
            _link_created_jobs(schema)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def _add_problem_schemas(schema: dict[str, Any]) -> None:
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    problem = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
    components.update(problem.pop("$defs", {}))
    components["Problem"] = problem
    for name in _UNUSED_DEFAULTS:
        components.pop(name, None)


def _problems_on_errors(schema: dict[str, Any]) -> None:
    """Every 4xx/5xx response body is a Problem, whatever FastAPI generated for it."""
    for path_item in schema.get("paths", {}).values():
        for operation in path_item.values():
            for code, response in operation.get("responses", {}).items():
                if code[:1] in ("4", "5"):
                    response["content"] = {PROBLEM_MEDIA_TYPE: {"schema": PROBLEM_REF}}


JOB_OPERATIONS = (
    ("/v1/jobs/{job_id}", "get"),
    ("/v1/jobs/{job_id}/events", "get"),
    ("/v1/jobs/{job_id}/artifacts/{name}", "get"),
    ("/v1/jobs/{job_id}/cancel", "post"),
    ("/v1/jobs/{job_id}/retry", "post"),
    ("/v1/jobs/{job_id}", "delete"),
)


def _link_created_jobs(schema: dict[str, Any]) -> None:
    """OpenAPI links from a created job to the operations on it (clients and fuzzers follow them)."""
    paths = schema.get("paths", {})
    created = paths.get("/v1/jobs", {}).get("post", {}).get("responses", {}).get("201")
    if created is None:
        return
    links = {}
    for path, method in JOB_OPERATIONS:
        operation = paths.get(path, {}).get(method)
        if operation is not None and "operationId" in operation:
            name = operation["operationId"].split("_v1_")[0]
            links[name] = {"operationId": operation["operationId"], "parameters": {"job_id": "$response.body#/id"}}
    created["links"] = links
