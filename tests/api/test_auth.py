"""Bearer tokens: 401 without or with a bad token, 403 for users on token routes, jobs per owner."""

from __future__ import annotations

import pytest
from apikit import ADMIN, RunningApi, StartApi, box_stl, is_problem


def test_every_v1_route_wants_a_bearer_token(api: RunningApi) -> None:
    for method, path in [
        ("GET", "/v1/jobs"),
        ("POST", "/v1/jobs"),
        ("GET", "/v1/jobs/x"),
        ("GET", "/v1/jobs/x/events"),
        ("GET", "/v1/jobs/x/artifacts/gcode"),
        ("POST", "/v1/jobs/x/cancel"),
        ("POST", "/v1/jobs/x/retry"),
        ("DELETE", "/v1/jobs/x"),
        ("GET", "/v1/profiles"),
        ("GET", "/v1/settings/schema"),
        ("GET", "/v1/tokens"),
        ("POST", "/v1/tokens"),
        ("DELETE", "/v1/tokens/x"),
    ]:
        answer = api.client.request(method, path)
        body = is_problem(answer, 401)
        assert answer.headers["www-authenticate"].startswith("Bearer"), (method, path)
        assert body["instance"] == path


def test_an_unknown_token_or_another_scheme_is_401(api: RunningApi) -> None:
    answer = api.client.get("/v1/jobs", headers={"Authorization": "Bearer nope"})
    is_problem(answer, 401)
    assert 'error="invalid_token"' in answer.headers["www-authenticate"]
    is_problem(api.client.get("/v1/jobs", headers={"Authorization": "Basic YWRtaW46eA=="}), 401)


def test_users_may_not_manage_tokens(api: RunningApi) -> None:
    user = api.user("alice")
    is_problem(api.client.get("/v1/tokens", headers=user), 403)
    is_problem(api.client.post("/v1/tokens", json={"name": "mallory"}, headers=user), 403)
    is_problem(api.client.delete("/v1/tokens/admin", headers=user), 403)


def test_admin_creates_lists_and_revokes_tokens(api: RunningApi) -> None:
    created = api.client.post("/v1/tokens", json={"name": "printer farm"}, headers=ADMIN)
    assert created.status_code == 201
    token = created.json()
    assert token["token"] and token["admin"] is False and token["name"] == "printer farm"
    listed = api.client.get("/v1/tokens", headers=ADMIN).json()
    assert {t["id"] for t in listed} >= {"admin", token["id"]}
    assert all("token" not in t for t in listed), "a secret is shown only at creation"
    assert token["token"] not in str(api.redis.keys("*")), "only the hash is stored"
    headers = {"Authorization": f"Bearer {token['token']}"}
    assert api.client.get("/v1/jobs", headers=headers).status_code == 200
    assert api.client.delete(f"/v1/tokens/{token['id']}", headers=ADMIN).status_code == 204
    is_problem(api.client.get("/v1/jobs", headers=headers), 401)
    is_problem(api.client.delete(f"/v1/tokens/{token['id']}", headers=ADMIN), 404)


def test_token_request_is_validated(api: RunningApi) -> None:
    body = is_problem(api.client.post("/v1/tokens", json={"name": ""}, headers=ADMIN), 422)
    assert body["errors"][0]["field"] == "body.name"
    is_problem(api.client.post("/v1/tokens", json={"name": "x", "colour": "red"}, headers=ADMIN), 422)
    is_problem(api.client.post("/v1/tokens", content=b"{not json", headers=ADMIN), 422)


def test_a_user_sees_and_changes_only_their_own_jobs(api: RunningApi) -> None:
    alice, bob = api.user("alice"), api.user("bob")
    job = api.upload(box_stl(), alice).json()
    path = f"/v1/jobs/{job['id']}"
    for method, suffix in [("GET", ""), ("GET", "/events"), ("GET", "/artifacts/gcode"), ("POST", "/cancel"),
                           ("POST", "/retry"), ("DELETE", "")]:  # fmt: skip
        body = is_problem(api.client.request(method, path + suffix, headers=bob), 404)
        assert "mallory" not in body["detail"]
    assert api.client.get("/v1/jobs", headers=bob).json()["items"] == []
    assert [j["id"] for j in api.client.get("/v1/jobs", headers=alice).json()["items"]] == [job["id"]]
    assert api.client.get(path, headers=ADMIN).status_code == 200, "admins see every job"
    assert [j["id"] for j in api.client.get("/v1/jobs", headers=ADMIN).json()["items"]] == [job["id"]]
    assert api.client.get(path, headers=alice).json()["status"] == "queued", "bob changed nothing"


def test_a_generated_admin_token_is_saved_0600_and_printed_once(
    start_api: StartApi, capsys: pytest.CaptureFixture[str]
) -> None:
    first = start_api(admin_token=None)
    saved = first.config.data_dir / "admin_token"
    token = saved.read_text().strip()
    assert saved.stat().st_mode & 0o777 == 0o600
    assert capsys.readouterr().out.count(token) == 1
    headers = {"Authorization": f"Bearer {token}"}
    assert first.client.get("/v1/tokens", headers=headers).status_code == 200
    second = start_api(admin_token=None)
    assert token not in capsys.readouterr().out, "printed only when generated"
    assert second.client.get("/v1/tokens", headers=headers).status_code == 200
