"""``pentaslice up`` with real processes: Redis, the API and a Celery worker as children of the launcher.

Every wait has a timeout; every launcher started here is stopped (SIGKILL of its whole family as a
last resort) so a failing test leaves no stray process behind either.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import psutil
import pytest
from livekit import free_port

from pentaslice.gcode_reader import read_gcode

BIN = Path(sys.executable).parent
READY_TIMEOUT_S = 150.0
JOB_TIMEOUT_S = 180.0
STOP_TIMEOUT_S = 60.0


def up_command() -> list[str]:
    """``pentaslice up`` once the CLI discovers it, else the launcher module itself (the same code)."""
    cli = BIN / "pentaslice"
    probe = subprocess.run([str(cli), "up", "--help"], capture_output=True, text=True, timeout=60)
    if probe.returncode == 0:
        return [str(cli), "up"]
    return [sys.executable, "-m", "pentaslice_worker.up"]


class Launcher:
    """One ``pentaslice up`` subprocess, its output in a file (a pipe nobody reads could block it)."""

    def __init__(self, tmp: Path, *extra: str) -> None:
        self.port = free_port()
        self.data_dir = tmp / "data"
        self.url = f"http://127.0.0.1:{self.port}"
        self.out_path, self.err_path = tmp / "up.out", tmp / "up.err"
        cmd = [*up_command(), "--port", str(self.port), "--data-dir", str(self.data_dir), *extra]
        with self.out_path.open("wb") as out, self.err_path.open("wb") as err:
            # Its own session, like a shell job: a signal to its group reaches the launcher only.
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                         start_new_session=True)
        self.family: list[psutil.Process] = []

    def output(self) -> str:
        return self.out_path.read_text(errors="replace") + self.err_path.read_text(errors="replace")

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match[str]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = re.search(pattern, self.output())
            if found:
                return found
            if self.proc.poll() is not None:
                pytest.fail(f"launcher exited with {self.proc.returncode} before /{pattern}/:\n{self.output()}")
            time.sleep(0.2)
        pytest.fail(f"no /{pattern}/ within {timeout_s} s:\n{self.output()}")

    def ready(self) -> str:
        """Wait for 'ready'; return the admin token it printed."""
        token = self.wait_for(r"admin token: (\S+) \(saved", READY_TIMEOUT_S).group(1)
        self.wait_for(r"ready at http://127\.0\.0\.1:\d+", READY_TIMEOUT_S)
        self.remember_family()
        return token

    def remember_family(self) -> None:
        known = {p.pid for p in self.family}
        self.family += [p for p in psutil.Process(self.proc.pid).children(recursive=True) if p.pid not in known]

    def worker(self) -> psutil.Process:
        """The Celery main process (a direct child of the launcher)."""
        for child in psutil.Process(self.proc.pid).children():
            try:
                if "celery" in " ".join(child.cmdline()):
                    return child
            except psutil.NoSuchProcess:
                continue
        raise LookupError("no worker child")

    def new_worker(self, old_pid: int, timeout_s: float) -> psutil.Process:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                worker = self.worker()
                if worker.pid != old_pid:
                    return worker
            except (LookupError, psutil.NoSuchProcess):
                pass
            if self.proc.poll() is not None:
                pytest.fail(f"launcher exited with {self.proc.returncode}:\n{self.output()}")
            time.sleep(0.1)
        pytest.fail(f"the worker was not restarted within {timeout_s} s:\n{self.output()}")

    def kill_everything(self) -> None:
        """Last resort after a failed test; a passing test has stopped everything already."""
        family = list(self.family)
        if self.proc.poll() is None:
            family += [psutil.Process(self.proc.pid), *psutil.Process(self.proc.pid).children(recursive=True)]
        for p in family:
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()
        self.proc.wait(timeout=10)


def strays(launcher: Launcher) -> list[str]:
    """Live processes of this launcher's family, or any process started in its data dir or naming it."""
    _, alive = psutil.wait_procs(launcher.family, timeout=10)
    found: dict[int, str] = {}
    for p in alive:
        with contextlib.suppress(psutil.NoSuchProcess):
            if p.status() != psutil.STATUS_ZOMBIE:
                found[p.pid] = " ".join(p.cmdline())
    home = str(launcher.data_dir)
    for p in psutil.process_iter(["pid", "cmdline", "cwd", "status"]):
        info = p.info
        cmdline = " ".join(info["cmdline"] or [])
        if (home in cmdline or str(info["cwd"] or "").startswith(home)) and info["status"] != psutil.STATUS_ZOMBIE:
            found[info["pid"]] = cmdline
    return [f"{pid}: {cmd}" for pid, cmd in found.items()]


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Callable[..., Launcher]]:
    """Start ``pentaslice up EXTRA...`` in a fresh folder; whatever is left is killed at teardown."""
    started: list[Launcher] = []

    def start(*extra: str) -> Launcher:
        home = tmp_path / f"up{len(started)}"
        home.mkdir()
        started.append(Launcher(home, *extra))
        return started[-1]

    yield start
    for launcher in started:
        launcher.kill_everything()


