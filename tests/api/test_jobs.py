"""Listing (cursor pagination, status filter) and the cancel / retry / delete rules, without a worker.

Where a worker would move a job (running, succeeded, failed), the test moves it through the real
JobStore, the same calls the worker makes.
"""

from __future__ import annotations

from datetime import UTC, datetime

from apikit import ADMIN, RunningApi, box_stl, is_problem

from pentaslice_contracts.jobs import QUEUE, JobError, JobEvent, JobStatus
from pentaslice_store.artifacts import open_store
from pentaslice_store.jobs import JobStore


def jobs_of(api: RunningApi) -> JobStore:
    return JobStore(api.redis)


def set_status(api: RunningApi, job_id: str, status: JobStatus, **changes: object) -> None:
    store = jobs_of(api)
    if status.finished:
        changes.setdefault("finished_at", datetime.now(UTC))
    assert store.transition(job_id, list(JobStatus), status, **changes) is not None
    store.append_event(job_id, JobEvent(type="status", status=status))


def test_pages_are_newest_first_without_gaps_or_repeats(api: RunningApi) -> None:
    user = api.user()
    ids = [api.upload(box_stl((10, 10, 1 + i)), user).json()["id"] for i in range(7)]
    seen: list[str] = []
    cursor = None
    pages = 0
    while True:
        params = {"limit": 3} | ({"cursor": cursor} if cursor else {})
        page = api.client.get("/v1/jobs", params=params, headers=user).json()
        seen += [job["id"] for job in page["items"]]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert pages == 3
    assert seen == ids[::-1]


def test_the_status_filter_and_bad_query_values(api: RunningApi) -> None:
    user = api.user()
    ids = [api.upload(box_stl(), user).json()["id"] for _ in range(4)]
    for job_id in ids[:2]:
        assert api.client.post(f"/v1/jobs/{job_id}/cancel", headers=user).status_code == 200
    canceled = api.client.get("/v1/jobs?status=canceled", headers=user).json()["items"]
    assert sorted(job["id"] for job in canceled) == sorted(ids[:2])
    assert len(api.client.get("/v1/jobs?status=queued", headers=user).json()["items"]) == 2
    assert api.client.get("/v1/jobs?status=failed", headers=user).json() == {"items": [], "next_cursor": None}
    bad_status = is_problem(api.client.get("/v1/jobs?status=sleeping", headers=user), 422)
    assert bad_status["errors"][0]["field"] == "query.status"
    assert is_problem(api.client.get("/v1/jobs?limit=0", headers=user), 422)["errors"][0]["field"] == "query.limit"
    is_problem(api.client.get("/v1/jobs?limit=101", headers=user), 422)
    assert is_problem(api.client.get("/v1/jobs?cursor=@@@", headers=user), 422)["errors"][0]["field"] == "query.cursor"


def test_the_mode_filter_leaves_out_orientation_previews(api: RunningApi) -> None:
    user = api.user()
    sliced = api.upload(box_stl(), user).json()["id"]
    previews = [api.upload(box_stl(), user, mode="orient").json()["id"] for _ in range(3)]
    five = api.upload(box_stl(), user, mode="five-axis", printer="five-axis-ac").json()["id"]
    listed = api.client.get("/v1/jobs?mode=planar&mode=five-axis&limit=1", headers=user).json()
    assert [job["id"] for job in listed["items"]] == [five] and listed["next_cursor"] is not None
    rest = api.client.get(
        "/v1/jobs", params={"mode": ["planar", "five-axis"], "cursor": listed["next_cursor"]}, headers=user
    ).json()
    assert rest == {"items": [api.client.get(f"/v1/jobs/{sliced}", headers=user).json()], "next_cursor": None}
    only = api.client.get("/v1/jobs?mode=orient", headers=user).json()["items"]
    assert [job["id"] for job in only] == previews[::-1]
    assert len(api.client.get("/v1/jobs", headers=user).json()["items"]) == 5  # no filter: every job
    bad_mode = is_problem(api.client.get("/v1/jobs?mode=sideways", headers=user), 422)
    assert bad_mode["errors"][0]["field"] == "query.mode.0"  # the first value given
    assert "five-axis" in bad_mode["errors"][0]["message"]


