"""schemathesis against the live OpenAPI spec of a real stack: no 5xx, every response matches the schema.

The stack is ``pentaslice up`` (real Redis, the API process, one real worker, so /readyz can be
ready); requests carry the admin token it printed. schemathesis runs as its CLI (its pytest plugin
does not work with pytest 9), with a bounded number of examples per operation so the whole
module stays well under two minutes.
"""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

BIN = Path(sys.executable).parent
MODELS = Path(__file__).resolve().parents[2].parent / "shared" / "models"
READY_TIMEOUT_S = 150.0
EXAMPLES_PER_OPERATION = 30
RUN_TIMEOUT_S = 240.0


def _up_command() -> list[str]:
    """``pentaslice up`` once the CLI discovers it, else the launcher module itself (the same code)."""
    probe = subprocess.run([str(BIN / "pentaslice"), "up", "--help"], capture_output=True, timeout=60)
    if probe.returncode == 0:
        return [str(BIN / "pentaslice"), "up"]
    return [sys.executable, "-m", "pentaslice_worker.up"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    """(base URL, admin token) of a running ``pentaslice up``; stopped with SIGTERM afterwards."""
    tmp = tmp_path_factory.mktemp("schemathesis")
    port = _free_port()
    out_path = tmp / "up.out"
    cmd = [*_up_command(), "--port", str(port), "--data-dir", str(tmp / "data"), "--workers", "1"]
    with out_path.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not re.search(r"ready at http", text := out_path.read_text(errors="replace")):
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"pentaslice up did not get ready (rc {proc.poll()}):\n{text}")
            time.sleep(0.2)
        token = re.search(r"admin token: (\S+) \(saved", text)
        assert token, text
        yield f"http://127.0.0.1:{port}", token.group(1)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def finished_job(stack: tuple[str, str]) -> str:
    """The id of a succeeded job, so job operations reach more than their 404 branch."""
    url, token = stack
    model = MODELS / "y_shape.stl"
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=30) as client:
        reply = client.post("/v1/jobs", files={"file": (model.name, model.read_bytes(), "application/octet-stream")})
        assert reply.status_code == 201, reply.text
        job_id = str(reply.json()["id"])
        deadline = time.monotonic() + 180
        while (status := client.get(f"/v1/jobs/{job_id}").json()["status"]) in ("queued", "running"):
            assert time.monotonic() < deadline, "the job did not finish"
            time.sleep(0.2)
    assert status == "succeeded"
    return job_id


@pytest.mark.parametrize("ids", ["generated ids", "a real job"])
def test_live_api_conforms_to_its_openapi_spec(
    ids: str, stack: tuple[str, str], finished_job: str, tmp_path: Path
) -> None:
    url, token = stack
    config = tmp_path / "schemathesis.toml"
    # With a real job id every job operation runs its real code; DELETE is left out there so the
    # job stays for the other operations (the generated-ids run covers DELETE).
    config.write_text(f'[parameters]\n"path.job_id" = "{finished_job}"\n' if ids == "a real job" else "")
    exclude = ["--exclude-method", "DELETE"] if ids == "a real job" else []
    # The farm's event stream never ends by design (a dashboard keeps it open): every example would
    # wait out the request timeout. tests/api/test_farm.py reads it instead.
    exclude += ["--exclude-path", "/v1/farm/events"]
    cmd = [str(BIN / "schemathesis"), "--config-file", str(config), "run", f"{url}/openapi.json",
           "--checks", "not_a_server_error,response_schema_conformance",
           "--max-examples", str(EXAMPLES_PER_OPERATION), "--header", f"Authorization: Bearer {token}",
           "--request-timeout", "30", "--workers", "1", "--suppress-health-check", "all", *exclude]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=RUN_TIMEOUT_S, cwd=tmp_path)
    assert done.returncode == 0, done.stdout[-20000:] + done.stderr[-3000:]
    assert re.search(r"\d+ generated, \d+ passed", done.stdout), done.stdout[-3000:]
