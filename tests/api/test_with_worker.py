"""The API with a real Celery worker process on the real Redis: jobs run to the end."""

from __future__ import annotations

import math
import struct
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from apikit import ADMIN, RunningApi, binary_stl, box_stl, box_triangles, parse_sse

from pentaslice.gcode_reader import read_gcode

TIMEOUT_S = 120.0


def test_upload_to_gcode(api: RunningApi, worker_process: Any) -> None:
    worker_process(concurrency=1)
    ready = api.client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["workers"] >= 1, ready.text
    user = api.user()
    settings = '{"slice": {"layer_height_mm": 0.25, "first_layer_height_mm": 0.25}}'
    started = time.monotonic()
    job = api.upload(box_stl((20, 15, 5)), user, "block.stl", settings=settings).json()
    done = api.wait_finished(job["id"], user, TIMEOUT_S)
    elapsed = time.monotonic() - started
    assert done["status"] == "succeeded", done
    assert done["progress"] == 1.0 and done["error"] is None and done["report"]
    assert set(done["artifacts"]) >= {"gcode", "report.json", "model", "layers", "toolpaths"}
    answer = api.client.get(done["artifacts"]["gcode"], headers=user)
    assert answer.status_code == 200 and 'filename="block.gcode"' in answer.headers["content-disposition"]
    moves = read_gcode(answer.text)
    assert moves.layer_count == 20, "5 mm at 0.25 mm layers"
    extruding = moves.extruding
    assert extruding.sum() > 100
    xy = moves.end[extruding][:, :2]
    assert math.isclose(float(xy[:, 0].max() - xy[:, 0].min()), 20 - 0.4, abs_tol=0.3), "outer wall inset"
    assert math.isclose(float(moves.end[extruding][:, 2].max()), 5.0, abs_tol=1e-6)
    report = api.client.get(done["artifacts"]["report.json"], headers=user).json()
    assert report == done["report"]
    events = parse_sse(api.client.get(f"/v1/jobs/{job['id']}/events", headers=user).text)
    statuses = [e["data"] for e in events if e["event"] == "status"]
    assert '"queued"' in statuses[0] and '"running"' in statuses[1] and '"succeeded"' in statuses[-1]
    assert {"stage", "status"} <= {e["event"] for e in events}
    print(f"box job end to end: {elapsed:.2f} s")


def test_twenty_uploads_at_once_all_succeed(api: RunningApi, worker_process: Any) -> None:
    worker_process(concurrency=2)
    user = api.user()

    def one(index: int) -> dict[str, Any]:
        answer = api.upload(box_stl((8 + index * 0.5, 8, 2)), user, f"box{index}.stl")
        assert answer.status_code == 201, answer.text
        return api.wait_finished(answer.json()["id"], user, TIMEOUT_S)

    started = time.monotonic()
    with ThreadPoolExecutor(20) as pool:
        jobs = list(pool.map(one, range(20)))
    elapsed = time.monotonic() - started
    assert [job["status"] for job in jobs] == ["succeeded"] * 20, [job["error"] for job in jobs]
    assert len({job["id"] for job in jobs}) == 20
    listed = api.client.get("/v1/jobs?status=succeeded&limit=100", headers=user).json()["items"]
    assert len(listed) == 20
    print(f"20 concurrent box jobs: {elapsed:.2f} s")


def test_broken_meshes_fail_with_a_reason(api: RunningApi, worker_process: Any) -> None:
    worker_process(concurrency=1)
    triangles = box_triangles()
    nan = binary_stl(triangles)
    nan = nan[: 84 + 12] + struct.pack("<f", math.nan) + nan[84 + 16 :]  # first vertex x of triangle 0
    flat = binary_stl([((0, 0, 0), (10, 0, 0), (0, 10, 0))])  # no volume
    jobs = {name: api.upload(data, ADMIN, f"{name}.stl") for name, data in {"nan": nan, "flat": flat}.items()}
    assert {name: answer.status_code for name, answer in jobs.items()} == {"nan": 201, "flat": 201}
    for name, answer in jobs.items():
        done = api.wait_finished(answer.json()["id"], ADMIN, TIMEOUT_S)
        assert done["status"] == "failed", (name, done)
        assert done["error"]["kind"] in ("input", "mesh") and done["error"]["stage"] == "ingest", done["error"]
        assert done["error"]["reason"], name
        print(f"{name}: {done['error']['reason']}")
    retried = api.client.post(f"/v1/jobs/{jobs['nan'].json()['id']}/retry", headers=ADMIN)
    assert retried.status_code == 202
    again = api.wait_finished(jobs["nan"].json()["id"], ADMIN, TIMEOUT_S)
    assert again["status"] == "failed" and again["error"]["reason"], "a retry runs the stage again"


def test_cancel_stops_a_running_stage_within_two_seconds(api: RunningApi, worker_process: Any, models_dir: Any) -> None:
    worker_process(concurrency=1)
    model = (models_dir / "stanford_bunny.stl").read_bytes()  # about 5 s of slicing at 0.08 mm layers
    settings = '{"slice": {"layer_height_mm": 0.08}}'
    job_id = api.upload(model, ADMIN, "bunny.stl", settings=settings).json()["id"]
    deadline = time.monotonic() + TIMEOUT_S
    while (job := api.client.get(f"/v1/jobs/{job_id}", headers=ADMIN).json())["stage"] not in ("slice", "path"):
        assert job["status"] in ("queued", "running") and time.monotonic() < deadline, job
        time.sleep(0.02)
    asked = time.monotonic()
    answer = api.client.post(f"/v1/jobs/{job_id}/cancel", headers=ADMIN)
    assert answer.status_code == 202, answer.text
    done = api.wait_finished(job_id, ADMIN, 10)
    stopped_s = time.monotonic() - asked
    assert done["status"] == "canceled" and "gcode" not in done["artifacts"], done
    assert stopped_s < 2.0
    print(f"canceled in the {done['stage']} stage {stopped_s:.2f} s after the request")