def slice_job(client: httpx.Client, model: Path) -> None:
    """Upload, wait for succeeded, download the G-code and parse it back against the job's report."""
    reply = client.post("/v1/jobs", files={"file": (model.name, model.read_bytes(), "application/octet-stream")})
    assert reply.status_code == 201, reply.text
    job_id = reply.json()["id"]
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while True:
        job = client.get(f"/v1/jobs/{job_id}").json()
        if job["status"] in ("succeeded", "failed", "canceled"):
            break
        assert time.monotonic() < deadline, f"job still {job['status']} after {JOB_TIMEOUT_S} s: {job}"
        time.sleep(0.2)
    assert job["status"] == "succeeded", job
    download = client.get(f"/v1/jobs/{job_id}/artifacts/gcode")
    assert download.status_code == 200, download.text
    moves = read_gcode(download.text)
    assert moves.layer_count == job["report"]["layers"] > 5
    printed = moves.end[moves.extruding]
    assert len(printed) > 100
    assert printed[:, 2].min() > 0 and printed[:, 2].max() < 50, "extrusions outside the part's height"


def test_up_slices_restarts_its_worker_and_stops_clean(launch: Callable[..., Launcher], models_dir: Path) -> None:
    up = launch("--workers", "1")
    token = up.ready()
    assert (up.data_dir / "admin_token").stat().st_mode & 0o077 == 0, "admin token readable by others"
    model = models_dir / "pi_3mm.stl"
    with httpx.Client(base_url=up.url, headers={"Authorization": f"Bearer {token}"}, timeout=30) as client:
        assert client.get("/readyz").status_code == 200
        slice_job(client, model)

        old = up.worker()
        os.kill(old.pid, signal.SIGKILL)
        new = up.new_worker(old.pid, timeout_s=30)
        up.wait_for(rf"worker restarted \(pid {new.pid}\)", 30)
        up.remember_family()
        # The new worker really works: a second job goes through it.
        slice_job(client, model)
        assert new.is_running()

    up.proc.send_signal(signal.SIGTERM)
    assert up.proc.wait(timeout=STOP_TIMEOUT_S) == 0, up.output()
    assert strays(up) == []
    assert "stopping" in up.output()


