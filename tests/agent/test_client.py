"""The agent's HTTP edge: how answers are classified, and the G-code download (resume, sha256 check).

The download runs against a small stdlib HTTP server that can cut a transfer half-way or serve
wrong bytes: faults the real API does not make on demand (the live tests cover the real API).
"""

from __future__ import annotations

import hashlib
import socket
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest

from pentaslice_agent.client import (
    AgentClient,
    ApiRefused,
    ApiUnreachable,
    AuthRejected,
    GcodeMismatch,
    fetch_gcode,
    raise_for_answer,
)
from pentaslice_contracts.farm import AgentHello, Assignment, PrinterCapabilities

GCODE = b"".join(f"G1 X{i % 200} Y{(i * 7) % 200} E{i * 0.01:.2f}\n".encode() for i in range(20_000))
PATH = "/v1/printers/p1/agent/prints/pr_1/gcode"


@pytest.mark.parametrize(
    ("status", "kind"),
    [(401, AuthRejected), (403, AuthRejected), (404, ApiRefused), (409, ApiRefused), (422, ApiRefused),
     (429, ApiUnreachable), (500, ApiUnreachable), (502, ApiUnreachable), (503, ApiUnreachable)],
)  # fmt: skip
def test_answers_are_classified_by_what_the_agent_should_do(status: int, kind: type[Exception]) -> None:
    answer = httpx.Response(
        status,
        json={"type": "about:blank", "title": "x", "status": status, "detail": "the reason"},
        request=httpx.Request("GET", "http://api/v1/x"),
    )
    with pytest.raises(kind, match="the reason") as raised:
        raise_for_answer(answer, "a call")
    assert raised.value.status == status  # type: ignore[attr-defined]


def test_success_is_not_an_error() -> None:
    raise_for_answer(httpx.Response(204, request=httpx.Request("GET", "http://api/")), "a call")


def closed_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_no_api_listening_is_unreachable_not_fatal() -> None:
    with AgentClient(f"http://127.0.0.1:{closed_port()}", "pa_x", "p1", timeout_s=2.0) as client:
        with pytest.raises(ApiUnreachable, match="hello"):
            client.hello(AgentHello(capabilities=PrinterCapabilities()))
        with pytest.raises(ApiUnreachable, match="assignment poll"):
            client.next_assignment(1.0)


# --- download --------------------------------------------------------------------------------------


@dataclass
class FileServer:
    """Serves ``body`` at PATH with Range support; ``cut_after`` bytes end a transfer abruptly (once each)."""

    body: bytes
    cut_after: list[int] = field(default_factory=list)
    bodies: list[bytes] = field(default_factory=list)
    """Served instead of ``body`` by the first requests, one each (wrong bytes)."""
    ranges: list[str | None] = field(default_factory=list)
    honour_range: bool = True
    url: str = ""


@pytest.fixture
def file_server() -> Iterator[FileServer]:
    state = FileServer(GCODE)

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *_: object) -> None:
            pass

        def do_GET(self) -> None:
            if self.path != PATH or self.headers.get("Authorization") != "Bearer pa_key":
                self.send_error(404 if self.path != PATH else 401)
                return
            body = state.bodies.pop(0) if state.bodies else state.body
            asked = self.headers.get("Range")
            state.ranges.append(asked)
            start = int(asked.removeprefix("bytes=").rstrip("-")) if asked and state.honour_range else 0
            if start >= len(body) and start:
                self.send_response(416)
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            part = body[start:]
            self.send_response(206 if start else 200)
            if start:
                self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
            self.send_header("Content-Length", str(len(part)))
            self.end_headers()
            if state.cut_after:
                self.wfile.write(part[: state.cut_after.pop(0)])
                self.wfile.flush()
                self.connection.shutdown(socket.SHUT_RDWR)
                self.close_connection = True
                return
            self.wfile.write(part)

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    state.url = f"http://127.0.0.1:{server.server_address[1]}"
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    yield state
    server.shutdown()
    server.server_close()
    thread.join(5)