def test_a_job_shows_status_stage_progress_error_and_artifact_links(api: RunningApi) -> None:
    job = api.upload(box_stl(), ADMIN).json()
    assert job["artifacts"] == {} and job["error"] is None and job["links"]["events"].endswith("/events")
    error = JobError(kind="mesh", reason="the model has no volume", stage="ingest")
    set_status(api, job["id"], JobStatus.FAILED, stage="ingest", progress=0.25, error=error,
               artifacts={"model": "a" * 64})  # fmt: skip
    shown = api.client.get(f"/v1/jobs/{job['id']}", headers=ADMIN).json()
    assert (shown["status"], shown["stage"], shown["progress"]) == ("failed", "ingest", 0.25)
    assert shown["error"] == {"kind": "mesh", "reason": "the model has no volume", "stage": "ingest"}
    assert shown["artifacts"] == {"model": f"/v1/jobs/{job['id']}/artifacts/model"}
    is_problem(api.client.get("/v1/jobs/no-such-job", headers=ADMIN), 404)


def test_cancel_rules(api: RunningApi) -> None:
    user = api.user()
    queued, running, done = (api.upload(box_stl(), user).json()["id"] for _ in range(3))
    answer = api.client.post(f"/v1/jobs/{queued}/cancel", headers=user)
    assert answer.status_code == 200 and answer.json()["status"] == "canceled", "a queued job is canceled at once"
    is_problem(api.client.post(f"/v1/jobs/{queued}/cancel", headers=user), 409)
    set_status(api, running, JobStatus.RUNNING, stage="slice")
    answer = api.client.post(f"/v1/jobs/{running}/cancel", headers=user)
    assert answer.status_code == 202, "a running job stops at its next progress check"
    assert answer.json()["status"] == "running" and answer.json()["cancel_requested"] is True
    assert jobs_of(api).cancel_requested(running)
    set_status(api, done, JobStatus.SUCCEEDED)
    assert "already succeeded" in is_problem(api.client.post(f"/v1/jobs/{done}/cancel", headers=user), 409)["detail"]


def test_retry_rules(api: RunningApi) -> None:
    user = api.user()
    ids = [api.upload(box_stl(), user).json()["id"] for _ in range(4)]
    queued, failed, canceled, succeeded = ids
    set_status(api, failed, JobStatus.FAILED, error=JobError(kind="internal", reason="boom"))
    api.client.post(f"/v1/jobs/{canceled}/cancel", headers=user)
    set_status(api, succeeded, JobStatus.SUCCEEDED)
    api.redis.delete(QUEUE)
    for job_id in (queued, succeeded):
        is_problem(api.client.post(f"/v1/jobs/{job_id}/retry", headers=user), 409)
    for job_id in (failed, canceled):
        answer = api.client.post(f"/v1/jobs/{job_id}/retry", headers=user)
        assert answer.status_code == 202, answer.text
        job = answer.json()
        assert (job["status"], job["error"], job["cancel_requested"]) == ("queued", None, False)
        assert not jobs_of(api).cancel_requested(job_id)
        last = jobs_of(api).read_events(job_id)[-1]
        assert (last.type, last.status) == ("status", JobStatus.QUEUED)
    assert api.redis.llen(QUEUE) == 2, "each retry queues one task"


def test_delete_removes_record_events_and_unshared_artifacts(api: RunningApi) -> None:
    user = api.user()
    shared_a, shared_b = (api.upload(box_stl(), user).json() for _ in range(2))  # same bytes, same key
    alone = api.upload(box_stl((5, 5, 5)), user).json()
    store = open_store(api.config.artifacts_url)
    keys = {jobs_of(api).get(job["id"]).source_key for job in (shared_a, alone)}  # type: ignore[union-attr]
    assert len(keys) == 2 and all(store.exists(k) for k in keys)
    shared_key = jobs_of(api).get(shared_a["id"]).source_key  # type: ignore[union-attr]
    alone_key = (keys - {shared_key}).pop()

    assert api.client.delete(f"/v1/jobs/{alone['id']}", headers=user).status_code == 204
    assert not store.exists(alone_key)
    is_problem(api.client.get(f"/v1/jobs/{alone['id']}", headers=user), 404)
    assert not api.redis.exists(f"pentaslice:job:{alone['id']}:events")
    is_problem(api.client.delete(f"/v1/jobs/{alone['id']}", headers=user), 404)

    assert api.client.delete(f"/v1/jobs/{shared_a['id']}", headers=user).status_code == 204
    assert store.exists(shared_key), "another job still uses this upload"
    assert api.client.delete(f"/v1/jobs/{shared_b['id']}", headers=user).status_code == 204
    assert not store.exists(shared_key)
    assert api.job_keys() == []


def test_delete_cancels_a_running_job(api: RunningApi) -> None:
    job = api.upload(box_stl(), ADMIN).json()
    set_status(api, job["id"], JobStatus.RUNNING, stage="slice")
    assert api.client.delete(f"/v1/jobs/{job['id']}", headers=ADMIN).status_code == 204
    assert jobs_of(api).get(job["id"]) is None
