"""POST /v1/jobs: a table of bad uploads -> the right 4xx problem, and nothing stored."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import pytest
from apikit import ADMIN, RunningApi, StartApi, binary_stl, box_stl, box_triangles, is_problem

from pentaslice_contracts.jobs import QUEUE

BOX = box_stl()
FORM_B = {**ADMIN, "Content-Type": "multipart/form-data; boundary=B"}
JPEG = b"\xff\xd8\xff\xe0\x00\x10JFIF\x00\x01\x01" + bytes(range(256)) * 4

BAD_UPLOADS: list[tuple[str, bytes, str, dict[str, str], int, str, str | None]] = [
    # (case, file bytes, file name, form fields, status, words in the detail, field of the first error)
    ("empty file", b"", "part.stl", {}, 422, "is empty", "file"),
    ("truncated binary STL", binary_stl(box_triangles(), count=1000), "part.stl", {}, 422, "cut short", "file"),
    ("tiny binary STL", b"\x00\x01" * 20, "part.stl", {}, 422, "cut short", "file"),
    ("JPEG named .stl", JPEG, "part.stl", {}, 415, "JPEG", None),
    ("text that is no mesh", b"hello, printer\n" * 10, "part.stl", {}, 415, "ASCII STL", None),
    ("point cloud in planar mode", b"1 2 3\n4 5 6\n7 8 9\n", "scan.xyz", {}, 415, "point cloud", None),
    ("unknown settings key", BOX, "part.stl", {"settings": '{"slice": {"layer_heigth_mm": 0.1}}'}, 422,
     "did you mean", "settings.slice.layer_heigth_mm"),
    ("negative layer height", BOX, "part.stl", {"settings": '{"slice.layer_height_mm": -0.2}'}, 422,
     ">= 0.02", "settings.slice.layer_height_mm"),
    ("settings not JSON", BOX, "part.stl", {"settings": "{layer: 1"}, 422, "not valid JSON", "settings"),
    ("settings not an object", BOX, "part.stl", {"settings": "[0.1]"}, 422, "JSON object", "settings"),
    ("settings nested too deep", BOX, "part.stl", {"settings": "[" * 5000 + "]" * 5000}, 422, "", "settings"),
    ("unknown printer", BOX, "part.stl", {"printer": "prusa-mk9"}, 422, "unknown printer", "printer"),
    ("printer as a server path", BOX, "part.stl", {"printer": "/etc/passwd"}, 422, "unknown printer", "printer"),
    ("five-axis mode on a 3-axis printer", BOX, "part.stl", {"mode": "five-axis"}, 422, "needs a printer whose table",
     "printer"),
    ("unknown mode", BOX, "part.stl", {"mode": "sideways"}, 422, "unknown mode", "mode"),
    ("unknown form field", BOX, "part.stl", {"colour": "red"}, 422, "unknown form field", "colour"),
]  # fmt: skip


def assert_nothing_stored(api: RunningApi) -> None:
    assert api.stored_artifacts() == [], "a refused upload left bytes in the artifact store"
    assert api.job_keys() == [], "a refused upload left a job in Redis"
    assert api.redis.llen(QUEUE) == 0, "a refused upload queued a task"


@pytest.mark.parametrize(
    ("data", "name", "fields", "status", "words", "field"),
    [case[1:] for case in BAD_UPLOADS],
    ids=[case[0] for case in BAD_UPLOADS],
)
def test_bad_uploads_are_refused_and_leave_no_trace(
    api: RunningApi, data: bytes, name: str, fields: dict[str, str], status: int, words: str, field: str | None
) -> None:
    body = is_problem(api.upload(data, api.user(), name, **fields), status)
    assert words in body["detail"], body
    assert body["instance"] == "/v1/jobs"
    if field is not None:
        assert body["errors"][0]["field"] == field, body
    assert_nothing_stored(api)


def test_a_settings_error_names_the_closest_keys_and_the_allowed_range(api: RunningApi) -> None:
    settings = {"layer_heigth_mm": 0.1, "path": {"wall_count": -1}}
    body = is_problem(api.upload(BOX, ADMIN, settings=json.dumps(settings)), 422)
    errors = {e["field"]: e for e in body["errors"]}
    assert set(errors) == {"settings.layer_heigth_mm", "settings.path.wall_count"}, "every bad key is reported"
    assert "slice.layer_height_mm" in errors["settings.layer_heigth_mm"]["message"]
    assert errors["settings.path.wall_count"]["allowed"] == ">= 0 and <= 50"


def test_fields_before_the_file_are_refused_before_the_file_is_read(api: RunningApi) -> None:
    sent = {"bytes": 0}

    def body() -> Iterator[bytes]:
        yield b'--B\r\nContent-Disposition: form-data; name="mode"\r\n\r\nsideways\r\n'
        yield b'--B\r\nContent-Disposition: form-data; name="file"; filename="a.stl"\r\n\r\n'
        for _ in range(200):  # up to 200 MiB, but the server answers after the mode field
            sent["bytes"] += 1 << 20
            yield b"\0" * (1 << 20)
        yield b"\r\n--B--\r\n"

    answer = api.client.post("/v1/jobs", content=body(), headers=FORM_B)
    is_problem(answer, 422)
    assert sent["bytes"] < 100 << 20
    assert_nothing_stored(api)


def _streamed_form(size: int, counter: dict[str, int]) -> Iterator[bytes]:
    yield b'--B\r\nContent-Disposition: form-data; name="file"; filename="big.stl"\r\n\r\n'
    yield BOX[:84]
    chunk = b"\0" * (256 * 1024)
    while counter["bytes"] < size:
        counter["bytes"] += len(chunk)
        yield chunk
    yield b"\r\n--B--\r\n"


def test_an_upload_over_the_limit_is_413_as_soon_as_the_limit_passes(start_api: StartApi) -> None:
    api = start_api(max_upload_bytes=1 << 20)
    counter = {"bytes": 0}
    answer = api.client.post("/v1/jobs", content=_streamed_form(300 << 20, counter), headers=FORM_B)  # chunked
    body = is_problem(answer, 413)
    assert "1048576 bytes" in body["detail"]
    assert counter["bytes"] < 100 << 20, "the server read far past the limit before refusing"
    assert_nothing_stored(api)


def test_a_content_length_over_the_limit_is_413_before_reading(start_api: StartApi) -> None:
    api = start_api(max_upload_bytes=1 << 20)
    is_problem(api.upload(b"\0" * (3 << 20), ADMIN), 413)
    just_over = binary_stl(box_triangles() * 1800)  # ~1.08 MB: passes the Content-Length check, not the count
    assert 1 << 20 < len(just_over) < (1 << 20) + 100_000
    is_problem(api.upload(just_over, ADMIN), 413)
    assert_nothing_stored(api)
    assert api.upload(binary_stl(box_triangles() * 1700), ADMIN).status_code == 201, "under the limit is fine"


def test_malformed_requests_are_4xx_problems(api: RunningApi) -> None:
    is_problem(api.client.post("/v1/jobs", json={"file": "x"}, headers=ADMIN), 415)
    no_boundary = {**ADMIN, "Content-Type": "multipart/form-data"}
    is_problem(api.client.post("/v1/jobs", content=b"x", headers=no_boundary), 400)
    cut = b'--B\r\nContent-Disposition: form-data; name="file"; filename="a.stl"\r\n\r\n' + BOX
    answer = api.client.post("/v1/jobs", content=cut, headers=FORM_B)
    assert "closing boundary" in is_problem(answer, 400)["detail"]
    fields_only = {"mode": (None, "planar"), "printer": (None, "generic-3axis")}
    no_file = api.client.post("/v1/jobs", files=fields_only, headers=ADMIN)
    assert is_problem(no_file, 422)["errors"][0]["field"] == "file"
    twice = api.client.post("/v1/jobs", files=[("file", ("a.stl", BOX)), ("file", ("b.stl", BOX))], headers=ADMIN)
    assert "twice" in is_problem(twice, 422)["detail"]
    assert_nothing_stored(api)


def test_a_good_upload_is_201_with_a_queued_job_and_a_queued_task(api: RunningApi) -> None:
    settings = {"slice": {"layer_height_mm": "0.1"}, "wall_count": 3}
    answer = api.upload(BOX, api.user(), "Box Part.STL", settings=json.dumps(settings), printer="generic-klipper")
    assert answer.status_code == 201, answer.text
    job: dict[str, Any] = answer.json()
    assert answer.headers["location"] == f"/v1/jobs/{job['id']}"
    assert job["status"] == "queued" and job["mode"] == "planar" and job["printer"] == "generic-klipper"
    assert job["settings"] == {"slice.layer_height_mm": 0.1, "path.wall_count": 3}, "keys resolved, values typed"
    assert job["source_name"] == "Box Part.STL" and job["source_bytes"] == len(BOX)
    assert len(api.stored_artifacts()) == 1
    assert api.redis.llen(QUEUE) == 1
