"""Orient jobs (the upload page's orientation preview) through the API and a real Celery worker on
the real Redis: ingest and orient only, the placed model.stl and the report downloadable, the turn
it reports slices the part in that placement, and no way to the printer queue."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from apikit import RunningApi, binary_stl, is_problem, parse_sse

TIMEOUT_S = 120.0
STL_TRIANGLE = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])


def stl_corners(data: bytes) -> np.ndarray:
    """(n, 3, 3) float32 corners of a binary STL."""
    (count,) = np.frombuffer(data, dtype="<u4", count=1, offset=80)
    assert len(data) == 84 + 50 * int(count)
    return np.frombuffer(data, dtype=STL_TRIANGLE, offset=84)["vertices"]


def test_orient_job_places_the_part_and_reports_the_choice(
    api: RunningApi, worker_process: Any, models_dir: Path
) -> None:
    worker_process(concurrency=1)
    user = api.user()
    model = (models_dir / "pi_3mm.stl").read_bytes()
    settings = json.dumps({"orient.preset": "min-support", "slice.layer_height_mm": 0.25})
    created = api.upload(model, user, "pi_3mm.stl", mode="orient", settings=settings)
    assert created.status_code == 201, created.text
    assert created.json()["mode"] == "orient"
    done = api.wait_finished(created.json()["id"], user, TIMEOUT_S)
    assert done["status"] == "succeeded", done["error"]
    assert set(done["artifacts"]) == {"model", "model.stl", "report.json"}, "placed, not sliced"

    report = api.client.get(done["artifacts"]["report.json"], headers=user)
    assert report.status_code == 200 and report.headers["content-type"].startswith("application/json")
    assert report.json() == done["report"]
    (entry,) = done["report"]["orientation"]
    assert done["report"]["mode"] == "orient" and entry["mode"] == "auto" and entry["preset"] == "min-support"
    assert entry["chosen"]["support_volume_mm3"] <= entry["input"]["support_volume_mm3"]
    assert set(done["report"]["stage_seconds"]) == {"ingest", "orient"}
    turn = done["report"]["rotate_deg"]
    assert turn == entry["rotate_deg"] and len(turn) == 3

    shown = api.client.get(done["artifacts"]["model.stl"], headers=user)
    assert shown.status_code == 200 and shown.headers["content-type"] == "model/stl"
    assert 'filename="pi_3mm.model.stl"' in shown.headers["content-disposition"]
    corners = stl_corners(shown.content)
    assert len(corners) == done["report"]["parts"][0]["triangles"]
    assert float(corners[..., 2].min()) == 0.0, "standing on the bed"
    height = float(corners[..., 2].max())
    assert abs(height - entry["chosen"]["build_height_mm"]) < 1e-3

    events = parse_sse(api.client.get(f"/v1/jobs/{done['id']}/events", headers=user).text)
    started = [json.loads(e["data"])["stage"] for e in events if e["event"] == "stage" and "started" in e["data"]]
    assert started == ["ingest", "orient"]

    # Slicing with the reported turn (what the upload page's Slice sends) places the part as previewed.
    fixed = json.dumps({"slice.layer_height_mm": 0.25, "orient.mode": "none", "orient.rotate_deg": turn})
    sliced = api.upload(model, user, "pi_3mm.stl", settings=fixed)
    assert sliced.status_code == 201, sliced.text
    printed = api.wait_finished(sliced.json()["id"], user, TIMEOUT_S)
    assert printed["status"] == "succeeded", printed["error"]
    assert printed["settings"]["orient.rotate_deg"] == turn, "the angles arrive unrounded"
    again = stl_corners(api.client.get(printed["artifacts"]["model.stl"], headers=user).content)
    assert np.allclose(again, corners, rtol=0.0, atol=1e-4)
    for placed, previewed in zip(printed["report"]["parts"], done["report"]["parts"], strict=True):
        assert np.allclose(placed["offset_mm"], previewed["offset_mm"], rtol=0.0, atol=1e-6)
        assert np.allclose(placed["size_mm"], previewed["size_mm"], rtol=0.0, atol=1e-6)


def test_an_orient_job_is_not_a_print(api: RunningApi, worker_process: Any, models_dir: Path) -> None:
    worker_process(concurrency=1)
    user = api.user()
    job = api.upload((models_dir / "pi_3mm.stl").read_bytes(), user, "pi_3mm.stl", mode="orient").json()
    assert api.wait_finished(job["id"], user, TIMEOUT_S)["status"] == "succeeded"
    body = is_problem(api.client.post("/v1/prints", json={"job_id": job["id"]}, headers=user), 422)
    assert body["type"].endswith(":job-without-gcode"), body
    assert "no G-code" in body["detail"] and "planar" in body["detail"]
    assert body["errors"][0]["field"] == "body.job_id"
    assert api.client.get("/v1/prints", headers=user).json() == [], "nothing was queued"
    missing = is_problem(api.client.get(f"/v1/jobs/{job['id']}/artifacts/gcode", headers=user), 404)
    assert "no gcode" in missing["detail"]


def test_an_orient_job_of_a_bad_mesh_fails_with_a_reason(api: RunningApi, worker_process: Any) -> None:
    worker_process(concurrency=1)
    user = api.user()
    flat = binary_stl([((0, 0, 0), (10, 0, 0), (0, 10, 0))])  # no volume
    job = api.upload(flat, user, "flat.stl", mode="orient").json()
    done = api.wait_finished(job["id"], user, TIMEOUT_S)
    assert done["status"] == "failed" and done["error"]["stage"] == "ingest", done
    assert done["error"]["kind"] in ("input", "mesh") and "flat.stl" in done["error"]["reason"]
    cloud = api.upload(b"0 0 0\n1 0 0\n0 1 0\n0 0 1\n", user, "scan.xyz", mode="orient")
    assert "point cloud" in is_problem(cloud, 415)["detail"]
