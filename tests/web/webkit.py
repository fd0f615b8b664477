"""Helpers of the browser tests: the real stack (API and Celery worker processes on the session's
Redis), Debian's Chromium under Playwright, console-error collection, screenshots, canvas pixels.

One stack per test module: the API and the worker start once and the module's tests share its
jobs (slicing a model costs seconds; starting processes costs seconds more).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from livekit import Process, free_port, wait_until
from PIL import Image
from playwright.sync_api import ConsoleMessage, Page

from pentaslice_contracts.jobs import QUEUE
from pentaslice_store import connect

CHROMIUM = Path("/usr/bin/chromium")
# The machine's network is closed: Chromium's own background calls would only fail, many at a time.
CHROMIUM_ARGS = (
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
)
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
MODELS = Path(__file__).resolve().parents[2].parent / "shared" / "models"
"""The shared models, as tests/conftest.py finds them (for module-scoped fixtures, which cannot use models_dir)."""
ADMIN_TOKEN = "ps_web-test-admin"
ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
JOB_TIMEOUT_S = 180.0


@dataclass
class Stack:
    """A live API (``python -m pentaslice_api``) and a Celery worker, on a Redis of the test session."""

    redis_url: str
    home: Path
    env_extra: dict[str, str] = field(default_factory=dict)
    with_worker: bool = True
    port: int = field(default_factory=free_port)
    processes: list[Process] = field(default_factory=list)
    http: httpx.Client = field(default_factory=lambda: httpx.Client(timeout=30.0))
    _user: dict[str, str] = field(default_factory=dict)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def data_dir(self) -> Path:
        return self.home / "data"

    @property
    def env(self) -> dict[str, str]:
        return {
            **os.environ,
            "PENTASLICE_REDIS_URL": self.redis_url,
            "PENTASLICE_DATA_DIR": str(self.data_dir),
            "PENTASLICE_ADMIN_TOKEN": ADMIN_TOKEN,
            **self.env_extra,
        }

    def start(self) -> None:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        api = Process(
            [sys.executable, "-m", "pentaslice_api", "--port", str(self.port), "--log-level", "warning"],
            self.env, self.home / "api.log",
        )  # fmt: skip
        self.processes.append(api)

        def api_up() -> bool:
            assert api.alive(), f"the API exited:\n{api.log()[-3000:]}"
            with contextlib.suppress(httpx.TransportError):
                return self.http.get(f"{self.url}/healthz").status_code == 200
            return False

        if self.with_worker:
            worker = Process(
                [sys.executable, "-m", "celery", "-A", "pentaslice_worker.app", "worker", "-Q", QUEUE,
                 "--concurrency", "1", "--loglevel", "INFO", "-n", f"web-{uuid.uuid4().hex[:8]}@%h",
                 "--without-mingle", "--without-gossip"],
                self.env, self.home / "worker.log",
            )  # fmt: skip
            self.processes.append(worker)
        wait_until(api_up, 30, "the API to answer", 0.1)
        if self.with_worker:

            def worker_up() -> bool:
                assert worker.alive(), f"the worker exited:\n{worker.log()[-3000:]}"
                return " ready." in worker.log()

            wait_until(worker_up, 90, "the worker to be ready", 0.1)

    def stop(self) -> None:
        for process in reversed(self.processes):
            process.stop()
        self.http.close()

    def user(self) -> dict[str, str]:
        """Authorization headers of a user token (made once)."""
        if not self._user:
            answer = self.http.post(f"{self.url}/v1/tokens", json={"name": "web-test"}, headers=ADMIN)
            assert answer.status_code == 201, answer.text
            self._user = {"Authorization": f"Bearer {answer.json()['token']}"}
        return self._user

    def token(self) -> str:
        return self.user()["Authorization"].split(" ", 1)[1]

    def upload(self, model: Path, **fields: str) -> dict[str, Any]:
        """Upload through the API (for jobs a test needs but does not upload in the page)."""
        files = {"file": (model.name, model.read_bytes(), "application/octet-stream")}
        answer = self.http.post(f"{self.url}/v1/jobs", files=files, data=fields, headers=self.user())
        assert answer.status_code == 201, answer.text
        job: dict[str, Any] = answer.json()
        return job

    def job(self, job_id: str) -> dict[str, Any]:
        answer = self.http.get(f"{self.url}/v1/jobs/{job_id}", headers=self.user())
        assert answer.status_code == 200, answer.text
        job: dict[str, Any] = answer.json()
        return job

    def wait_finished(self, job_id: str, timeout_s: float = JOB_TIMEOUT_S) -> dict[str, Any]:
        job: dict[str, Any] = wait_until(
            lambda: (j := self.job(job_id))["status"] in ("succeeded", "failed", "canceled") and j,
            timeout_s, f"job {job_id} to finish", 0.2,
        )  # fmt: skip
        return job

    def artifact(self, job: dict[str, Any], name: str) -> bytes:
        answer = self.http.get(f"{self.url}{job['artifacts'][name]}", headers=self.user())
        assert answer.status_code == 200, answer.text
        return answer.content


@contextlib.contextmanager
def running_stack(redis_url: str, home: Path, *, worker: bool = True, **env: str) -> Iterator[Stack]:
    """A started stack (``worker=False``: the API alone) on an emptied Redis; stopped when the block ends."""
    client = connect(redis_url)
    client.flushall()
    client.close()
    stack = Stack(redis_url, home, env, with_worker=worker)
    try:
        stack.start()
        yield stack
    finally:
        stack.stop()


class ConsoleWatch:
    """Every console error and uncaught exception of a page; a test may allow the ones it causes."""

    def __init__(self, page: Page) -> None:
        self.errors: list[str] = []
        self.allowed: list[re.Pattern[str]] = []
        page.on("console", self._on_console)
        page.on("pageerror", lambda error: self.errors.append(f"uncaught: {error}"))

    def _on_console(self, message: ConsoleMessage) -> None:
        if message.type == "error":
            where = message.location.get("url", "") if message.location else ""
            self.errors.append(f"{message.text} ({where})")

    def allow(self, pattern: str) -> None:
        """A console error this test provokes on purpose (the browser logs refused requests)."""
        self.allowed.append(re.compile(pattern))

    def unexpected(self) -> list[str]:
        return [e for e in self.errors if not any(p.search(e) for p in self.allowed)]


def shoot(page: Page, name: str) -> Path:
    """A full-page screenshot under tests/web/artifacts/ (kept as the CI run's artifact)."""
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


def next_frames(page: Page) -> None:
    """Let the page draw what it was asked to (the views render at the next animation frame)."""
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def canvas_pixels(page: Page, selector: str = "#preview-canvas") -> np.ndarray:
    """The canvas as the screen shows it: (h, w, 3) uint8 RGB."""
    next_frames(page)
    png = page.locator(selector).screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def changed_share(a: np.ndarray, b: np.ndarray) -> float:
    """Share of the pixels that differ between two equally sized pictures."""
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.any(a != b, axis=2).mean())


