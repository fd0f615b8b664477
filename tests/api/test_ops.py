"""Probes, metrics, catalogues, routing errors and the OpenAPI description of problems."""

from __future__ import annotations

from pathlib import Path

from apikit import ADMIN, RunningApi, StartApi, box_stl, is_problem
from prometheus_client.parser import text_string_to_metric_families

from pentaslice_contracts.jobs import QUEUE, JobStatus
from pentaslice_store.embedded import EmbeddedRedis
from pentaslice_store.jobs import JobStore


def test_healthz_and_readyz_without_a_worker(api: RunningApi) -> None:
    assert api.client.get("/healthz").json() == {"status": "ok"}
    body = is_problem(api.client.get("/readyz"), 503)
    assert "no worker answered" in body["detail"]


def test_metrics_parse_as_prometheus_text(api: RunningApi) -> None:
    for _ in range(3):
        api.upload(box_stl(), ADMIN)
    store = JobStore(api.redis)
    store.record_stage_duration("slice", 0.3)
    store.record_stage_duration("slice", 4.0)
    answer = api.client.get("/metrics")
    assert answer.status_code == 200 and answer.headers["content-type"].startswith("text/plain")
    families = {family.name: family for family in text_string_to_metric_families(answer.text)}
    jobs = {s.labels["status"]: s.value for s in families["pentaslice_jobs"].samples}
    assert jobs == {status.value: (3.0 if status is JobStatus.QUEUED else 0.0) for status in JobStatus}
    assert [s.value for s in families["pentaslice_queue_depth"].samples] == [api.redis.llen(QUEUE)] == [3]
    durations = {(s.name, s.labels.get("le")): s.value for s in families["pentaslice_stage_duration_seconds"].samples}
    assert durations[("pentaslice_stage_duration_seconds_count", None)] == 2
    assert durations[("pentaslice_stage_duration_seconds_sum", None)] == 4.3
    assert durations[("pentaslice_stage_duration_seconds_bucket", "0.5")] == 1
    assert durations[("pentaslice_stage_duration_seconds_bucket", "+Inf")] == 2
    assert "pentaslice_api_process_resident_memory_bytes" in families


def test_profiles_and_settings_schema(api: RunningApi) -> None:
    profiles = api.client.get("/v1/profiles", headers=ADMIN).json()
    assert {"generic-3axis", "generic-klipper", "generic-rrf"} <= {p["name"] for p in profiles}
    schema = api.client.get("/v1/settings/schema", headers=ADMIN).json()
    assert {"load", "slice", "path", "gcode"} <= set(schema["properties"])


def test_routing_errors_are_problems(api: RunningApi) -> None:
    assert is_problem(api.client.get("/v2/jobs"), 404)["detail"] == "no route /v2/jobs"
    answer = api.client.put("/v1/jobs", headers=ADMIN)
    is_problem(answer, 405)
    assert "POST" in answer.headers["allow"]


def test_openapi_describes_problems_on_every_error_response(api: RunningApi) -> None:
    spec = api.client.get("/openapi.json").json()
    assert "Problem" in spec["components"]["schemas"]
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    error_codes = 0
    for path, item in spec["paths"].items():
        for method, operation in item.items():
            for code, response in operation["responses"].items():
                if code.startswith(("4", "5")):
                    error_codes += 1
                    assert list(response["content"]) == ["application/problem+json"], (method, path, code)
            if path.startswith("/v1/"):
                assert "401" in operation["responses"], (method, path)
    assert error_codes > 40
    upload = spec["paths"]["/v1/jobs"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    assert upload["required"] == ["file"] and upload["properties"]["mode"]["enum"] == ["planar", "five-axis", "orient"]
    assert spec["paths"]["/v1/jobs/{job_id}"]["get"]["security"] == [{"HTTPBearer": []}]


def test_405_lists_every_method_of_the_path(api: RunningApi) -> None:
    answer = api.client.request("PATCH", "/v1/jobs/some-id", headers=ADMIN)
    is_problem(answer, 405)
    assert answer.headers["allow"] == "DELETE, GET"
    assert api.client.request("OPTIONS", "/v1/tokens", headers=ADMIN).headers["allow"] == "GET, POST"


def test_an_undecodable_json_body_is_a_400_problem(api: RunningApi) -> None:
    answer = api.client.post("/v1/tokens", content=b"\xff\xfe{", headers={**ADMIN, "Content-Type": "application/json"})
    assert answer.status_code in (400, 422) and answer.headers["content-type"] == "application/problem+json"


def test_a_redis_outage_is_503_never_500(start_api: StartApi, tmp_path: Path) -> None:
    with EmbeddedRedis(tmp_path / "own-redis") as own:
        api = start_api(redis_url=own.url, redis_outage_s=0.3, worker_ping_timeout_s=0.2)
        job_id = api.upload(box_stl(), ADMIN).json()["id"]
        assert api.client.get(f"/v1/jobs/{job_id}", headers=ADMIN).status_code == 200
        own.stop()
        for answer in (
            api.client.get(f"/v1/jobs/{job_id}", headers=ADMIN),
            api.client.get("/v1/jobs", headers=ADMIN),
            api.upload(box_stl(), ADMIN),
            api.client.get("/metrics"),
            api.client.get("/readyz"),
        ):
            body = is_problem(answer, 503)
            assert "Redis" in body["detail"], body
        assert api.client.get("/healthz").status_code == 200, "the process itself is up"
        own.start()
        assert api.client.get(f"/v1/jobs/{job_id}", headers=ADMIN).status_code == 200, "AOF kept the job"
