"""The farm queue through the real API on real Redis: printers, prints, leases, agent keys."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from apikit import ADMIN, RunningApi, StartApi
from farmkit import finish, hello, make_printer, poll, report, seed_job
from livekit import wait_until

from pentaslice_contracts.farm import AgentPaths


def _state(api: RunningApi, user: dict[str, str], print_id: str) -> str:
    state: str = api.client.get(f"/v1/prints/{print_id}", headers=user).json()["state"]
    return state


def _create_print(api: RunningApi, user: dict[str, str], job_id: str, **body: Any) -> dict[str, Any]:
    answer = api.client.post("/v1/prints", json={"job_id": job_id, **body}, headers=user)
    assert answer.status_code == 201, answer.text
    result: dict[str, Any] = answer.json()
    return result


def test_unauthenticated_calls_get_401(api: RunningApi) -> None:
    for method, path in [("GET", "/v1/printers"), ("GET", "/v1/prints"), ("POST", "/v1/printers")]:
        answer = api.client.request(method, path)
        assert answer.status_code == 401, (method, path)
        assert answer.headers["content-type"].startswith("application/problem+json")
    printer_id, _ = make_printer(api, "p1")
    answer = api.client.get(AgentPaths.assignment(printer_id))
    assert answer.status_code == 401
    bad = {"Authorization": "Bearer pa_not-a-key"}
    assert api.client.get(AgentPaths.assignment(printer_id), headers=bad).status_code == 401


def test_agent_key_of_another_printer_gets_403(api: RunningApi) -> None:
    first, first_key = make_printer(api, "first")
    second, _ = make_printer(api, "second")
    answer = api.client.get(AgentPaths.assignment(second), params={"wait": 0}, headers=first_key)
    assert answer.status_code == 403
    assert "another printer" in answer.json()["detail"]
    assert api.client.get(AgentPaths.assignment(first), params={"wait": 0}, headers=first_key).status_code == 204
    # a user token is not an agent key, and an agent key is not a user token
    assert api.client.get(AgentPaths.assignment(first), headers=api.user()).status_code == 403
    assert api.client.get("/v1/prints", headers=first_key).status_code == 401


def test_only_admins_add_printers(api: RunningApi) -> None:
    answer = api.client.post("/v1/printers", json={"name": "x"}, headers=api.user())
    assert answer.status_code == 403
    answer = api.client.post("/v1/printers", json={"name": "", "tags": ["bad tag"]}, headers=ADMIN)
    assert answer.status_code == 422
    fields = {e["field"] for e in answer.json()["errors"]}
    assert any("name" in f for f in fields) and any("tags" in f for f in fields)


def test_print_lifecycle_through_the_agent_calls(api: RunningApi) -> None:
    user = api.user()
    printer_id, key = make_printer(api, "mk4")
    hello(api, printer_id, key, material="PLA")
    created = _create_print(api, user, seed_job(api, user))
    assignment = poll(api, printer_id, key, wait=5)
    assert assignment is not None and assignment["print_id"] == created["id"]
    gcode = api.client.get(assignment["gcode_path"], headers=key)
    assert gcode.status_code == 200
    import hashlib

    assert hashlib.sha256(gcode.content).hexdigest() == assignment["gcode_sha256"]
    resumed = api.client.get(assignment["gcode_path"], headers={**key, "Range": "bytes=100-"})
    assert resumed.status_code == 206 and resumed.content == gcode.content[100:]

    assert report(api, printer_id, key, assignment, [1, 2]).json()["accepted"] == 2
    again = report(api, printer_id, key, assignment, [2, 3]).json()  # 2 is a duplicate (a re-sent batch)
    assert again["accepted"] == 1 and again["last_seq"] == 3 and again["state"] == "printing"
    shown = api.client.get(f"/v1/prints/{created['id']}", headers=user).json()
    assert shown["state"] == "printing" and shown["progress"]["line"] == 13
    printer = api.client.get(f"/v1/printers/{printer_id}", headers=user).json()
    assert printer["state"] == "printing" and printer["progress"]["line"] == 13

    paused = api.client.post(f"/v1/prints/{created['id']}/pause", headers=user)
    assert paused.status_code == 202
    assert report(api, printer_id, key, assignment, [4]).json()["commands"] == ["pause"]
    assert report(api, printer_id, key, assignment, [5]).json()["commands"] == []

    assert finish(api, printer_id, key, assignment, 6).json()["state"] == "done"
    seqs = [r["report"]["seq"] for r in api.client.get(f"/v1/prints/{created['id']}/reports", headers=user).json()]
    assert seqs == [1, 2, 3, 4, 5]
    printer = api.client.get(f"/v1/printers/{printer_id}", headers=user).json()
    assert printer["state"] == "needs_bed_clear"
    # the next print waits for the bed to be cleared
    second = _create_print(api, user, seed_job(api, user))
    assert poll(api, printer_id, key, wait=0.5) is None
    assert api.client.post(f"/v1/printers/{printer_id}/clear", headers=user).status_code == 200
    nxt = poll(api, printer_id, key, wait=5)
    assert nxt is not None and nxt["print_id"] == second["id"]


def test_long_poll_wakes_when_a_print_arrives(api: RunningApi) -> None:
    import threading

    user = api.user()
    printer_id, key = make_printer(api, "waiter")
    hello(api, printer_id, key)
    got: list[dict[str, Any] | None] = []
    started = time.monotonic()
    thread = threading.Thread(target=lambda: got.append(poll(api, printer_id, key, wait=20)))
    thread.start()
    time.sleep(0.5)
    _create_print(api, user, seed_job(api, user))
    thread.join(25)
    assert got and got[0] is not None
    assert time.monotonic() - started < 10, "the long poll was not woken by the new print"


def test_mixed_constraints_are_matched_to_capable_printers(api: RunningApi) -> None:
    users = [api.user("ann"), api.user("bob")]
    plain, plain_key = make_printer(api, "plain")
    petg, petg_key = make_printer(api, "petg", tags=("enclosed",))
    five, five_key = make_printer(api, "five")
    hello(api, plain, plain_key, material="PLA", build_volume_mm=[180, 180, 180])
    hello(api, petg, petg_key, material="PETG", build_volume_mm=[250, 250, 250])
    hello(api, five, five_key, kinematics="xyzac-trt", material="PLA", nozzle_diameter_mm=0.3)
    wanted: dict[str, set[str]] = {}

    def queue(user: dict[str, str], job_printer: str, allowed: set[str], **body: Any) -> None:
        record = _create_print(api, user, seed_job(api, user, printer=job_printer), **body)
        wanted[record["id"]] = allowed

    # five-axis jobs were sliced for a 0.3 mm nozzle: only the five-axis machine has one
    queue(users[0], "five-axis-ac", {five})
    queue(users[1], "five-axis-ac", {five}, material="PLA")
    queue(users[0], "generic-3axis", {petg}, material="PETG")
    queue(users[1], "generic-3axis", {petg}, tags=["enclosed"])
    queue(users[0], "generic-3axis", {plain}, material="PLA")
    queue(users[1], "generic-3axis", {plain, petg})
    queue(users[0], "generic-3axis", {petg}, printer_id=petg)
    queue(users[1], "generic-3axis", {plain, petg}, priority=5)
    queue(users[0], "generic-3axis", {plain}, material="pla")
    queue(users[1], "generic-3axis", set(), material="TPU")  # no printer has it: it waits
    done: dict[str, str] = {}
    agents = [(plain, plain_key), (petg, petg_key), (five, five_key)]
    for _ in range(40):
        for printer_id, key in agents:
            assignment = poll(api, printer_id, key, wait=0.2)
            if assignment is None:
                continue
            done[assignment["print_id"]] = printer_id
            assert report(api, printer_id, key, assignment, [1]).status_code == 200
            assert finish(api, printer_id, key, assignment, 2).status_code == 200
            assert api.client.post(f"/v1/printers/{printer_id}/clear", headers=users[0]).status_code == 200
        if len(done) == len(wanted) - 1:
            break
    waiting = {i for i, allowed in wanted.items() if not allowed}
    assert set(done) == set(wanted) - waiting, f"not printed: {set(wanted) - set(done) - waiting}"
    for print_id in waiting:
        assert api.client.get(f"/v1/prints/{print_id}", headers=users[1]).json()["state"] == "queued"
    for print_id, printer_id in done.items():
        assert printer_id in wanted[print_id], (print_id, printer_id, wanted[print_id])


def test_unsuitable_requested_printer_and_unprintable_job_are_refused(api: RunningApi) -> None:
    user = api.user()
    plain, plain_key = make_printer(api, "plain")
    hello(api, plain, plain_key)
    answer = api.client.post(
        "/v1/prints", json={"job_id": seed_job(api, user, printer="five-axis-ac"), "printer_id": plain}, headers=user
    )
    assert answer.status_code == 422 and "five-axis" in answer.json()["detail"]
    answer = api.client.post("/v1/prints", json={"job_id": "nope"}, headers=user)
    assert answer.status_code == 404
    other = seed_job(api, api.user("mallory"))
    assert api.client.post("/v1/prints", json={"job_id": other}, headers=user).status_code == 404


def test_expired_lease_interrupts_and_a_late_agent_revives_it(start_api: StartApi) -> None:
    api = start_api(lease_s=1.0, farm_tick_s=0.2)
    user = api.user()
    printer_id, key = make_printer(api, "flaky")
    hello(api, printer_id, key)
    created = _create_print(api, user, seed_job(api, user))
    assignment = poll(api, printer_id, key, wait=5)
    assert assignment is not None
    assert report(api, printer_id, key, assignment, [1]).status_code == 200
    wait_until(lambda: _state(api, user, created["id"]) == "interrupted", 10, "the lease to expire", 0.1)
    shown = api.client.get(f"/v1/prints/{created['id']}", headers=user).json()
    assert shown["reason"]["kind"] == "lease_expired" and shown["checkpoint"]["line"] == 11
    assert api.client.get(f"/v1/printers/{printer_id}", headers=user).json()["state"] == "interrupted"
    # the agent was only cut off: its buffered reports come in with the same lease and revive the print
    revived = report(api, printer_id, key, assignment, [2, 3]).json()
    assert revived["state"] == "printing" and revived["accepted"] == 2
    assert api.client.get(f"/v1/printers/{printer_id}", headers=user).json()["state"] == "printing"


def test_requeue_is_a_users_action_and_needs_a_cleared_bed(start_api: StartApi) -> None:
    api = start_api(lease_s=0.5, farm_tick_s=0.2)
    user = api.user()
    printer_id, key = make_printer(api, "p")
    hello(api, printer_id, key)
    created = _create_print(api, user, seed_job(api, user))
    first = poll(api, printer_id, key, wait=5)
    assert first is not None
    wait_until(lambda: _state(api, user, created["id"]) == "interrupted", 10, "the lease to expire", 0.1)
    assert api.client.post(f"/v1/prints/{created['id']}/requeue", headers=user).status_code == 202
    assert api.client.get(f"/v1/printers/{printer_id}", headers=user).json()["state"] == "needs_bed_clear"
    assert report(api, printer_id, key, first, [1]).status_code == 409  # the old lease is gone
    assert api.client.post(f"/v1/printers/{printer_id}/clear", headers=user).status_code == 200
    hello(api, printer_id, key)
    second = poll(api, printer_id, key, wait=5)
    assert second is not None and second["print_id"] == created["id"] and second["lease_id"] != first["lease_id"]


def test_cancel_queued_and_bad_actions(api: RunningApi) -> None:
    user = api.user()
    created = _create_print(api, user, seed_job(api, user))
    assert api.client.post(f"/v1/prints/{created['id']}/launch", headers=user).status_code == 422
    assert api.client.post(f"/v1/prints/{created['id']}/pause", headers=user).status_code == 409
    canceled = api.client.post(f"/v1/prints/{created['id']}/cancel", headers=user)
    assert canceled.status_code == 200 and canceled.json()["state"] == "canceled"
    listed = api.client.get("/v1/prints", params={"state": "canceled"}, headers=user).json()
    assert [p["id"] for p in listed] == [created["id"]]
    assert api.client.get(f"/v1/prints/{created['id']}", headers=api.user("eve")).status_code == 404


def test_agent_restart_interrupts_the_print_it_held(api: RunningApi) -> None:
    user = api.user()
    printer_id, key = make_printer(api, "p")
    hello(api, printer_id, key)
    created = _create_print(api, user, seed_job(api, user))
    assignment = poll(api, printer_id, key, wait=5)
    assert assignment is not None
    assert report(api, printer_id, key, assignment, [1]).status_code == 200
    hello(api, printer_id, key, printing=created["id"])  # a reconnect that still streams: nothing changes
    assert api.client.get(f"/v1/prints/{created['id']}", headers=user).json()["state"] == "printing"
    hello(api, printer_id, key)  # restarted: it no longer holds the print
    shown = api.client.get(f"/v1/prints/{created['id']}", headers=user).json()
    assert shown["state"] == "interrupted" and shown["reason"]["kind"] == "agent_restart"


def test_farm_events_stream_printer_and_print_changes(api: RunningApi) -> None:
    import json as jsonlib
    import threading

    user, other = api.user(), api.user("bob")
    printer_id, key = make_printer(api, "live")
    seen: list[dict[str, Any]] = []
    seen_by_other: list[dict[str, Any]] = []
    ready = [threading.Event(), threading.Event()]

    def listen(headers: dict[str, str], into: list[dict[str, Any]], done: Callable[[], bool], k: int) -> None:
        with api.client.stream("GET", "/v1/farm/events", headers=headers, timeout=20) as stream:
            ready[k].set()
            for line in stream.iter_lines():
                if line.startswith("data: "):
                    into.append(jsonlib.loads(line[6:]))
                    if done():
                        return

    def assigned() -> bool:
        return any(e["kind"] == "print" and e["state"] == "assigned" for e in seen)

    def printing() -> bool:
        return any(e["kind"] == "printer" and e["state"] == "printing" for e in seen_by_other)

    threads = [
        threading.Thread(target=listen, args=(user, seen, assigned, 0), daemon=True),
        threading.Thread(target=listen, args=(other, seen_by_other, printing, 1), daemon=True),
    ]
    for thread in threads:
        thread.start()
    assert all(r.wait(10) for r in ready)
    time.sleep(0.3)
    hello(api, printer_id, key)
    created = _create_print(api, user, seed_job(api, user))
    for thread in threads:
        thread.join(15)
    kinds = [(e["kind"], e["object_id"], e["state"]) for e in seen]
    assert ("print", created["id"], "queued") in kinds and ("print", created["id"], "assigned") in kinds
    assert ("printer", printer_id, "printing") in kinds
    # another user sees the printer change but not the print, as GET /v1/prints would not list it to them
    assert ("printer", printer_id, "printing") in [(e["kind"], e["object_id"], e["state"]) for e in seen_by_other]
    assert [e for e in seen_by_other if e["kind"] == "print"] == []
