"""Server-sent events (replay from Last-Event-ID, end at the final status, heartbeats) and downloads
with Range requests. Events and outputs are written through the real JobStore and artifact store,
as the worker writes them."""

from __future__ import annotations

import threading
import time

import httpx
from apikit import ADMIN, RunningApi, StartApi, box_stl, is_problem, parse_sse

from pentaslice_contracts.jobs import JobEvent, JobStatus
from pentaslice_store.artifacts import open_store
from pentaslice_store.jobs import JobStore

GCODE = "".join(f"G1 X{i % 50} Y{i % 30} E0.05 ; line {i}\n" for i in range(5000)).encode()


def _progress(store: JobStore, job_id: str, fractions: list[float], final: JobStatus | None = None) -> list[str]:
    ids = [store.append_event(job_id, JobEvent(type="progress", status=JobStatus.RUNNING, stage="slice", progress=f))
           for f in fractions]  # fmt: skip
    if final is not None:
        ids.append(store.append_event(job_id, JobEvent(type="status", status=final, progress=1.0)))
        store.transition(job_id, list(JobStatus), final)
    return ids


def test_events_replay_all_then_from_last_event_id(api: RunningApi) -> None:
    job_id = api.upload(box_stl(), ADMIN).json()["id"]
    store = JobStore(api.redis)
    ids = _progress(store, job_id, [0.1, 0.5, 0.9], JobStatus.SUCCEEDED)
    answer = api.client.get(f"/v1/jobs/{job_id}/events", headers=ADMIN)
    assert answer.headers["content-type"].startswith("text/event-stream")
    events = parse_sse(answer.text)
    assert [e["event"] for e in events] == ["status", "progress", "progress", "progress", "status"]
    assert [e["id"] for e in events[1:]] == ids
    assert '"status":"succeeded"' in events[-1]["data"]
    again = parse_sse(api.client.get(f"/v1/jobs/{job_id}/events", headers={**ADMIN, "Last-Event-ID": ids[1]}).text)
    assert [e["id"] for e in again] == ids[2:]
    by_query = parse_sse(api.client.get(f"/v1/jobs/{job_id}/events?after={ids[0]}", headers=ADMIN).text)
    assert [e["id"] for e in by_query] == ids[1:]
    assert parse_sse(api.client.get(f"/v1/jobs/{job_id}/events?after={ids[-1]}", headers=ADMIN).text) == []
    bad = is_problem(api.client.get(f"/v1/jobs/{job_id}/events", headers={**ADMIN, "Last-Event-ID": "x"}), 422)
    assert bad["errors"][0]["field"] == "header.Last-Event-ID"


def test_a_live_stream_sends_heartbeats_and_ends_after_the_final_status(start_api: StartApi) -> None:
    api = start_api(sse_heartbeat_s=0.2)
    job_id = api.upload(box_stl(), ADMIN).json()["id"]
    store = JobStore(api.redis)
    lines: list[str] = []

    def later() -> None:
        time.sleep(0.7)
        _progress(store, job_id, [0.3], JobStatus.CANCELED)

    writer = threading.Thread(target=later)
    started = time.monotonic()
    writer.start()
    with api.client.stream("GET", f"/v1/jobs/{job_id}/events", headers=ADMIN, timeout=10) as stream:
        lines.extend(stream.iter_lines())
    writer.join()
    assert time.monotonic() - started < 5, "the stream should end right after the final status event"
    assert lines.count(": heartbeat") >= 2
    events = parse_sse("\n".join(lines))
    assert [e["event"] for e in events] == ["status", "progress", "status"]
    assert '"status":"canceled"' in events[-1]["data"]


def _job_with_gcode(api: RunningApi) -> tuple[str, str]:
    job_id = api.upload(box_stl(), ADMIN, "Bracket v2.stl").json()["id"]
    store = open_store(api.config.artifacts_url)
    key = store.put_bytes(GCODE)
    report = store.put_bytes(b'{"layers": 25}')
    JobStore(api.redis).update(job_id, artifacts={"gcode": key, "report": report})
    return job_id, key


def test_artifact_downloads_with_names_types_and_etags(api: RunningApi) -> None:
    job_id, key = _job_with_gcode(api)
    base = f"/v1/jobs/{job_id}/artifacts"
    answer = api.client.get(f"{base}/gcode", headers=ADMIN)
    assert answer.status_code == 200 and answer.content == GCODE
    assert answer.headers["content-type"].startswith("text/x-gcode")
    assert 'filename="Bracket v2.gcode"' in answer.headers["content-disposition"]
    assert answer.headers["etag"] == f'"{key}"' and answer.headers["accept-ranges"] == "bytes"
    assert api.client.get(f"{base}/gcode", headers={**ADMIN, "If-None-Match": f'"{key}"'}).status_code == 304
    report = api.client.get(f"{base}/report.json", headers=ADMIN)
    assert report.json() == {"layers": 25} and report.headers["content-type"] == "application/json"
    assert "no layers yet" in is_problem(api.client.get(f"{base}/layers", headers=ADMIN), 404)["detail"]
    assert "artifacts are gcode" in is_problem(api.client.get(f"{base}/secrets", headers=ADMIN), 404)["detail"]
    shown = api.client.get(f"/v1/jobs/{job_id}", headers=ADMIN).json()["artifacts"]
    assert shown == {"gcode": f"{base}/gcode", "report.json": f"{base}/report.json"}


def test_range_requests(api: RunningApi) -> None:
    job_id, key = _job_with_gcode(api)
    url = f"/v1/jobs/{job_id}/artifacts/gcode"
    size = len(GCODE)

    def get(range_value: str, **extra: str) -> httpx.Response:
        return api.client.get(url, headers={**ADMIN, "Range": range_value, **extra})

    cases = {"bytes=0-9": (0, 10), "bytes=100-": (100, size), "bytes=-7": (size - 7, size),
             f"bytes={size - 3}-{size + 50}": (size - 3, size)}  # fmt: skip
    for value, (start, end) in cases.items():
        answer = get(value)
        assert answer.status_code == 206, value
        assert answer.content == GCODE[start:end], value
        assert answer.headers["content-range"] == f"bytes {start}-{end - 1}/{size}"
        assert answer.headers["content-length"] == str(end - start)
    for ignored in ("bytes=0-1,5-6", "lines=1-2", "bytes=9-3", "bytes=abc"):
        answer = get(ignored)
        assert answer.status_code == 200 and answer.content == GCODE, ignored
    for unsatisfiable in (f"bytes={size}-", "bytes=-0"):
        answer = get(unsatisfiable)
        is_problem(answer, 416)
        assert answer.headers["content-range"] == f"bytes */{size}"
    assert get("bytes=0-9", **{"If-Range": f'"{key}"'}).status_code == 206
    assert get("bytes=0-9", **{"If-Range": '"stale"'}).status_code == 200, "a changed artifact is sent whole"
