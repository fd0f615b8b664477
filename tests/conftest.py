"""Fixtures shared by every test folder."""

import contextlib
import os
import signal
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import pytest
import redis
from livekit import wait_until

from pentaslice_contracts.jobs import QUEUE
from pentaslice_store import EmbeddedRedis, RedisNotFound, connect, find_redis_server

MODELS = Path(__file__).resolve().parents[1].parent / "shared" / "models"
"""The shared real-world test models (``../shared/models`` from the repository root); never copied."""


@pytest.fixture
def models_dir() -> Path:
    """MODELS, or a skip when the shared models are not on this machine."""
    if not MODELS.is_dir():
        pytest.skip(f"shared test models not found at {MODELS}")
    return MODELS


# --- services: a real Redis and real Celery worker processes (store + worker helper) ----------------


def _live_processes() -> Iterator[tuple[int, list[str]]]:
    """(pid, the /proc stat fields after the command name) of every process that is not a zombie."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as stat:
                fields = stat.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z":
            yield int(entry), fields


def child_pids(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (the worker's pool processes)."""
    return [child for child, fields in _live_processes() if int(fields[1]) == pid]


def process_group_alive(pgid: int) -> bool:
    """True while any non-zombie process of group ``pgid`` exists."""
    return any(int(fields[2]) == pgid for _, fields in _live_processes())


class WorkerProcess:
    """A real ``celery -A pentaslice_worker.app worker`` in its own process group."""

    def __init__(self, env: Mapping[str, str], log_path: Path, concurrency: int) -> None:
        self.log_path = log_path
        self.name = f"test-{uuid.uuid4().hex[:8]}@%h"
        args = [
            sys.executable, "-m", "celery", "-A", "pentaslice_worker.app", "worker",
            "-Q", QUEUE, "--concurrency", str(concurrency), "--loglevel", "INFO",
            "-n", self.name, "--without-mingle", "--without-gossip",
        ]  # fmt: skip
        self._log = open(log_path, "wb")  # noqa: SIM115 - written by the child until stop()
        self.process = subprocess.Popen(
            args, env=dict(env), stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True,
        )  # fmt: skip

    @property
    def pid(self) -> int:
        return self.process.pid

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        def ready() -> bool:
            if self.process.poll() is not None:
                raise AssertionError(f"the worker exited with {self.process.returncode}:\n{self.log()[-3000:]}")
            return " ready." in self.log()

        wait_until(ready, timeout_s, "the worker to be ready", interval_s=0.05)

    def pool_pids(self) -> list[int]:
        return child_pids(self.pid)

    def kill(self) -> None:
        """SIGKILL the whole worker (main process and pool), like an OOM kill or a power cut."""
        self._signal_group(signal.SIGKILL)
        self.process.wait(10)
        wait_until(lambda: not process_group_alive(self.pid), 10, "the killed worker's processes to go away")

    def stop(self, timeout_s: float = 8.0) -> None:
        """Warm shutdown (SIGTERM), then SIGKILL for whatever is left of the group."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)  # to the main process only: Celery's warm shutdown
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.process.wait(timeout_s)
        self._signal_group(signal.SIGKILL)
        if self.process.poll() is None:
            self.process.wait(10)
        self._log.close()

    def _signal_group(self, sig: signal.Signals) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.pid, sig)  # the group this fixture created (start_new_session)


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[EmbeddedRedis]:
    """A private redis-server (unix socket, AOF) for the whole session; fails loudly without a binary."""
    try:
        find_redis_server()
    except RedisNotFound as error:
        pytest.fail(str(error))
    server = EmbeddedRedis(tmp_path_factory.mktemp("redis"))
    server.start()
    yield server
    server.stop()


@pytest.fixture(scope="session")
def redis_url(redis_server: EmbeddedRedis) -> str:
    return redis_server.url


@pytest.fixture
def clean_redis(redis_url: str) -> Iterator[redis.Redis]:
    """A client of the session Redis, emptied (FLUSHALL) before the test."""
    client = connect(redis_url)
    client.flushall()
    yield client
    client.close()


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    path = tmp_path / "data"
    path.mkdir()
    return path


StartWorker = Callable[..., WorkerProcess]


@pytest.fixture
def worker_process(redis_url: str, data_dir: Path, clean_redis: redis.Redis, tmp_path: Path) -> Iterator[StartWorker]:
    """Factory: ``worker_process(redis_url=..., data_dir=..., env={...}, concurrency=1)`` starts a real
    Celery worker on the (clean) session Redis by default, waits until it is ready, and stops it (and any
    process it left) at teardown."""
    started: list[WorkerProcess] = []

    def start(
        *,
        redis_url: str = redis_url,
        data_dir: Path = data_dir,
        env: Mapping[str, str] | None = None,
        concurrency: int = 1,
        ready_timeout_s: float = 60.0,
    ) -> WorkerProcess:
        full_env = {
            **os.environ,
            "PENTASLICE_REDIS_URL": redis_url,
            "PENTASLICE_DATA_DIR": str(data_dir),
            **(env or {}),
        }
        worker = WorkerProcess(full_env, tmp_path / f"worker-{len(started)}.log", concurrency)
        started.append(worker)
        worker.wait_ready(ready_timeout_s)
        return worker

    yield start
    for worker in started:
        worker.stop()