def sign_in(page: Page, url: str, token: str) -> None:
    """Enter the token once, on the sign-in form, by keyboard (it then lives in the tab's sessionStorage)."""
    page.goto(url)
    page.get_by_label("API token").fill(token)
    page.keyboard.press("Enter")
    page.wait_for_selector("#upload-form")


UNLABELLED = """() => [...document.querySelectorAll('input, select, textarea, button')]
    .filter(el => el.type !== 'hidden' && el.offsetParent !== null)
    .filter(el => !(el.labels && el.labels.length) && !el.getAttribute('aria-label') && !el.textContent.trim())
    .map(el => el.outerHTML.slice(0, 120))"""


def unlabelled_controls(page: Page) -> list[str]:
    """Visible form controls and buttons that a screen reader could not name."""
    found: list[str] = page.evaluate(UNLABELLED)
    return found


def drop_file(page: Page, selector: str, name: str, data: bytes) -> None:
    """Drop a file on ``selector`` the way a file manager does (a drop event carrying a DataTransfer)."""
    transfer = page.evaluate_handle(
        """([name, bytes]) => {
            const transfer = new DataTransfer();
            transfer.items.add(new File([new Uint8Array(bytes)], name));
            return transfer;
        }""",
        [name, list(data)],
    )
    for event in ("dragenter", "dragover", "drop"):
        page.dispatch_event(selector, event, {"dataTransfer": transfer})