def assignment_of(body: bytes) -> Assignment:
    return Assignment(
        print_id="pr_1",
        job_id="job_1",
        name="part.stl",
        lease_id="ls_1",
        lease_expires_at=datetime.now(UTC) + timedelta(seconds=30),
        lease_s=30.0,
        gcode_sha256=hashlib.sha256(body).hexdigest(),
        gcode_bytes=len(body),
        gcode_path=PATH,
    )


def test_download_resumes_where_a_cut_transfer_stopped(file_server: FileServer, tmp_path: Path) -> None:
    file_server.cut_after = [100_000, 150_000]
    with AgentClient(file_server.url, "pa_key", "p1", timeout_s=5.0) as client:
        for _ in range(2):
            with pytest.raises(ApiUnreachable, match="download"):
                fetch_gcode(client, assignment_of(GCODE), tmp_path)
        path = fetch_gcode(client, assignment_of(GCODE), tmp_path)
    assert path.read_bytes() == GCODE
    assert file_server.ranges == [None, "bytes=100000-", "bytes=250000-"]
    assert list(tmp_path.iterdir()) == [path], "no partial file left behind"


def test_a_server_that_ignores_range_gets_the_whole_file_again(file_server: FileServer, tmp_path: Path) -> None:
    file_server.cut_after = [70_000]
    file_server.honour_range = False
    with AgentClient(file_server.url, "pa_key", "p1", timeout_s=5.0) as client:
        with pytest.raises(ApiUnreachable):
            fetch_gcode(client, assignment_of(GCODE), tmp_path)
        path = fetch_gcode(client, assignment_of(GCODE), tmp_path)
    assert path.read_bytes() == GCODE


def test_a_wrong_file_is_downloaded_once_more_then_refused(file_server: FileServer, tmp_path: Path) -> None:
    wrong = GCODE.replace(b"X1 ", b"X9 ", 1)
    file_server.bodies = [wrong]
    with AgentClient(file_server.url, "pa_key", "p1", timeout_s=5.0) as client:
        path = fetch_gcode(client, assignment_of(GCODE), tmp_path)  # one bad copy: the second try is good
        assert path.read_bytes() == GCODE
        path.unlink()
        assert len(file_server.ranges) == 2

        file_server.bodies = [wrong, wrong, GCODE]
        with pytest.raises(GcodeMismatch, match="did not match its sha256"):
            fetch_gcode(client, assignment_of(GCODE), tmp_path)
    assert len(file_server.ranges) == 4, "exactly one more download after a mismatch"
    assert list(tmp_path.iterdir()) == [], "a mismatching file is discarded"


def test_a_longer_partial_file_than_the_gcode_starts_over(file_server: FileServer, tmp_path: Path) -> None:
    target = assignment_of(GCODE)
    (tmp_path / f"{target.gcode_sha256}.gcode.part").write_bytes(GCODE + b"extra")
    with AgentClient(file_server.url, "pa_key", "p1", timeout_s=5.0) as client:
        with pytest.raises(ApiUnreachable, match="starting over"):
            fetch_gcode(client, target, tmp_path)
        assert fetch_gcode(client, target, tmp_path).read_bytes() == GCODE


def test_an_already_verified_file_is_not_downloaded_again(file_server: FileServer, tmp_path: Path) -> None:
    with AgentClient(file_server.url, "pa_key", "p1", timeout_s=5.0) as client:
        first = fetch_gcode(client, assignment_of(GCODE), tmp_path)
        second = fetch_gcode(client, assignment_of(GCODE), tmp_path)
    assert first == second
    assert len(file_server.ranges) == 1


def test_a_wrong_key_on_download_is_an_auth_error(file_server: FileServer, tmp_path: Path) -> None:
    with AgentClient(file_server.url, "pa_wrong", "p1", timeout_s=5.0) as client, pytest.raises(AuthRejected):
        fetch_gcode(client, assignment_of(GCODE), tmp_path)