def test_ctrl_c_on_the_launchers_group_stops_everything(launch: Callable[..., Launcher]) -> None:
    up = launch("--workers", "1")
    up.ready()
    assert len(up.family) >= 3, f"expected Redis, API and worker children: {up.family}"
    os.killpg(up.proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does to a foreground job
    assert up.proc.wait(timeout=STOP_TIMEOUT_S) == 0, up.output()
    assert strays(up) == []
    # In order: the SIGINT reached the launcher only; Redis went last (SHUTDOWN from the launcher),
    # so the worker's warm shutdown never lost its broker.
    redis_log = (up.data_dir / "redis" / "redis.log").read_text()
    assert "Received SIGINT" not in redis_log and "User requested shutdown" in redis_log, redis_log[-500:]
    worker_log = (up.data_dir / "logs" / "worker.log").read_text()
    assert "Warm shutdown" in worker_log
    assert "Cannot connect to" not in worker_log, worker_log[-1500:]


def test_up_gives_up_after_repeated_worker_crashes(launch: Callable[..., Launcher]) -> None:
    up = launch("--workers", "1")
    up.ready()
    pid = up.worker().pid
    for kill in range(1, 6):
        os.kill(pid, signal.SIGKILL)
        if kill < 5:
            pid = up.new_worker(pid, timeout_s=30).pid
            up.remember_family()
    assert up.proc.wait(timeout=STOP_TIMEOUT_S) == 1, up.output()
    assert re.search(r"the worker died 5 times within \d+ s .*giving up", up.output()), up.output()
    assert strays(up) == []


@pytest.mark.parametrize("case", ["port in use", "data dir is a file", "no workers"])
def test_up_refuses_bad_input_with_one_line(case: str, tmp_path: Path) -> None:
    port, data_dir, extra = free_port(), tmp_path / "data", []
    if case == "data dir is a file":
        data_dir.write_text("not a directory")
    if case == "no workers":
        extra = ["--workers", "0"]
    with socket.socket() as busy:
        if case == "port in use":
            busy.bind(("127.0.0.1", port))
            busy.listen()
        cmd = [*up_command(), "--port", str(port), "--data-dir", str(data_dir), *extra]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done
    assert len(lines) == 1, done.stderr
    expected = {"port in use": rf"port {port} on 127\.0\.0\.1 is already in use",
                "data dir is a file": "is a file, not a directory",
                "no workers": "--workers must be at least 1"}[case]
    assert re.search(expected, lines[0]), lines[0]
    assert not (data_dir / "redis").exists(), "nothing may start before the input is checked"


def test_up_with_printer_prints_on_the_virtual_printer(launch: Callable[..., Launcher], models_dir: Path) -> None:
    up = launch("--workers", "1", "--with-printer")
    token = up.ready()
    up.wait_for(r"printer: virtual five-axis printer (\w+) on /dev/", 30)
    with httpx.Client(base_url=up.url, headers={"Authorization": f"Bearer {token}"}, timeout=30) as client:
        deadline = time.monotonic() + 30
        while not (printers := client.get("/v1/printers").json()) or printers[0]["state"] != "idle":
            assert time.monotonic() < deadline, f"the virtual printer did not come online: {printers}"
            time.sleep(0.2)
        assert printers[0]["firmware"]["axis_count"] == 5
        assert printers[0]["capabilities"]["kinematics"] == "xyzac-trt"
        reply = client.post("/v1/jobs", files={"file": ("pi.stl", (models_dir / "pi_3mm.stl").read_bytes())},
                            data={"printer": "five-axis-ac"})
        assert reply.status_code == 201, reply.text
        job_id = reply.json()["id"]
        while (job := client.get(f"/v1/jobs/{job_id}").json())["status"] not in ("succeeded", "failed"):
            assert time.monotonic() < deadline + JOB_TIMEOUT_S, job
            time.sleep(0.2)
        assert job["status"] == "succeeded", job
        print_id = client.post("/v1/prints", json={"job_id": job_id}).json()["id"]
        lines: list[int] = []
        while len(set(lines)) < 3:  # the simulated printer runs in real time: watch it get going
            record = client.get(f"/v1/prints/{print_id}").json()
            assert record["state"] in ("queued", "assigned", "printing"), record
            if record["progress"]:
                lines.append(record["progress"]["line"])
            assert time.monotonic() < deadline + JOB_TIMEOUT_S + 60, f"no progress: {record}"
            time.sleep(0.3)
        assert lines == sorted(lines)
        assert client.post(f"/v1/prints/{print_id}/cancel").status_code == 202
        while (record := client.get(f"/v1/prints/{print_id}").json())["state"] != "canceled":
            assert time.monotonic() < deadline + JOB_TIMEOUT_S + 90, record
            time.sleep(0.2)
    up.remember_family()
    up.proc.send_signal(signal.SIGTERM)
    assert up.proc.wait(timeout=STOP_TIMEOUT_S) == 0, up.output()
    assert strays(up) == []
