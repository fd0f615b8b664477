"""Helpers of the API tests: a real uvicorn server in a thread, tiny models, store inspection."""

from __future__ import annotations

import asyncio
import io
import socket
import struct
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from redis import Redis

from pentaslice_api import ApiConfig

ADMIN_TOKEN = "ps_test-admin-token"
ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
Triangle = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


class ServerThread:
    """uvicorn serving ``app`` on a socket of ours (port chosen by the OS), in a daemon thread."""

    def __init__(self, app: Any) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.port = int(self.sock.getsockname()[1])
        config = uvicorn.Config(app, log_level="warning", lifespan="on", timeout_graceful_shutdown=2)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 15.0) -> None:
        self.thread.start()
        deadline = time.monotonic() + timeout_s
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the API server did not start")
            time.sleep(0.01)

    def stop(self, timeout_s: float = 10.0) -> None:
        self.server.should_exit = True
        self.thread.join(timeout_s)
        self.sock.close()
        if self.thread.is_alive():
            raise AssertionError(f"the API server did not stop; what it was doing:\n{_stacks(self.thread)}")


def _stacks(thread: threading.Thread) -> str:
    """The thread's stack and those of the asyncio tasks of the loop it runs: what a hung server waits on."""
    frame = sys._current_frames().get(thread.ident or 0)
    text = "".join(traceback.format_stack(frame)) if frame is not None else ""
    while frame is not None:
        loop = getattr(frame.f_locals.get("self"), "_loop", None)
        if loop is not None and hasattr(loop, "run_until_complete"):
            for task in asyncio.all_tasks(loop):
                out = io.StringIO()
                task.print_stack(file=out)
                text += out.getvalue()
            break
        frame = frame.f_back
    return text


@dataclass
class RunningApi:
    """A live API: its URL, config, a client and direct access to the Redis behind it."""

    url: str
    config: ApiConfig
    client: httpx.Client
    redis: Redis
    _users: dict[str, dict[str, str]] = field(default_factory=dict)

    def user(self, name: str = "alice") -> dict[str, str]:
        """Authorization headers of a (new, cached by name) user token."""
        if name not in self._users:
            answer = self.client.post("/v1/tokens", json={"name": name}, headers=ADMIN)
            assert answer.status_code == 201, answer.text
            self._users[name] = {"Authorization": f"Bearer {answer.json()['token']}"}
        return self._users[name]

    def upload(self, data: bytes, headers: dict[str, str], name: str = "part.stl", **fields: str) -> httpx.Response:
        return self.client.post("/v1/jobs", headers=headers, files={"file": (name, data)}, data=fields)

    def wait_finished(self, job_id: str, headers: dict[str, str], timeout_s: float = 120.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            job: dict[str, Any] = self.client.get(f"/v1/jobs/{job_id}", headers=headers).json()
            if job["status"] in ("succeeded", "failed", "canceled"):
                return job
            if time.monotonic() > deadline:
                raise AssertionError(f"job {job_id} still {job['status']} after {timeout_s} s: {job}")
            time.sleep(0.1)

    def stored_artifacts(self) -> list[Path]:
        """Every file of the artifact store (partial uploads in tmp/ included)."""
        root = Path(self.config.artifacts_url)
        return sorted(p for p in root.rglob("*") if p.is_file()) if root.exists() else []

    def job_keys(self) -> list[str]:
        return sorted(k for k in self.redis.scan_iter("pentaslice:job*"))


StartApi = Callable[..., RunningApi]


def binary_stl(triangles: Sequence[Triangle], count: int | None = None) -> bytes:
    """A binary STL of ``triangles``; ``count`` overrides the triangle count of the header."""
    out = bytearray(b"pentaslice test".ljust(80, b" "))
    out += struct.pack("<I", len(triangles) if count is None else count)
    for triangle in triangles:
        out += struct.pack("<3f", 0.0, 0.0, 0.0)
        for vertex in triangle:
            out += struct.pack("<3f", *vertex)
        out += b"\0\0"
    return bytes(out)


def box_triangles(size: Iterable[float] = (10.0, 10.0, 5.0)) -> list[Triangle]:
    """The 12 outward triangles of a box from the origin to ``size`` (mm)."""
    x, y, z = size
    v = [(0, 0, 0), (x, 0, 0), (x, y, 0), (0, y, 0), (0, 0, z), (x, 0, z), (x, y, z), (0, y, z)]
    faces = [(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4),
             (1, 2, 6), (1, 6, 5), (2, 3, 7), (2, 7, 6), (3, 0, 4), (3, 4, 7)]  # fmt: skip
    as_float = [(float(a), float(b), float(c)) for a, b, c in v]
    return [(as_float[i], as_float[j], as_float[k]) for i, j, k in faces]


def box_stl(size: Iterable[float] = (10.0, 10.0, 5.0)) -> bytes:
    return binary_stl(box_triangles(size))


def is_problem(answer: httpx.Response, status: int) -> dict[str, Any]:
    """The problem+json body of ``answer`` after checking its status and RFC 9457 members."""
    assert answer.status_code == status, (answer.status_code, answer.text)
    assert answer.headers["content-type"].startswith("application/problem+json"), answer.headers
    body: dict[str, Any] = answer.json()
    assert body["status"] == status
    assert {"type", "title", "status"} <= set(body)
    return body


def parse_sse(text: str) -> list[dict[str, str]]:
    """The events of a text/event-stream body (comments and the retry line dropped)."""
    events = []
    for block in text.replace("\r\n", "\n").split("\n\n"):
        fields: dict[str, str] = {}
        for line in block.split("\n"):
            if line and not line.startswith(":") and ":" in line:
                name, _, value = line.partition(":")
                fields[name] = value.removeprefix(" ")
        if "data" in fields:
            events.append(fields)
    return events
