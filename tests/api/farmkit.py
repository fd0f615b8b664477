"""Farm test helpers: succeeded jobs seeded in the store, printers made through the API, agent calls."""

from __future__ import annotations

import uuid
from typing import Any

from apikit import ADMIN, RunningApi

from pentaslice_contracts.farm import AgentPaths
from pentaslice_contracts.jobs import JobRecord, JobStatus
from pentaslice_store.artifacts import open_store
from pentaslice_store.jobs import JobStore
from pentaslice_store.tokens import TokenStore

GCODE = b"".join(f"G1 X{i % 50} Y{i % 30} F3000\n".encode() for i in range(200))


def seed_job(api: RunningApi, owner_headers: dict[str, str], printer: str = "generic-3axis", **report: Any) -> str:
    """A succeeded job of the headers' owner, with a real G-code artifact (as the worker leaves it)."""
    owner_id = _token_id(api, owner_headers)
    store = open_store(api.config.artifacts_url)
    key = store.put_bytes(GCODE + uuid.uuid4().hex.encode() + b"\n")
    record = JobRecord(
        id=uuid.uuid4().hex,
        owner=owner_id,
        status=JobStatus.SUCCEEDED,
        printer=printer,
        source_name="part.stl",
        source_key=key,
        source_bytes=10,
        artifacts={"gcode": key},
        report={"parts": [{"offset_mm": [10, 10, 0], "size_mm": [20, 20, 10]}], **report},
    )
    JobStore(api.redis).create(record)
    return record.id


def _token_id(api: RunningApi, headers: dict[str, str]) -> str:
    token = headers["Authorization"].split(" ", 1)[1]
    info = TokenStore(api.redis).verify(token)
    assert info is not None
    return info.id


def make_printer(api: RunningApi, name: str, tags: tuple[str, ...] = ()) -> tuple[str, dict[str, str]]:
    """A printer added by the admin: (id, the agent's headers)."""
    answer = api.client.post("/v1/printers", json={"name": name, "tags": list(tags)}, headers=ADMIN)
    assert answer.status_code == 201, answer.text
    created = answer.json()
    return created["printer"]["id"], {"Authorization": f"Bearer {created['agent_key']}"}


def hello(api: RunningApi, printer_id: str, headers: dict[str, str], printing: str | None = None, **caps: Any) -> Any:
    capabilities = {"kinematics": "xyz", "build_volume_mm": [200, 200, 200], "nozzle_diameter_mm": 0.4, **caps}
    answer = api.client.put(
        AgentPaths.hello(printer_id),
        json={"capabilities": capabilities, "firmware": {"name": "Marlin test"}, "printing": printing},
        headers=headers,
    )
    assert answer.status_code == 200, answer.text
    return answer.json()


def poll(api: RunningApi, printer_id: str, headers: dict[str, str], wait: float = 0.0) -> dict[str, Any] | None:
    answer = api.client.get(AgentPaths.assignment(printer_id), params={"wait": wait}, headers=headers)
    assert answer.status_code in (200, 204), answer.text
    return answer.json() if answer.status_code == 200 else None


def report(
    api: RunningApi,
    printer_id: str,
    headers: dict[str, str],
    assignment: dict[str, Any],
    seqs: list[int],
    line: int = 10,
) -> Any:
    reports = [{"seq": s, "progress": {"line": line + s, "lines_total": 200, "percent": min(100.0, s)}} for s in seqs]
    return api.client.post(
        AgentPaths.reports(printer_id, assignment["print_id"]),
        json={"lease_id": assignment["lease_id"], "reports": reports},
        headers=headers,
    )


def finish(api: RunningApi, printer_id: str, headers: dict[str, str], assignment: dict[str, Any], seq: int) -> Any:
    return api.client.post(
        AgentPaths.outcome(printer_id, assignment["print_id"]),
        json={"lease_id": assignment["lease_id"], "seq": seq, "state": "done"},
        headers=headers,
    )
