"""The real agent (``pentaslice-agent`` subprocess) between the real API (uvicorn subprocess on the
session's real Redis) and the real virtual printer (``pentaslice-sim`` subprocess on a pty).

Each check reads the printer's own trace of executed lines and the API's stored reports: a print
goes queued -> printing -> done with every file line executed once and in order; an API killed
and restarted mid-print loses no progress report; a killed agent leaves its print interrupted once
the lease runs out, and the restarted agent never resumes it (restarted sooner, it reports the
print interrupted itself); a stopped agent hands its print back; pause and cancel from the API
reach the printer; a wrong agent key ends the agent with exit code 2.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis
from livekit import Process, free_port, wait_until

from pentaslice_contracts.jobs import JobRecord, JobStatus
from pentaslice_sim.testing import SimProcess, spawn_sim
from pentaslice_store.artifacts import open_store
from pentaslice_store.jobs import JobStore
from pentaslice_store.tokens import TokenStore

ADMIN_TOKEN = "ps_agent-live-admin"
ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
BIN = Path(sys.executable).parent
SIM_FLAGS = ("--axes", "3", "--time-scale", "0.1")  # about 11 ms a line: a 900-line print lasts ~10 s
AGENT_FLAGS = ("--kinematics", "xyz", "--build-volume", "200,200,200", "--nozzle", "0.4", "--material", "PLA")


def write_gcode(path: Path, moves: int, layers: int = 10) -> list[str]:
    """A print of ``moves`` unique short moves in ``layers`` layers; its sendable lines in order."""
    preamble = ["G28", "G90", "M83", "G1 Z0.3 F720"]
    out = [f";LAYER_COUNT:{layers}", *preamble]
    body = []
    per = moves // layers
    for i in range(moves):
        if i % per == 0 and i // per < layers:
            out += [f";LAYER:{i // per}", f";Z:{0.3 + 0.2 * (i // per):.1f}"]
        body.append(f"G1 X{20 + (i % 2) * 10 + (i % 7) * 0.01:.2f} Y{20 + (i // 2) % 50}.{i % 10} E0.05 F6000")
        out.append(body[-1] + (" ; move" if i % 3 == 0 else ""))
    path.write_text("\n".join(out) + "\n")
    return [*preamble, *body]


def executed_file_lines(sim: SimProcess, sendable: list[str]) -> list[str]:
    """The file's lines among the printer's executed ones, in order (the agent's own lines dropped)."""
    wanted = set(sendable)
    return [text for _, text in sim.trace() if text in wanted]


@dataclass
class Farm:
    """A live API on the session Redis, with the helpers to put work on it and watch it."""

    redis_url: str
    redis: redis.Redis
    data_dir: Path
    tmp: Path
    port: int = field(default_factory=free_port)
    api: Process | None = None
    env: dict[str, str] = field(default_factory=dict)
    started: list[Process] = field(default_factory=list)
    http: httpx.Client = field(default_factory=lambda: httpx.Client(timeout=10.0))
    user: dict[str, str] = field(default_factory=dict)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start_api(self, **settings: str) -> None:
        """``settings``: PENTASLICE_* variables of the API (lease, tick) kept across restarts."""
        self.env = self.env or {
            **os.environ,
            "PENTASLICE_REDIS_URL": self.redis_url,
            "PENTASLICE_DATA_DIR": str(self.data_dir),
            "PENTASLICE_ADMIN_TOKEN": ADMIN_TOKEN,
            "PENTASLICE_FARM_TICK_S": "0.2",
            **settings,
        }
        argv = [sys.executable, "-m", "pentaslice_api", "--port", str(self.port), "--log-level", "warning"]
        self.api = Process(argv, self.env, self.tmp / "api.log")
        self.started.append(self.api)

        def up() -> bool:
            assert self.api is not None and self.api.alive(), f"the API exited:\n{self.api and self.api.log()}"
            with contextlib.suppress(httpx.TransportError):
                return self.http.get(f"{self.url}/healthz").status_code == 200
            return False

        wait_until(up, 30, "the API to answer")

    def call(self, method: str, path: str, headers: dict[str, str], **kwargs: Any) -> Any:
        answer = self.http.request(method, f"{self.url}{path}", headers=headers, **kwargs)
        assert answer.is_success, (method, path, answer.status_code, answer.text)
        return answer.json() if answer.content else None

    def make_user(self) -> None:
        token = self.call("POST", "/v1/tokens", ADMIN, json={"name": "alice"})["token"]
        self.user = {"Authorization": f"Bearer {token}"}

    def make_printer(self, name: str = "mk3") -> tuple[str, str]:
        created = self.call("POST", "/v1/printers", ADMIN, json={"name": name})
        return created["printer"]["id"], created["agent_key"]

    def queue_print(self, gcode: Path) -> str:
        """A succeeded job with ``gcode`` as its artifact (as the worker leaves one), sent to the queue."""
        info = TokenStore(self.redis).verify(self.user["Authorization"].split(" ", 1)[1])
        assert info is not None
        key = open_store(str(self.data_dir / "artifacts")).put_bytes(gcode.read_bytes())
        job = JobRecord(
            id=uuid.uuid4().hex, owner=info.id, status=JobStatus.SUCCEEDED, printer="generic-3axis",
            source_name="part.stl", source_key=key, source_bytes=10, artifacts={"gcode": key},
            report={"parts": [{"offset_mm": [10, 10, 0], "size_mm": [20, 20, 10]}]},
        )  # fmt: skip
        JobStore(self.redis).create(job)
        print_id: str = self.call("POST", "/v1/prints", self.user, json={"job_id": job.id})["id"]
        return print_id

    def print_record(self, print_id: str) -> dict[str, Any]:
        record: dict[str, Any] = self.call("GET", f"/v1/prints/{print_id}", self.user)
        return record

    def stored_seqs(self, print_id: str) -> list[int]:
        stored = self.call("GET", f"/v1/prints/{print_id}/reports", self.user, params={"limit": 10_000})
        return [item["report"]["seq"] for item in stored]

    def start_agent(self, printer_id: str, key: str, port: str, state_dir: Path, *flags: str) -> Process:
        argv = [str(BIN / "pentaslice-agent"), "--api", self.url, "--printer-id", printer_id, "--port", port,
                "--state-dir", str(state_dir), "--poll-wait", "2", *AGENT_FLAGS, *flags]  # fmt: skip
        env = {**os.environ, "PENTASLICE_AGENT_KEY": key}
        agent = Process(argv, env, self.tmp / f"agent-{len(self.started)}.log")
        self.started.append(agent)
        return agent


@pytest.fixture
def farm(redis_url: str, clean_redis: redis.Redis, tmp_path: Path) -> Iterator[Farm]:
    data_dir = tmp_path / "data"
    data_dir.mkdir()
    farm = Farm(redis_url, clean_redis, data_dir, tmp_path)
    yield farm
    for process in reversed(farm.started):
        process.stop()
    farm.http.close()


def watch(farm: Farm, print_id: str, until: Callable[[dict[str, Any]], bool], timeout_s: float) -> list[dict[str, Any]]:
    """The print's records, polled until ``until`` holds for one."""
    seen: list[dict[str, Any]] = []

    def check() -> bool:
        seen.append(farm.print_record(print_id))
        return until(seen[-1])

    try:
        wait_until(check, timeout_s, f"print {print_id} to move on", 0.1)
    except AssertionError as error:
        raise AssertionError(f"{error}; last: {seen[-1] if seen else None}") from None
    return seen


def test_a_print_goes_queued_printing_done_with_every_line_executed(farm: Farm, tmp_path: Path) -> None:
    farm.start_api(PENTASLICE_LEASE_S="4")
    farm.make_user()
    printer_id, key = farm.make_printer()
    sendable = write_gcode(tmp_path / "part.gcode", 300)
    print_id = farm.queue_print(tmp_path / "part.gcode")
    assert farm.print_record(print_id)["state"] == "queued"  # no agent yet: the printer never registered

    with spawn_sim(*SIM_FLAGS, trace=tmp_path / "trace.tsv") as sim:
        agent = farm.start_agent(printer_id, key, sim.port, tmp_path / "state")
        seen = watch(farm, print_id, lambda r: r["state"] == "done", 60)
        sim.stop()
    states = [r["state"] for r in seen]
    assert "printing" in states, states
    lines = [r["progress"]["line"] for r in seen if r.get("progress")]
    assert lines == sorted(lines) and len(set(lines)) >= 3, f"progress rose step by step: {lines}"
    done = seen[-1]
    assert done["progress"]["line"] == len(sendable) and done["progress"]["percent"] == 100.0
    assert done["progress"]["layer"] == 10
    assert executed_file_lines(sim, sendable) == sendable, "every line once, in order"
    seqs = farm.stored_seqs(print_id)
    assert seqs == list(range(1, len(seqs) + 1)) and len(seqs) >= 3
    printer = farm.call("GET", f"/v1/printers/{printer_id}", farm.user)
    assert printer["state"] == "needs_bed_clear"
    assert printer["firmware"]["name"].startswith("Marlin") and printer["capabilities"]["material"] == "PLA"
    assert agent.alive()
    assert agent.stop() == 0
    assert list((tmp_path / "state" / "prints").iterdir()) == [], "nothing left to deliver"
    assert list((tmp_path / "state" / "gcode").iterdir()) == [], "the download is removed after the print"


def test_an_api_restart_mid_print_loses_no_progress_report(farm: Farm, tmp_path: Path) -> None:
    farm.start_api(PENTASLICE_LEASE_S="8")
    farm.make_user()
    printer_id, key = farm.make_printer()
    sendable = write_gcode(tmp_path / "part.gcode", 900)
    print_id = farm.queue_print(tmp_path / "part.gcode")

    with spawn_sim(*SIM_FLAGS, trace=tmp_path / "trace.tsv") as sim:
        agent = farm.start_agent(printer_id, key, sim.port, tmp_path / "state")
        watch(farm, print_id, lambda r: r["state"] == "printing" and r["progress"]["line"] > 50, 30)
        assert farm.api is not None
        farm.api.kill()
        time.sleep(2.0)  # reports pile up in the agent's journal meanwhile; the printer goes on
        journal = (tmp_path / "state" / "prints" / f"{print_id}.jsonl").read_text()
        assert journal.count('"t":"report"') >= 3
        farm.start_api()
        seen = watch(farm, print_id, lambda r: r["state"] == "done", 60)
        sim.stop()
    assert seen[-1]["progress"]["line"] == len(sendable)
    seqs = farm.stored_seqs(print_id)
    assert seqs == list(range(1, len(seqs) + 1)), f"a report went missing: {seqs}"
    assert len(seqs) >= 8
    assert executed_file_lines(sim, sendable) == sendable
    assert "the API is back" in agent.log()
    assert agent.stop() == 0


def test_a_killed_agent_leaves_its_print_interrupted_and_never_resumes_it(farm: Farm, tmp_path: Path) -> None:
    farm.start_api(PENTASLICE_LEASE_S="2")
    farm.make_user()
    printer_id, key = farm.make_printer()
    sendable = write_gcode(tmp_path / "part.gcode", 900)
    print_id = farm.queue_print(tmp_path / "part.gcode")
    state_dir = tmp_path / "state"

    with spawn_sim(*SIM_FLAGS, trace=tmp_path / "trace.tsv") as sim:
        agent = farm.start_agent(printer_id, key, sim.port, state_dir)
        watch(farm, print_id, lambda r: r["state"] == "printing" and r["progress"]["line"] > 50, 30)
        agent.kill()
        seen = watch(farm, print_id, lambda r: r["state"] == "interrupted", 15)
        interrupted = seen[-1]
        assert interrupted["reason"]["kind"] == "lease_expired"
        assert 50 < interrupted["checkpoint"]["line"] < len(sendable)
        time.sleep(1.0)  # the planner's last moves finish
        executed_before = len(executed_file_lines(sim, sendable))

        again = farm.start_agent(printer_id, key, sim.port, state_dir)
        wait_until(lambda: "outcome interrupted delivered" in again.log(), 20, "the restarted agent's report")
        wait_until(lambda: not list((state_dir / "prints").iterdir()), 10, "the journal to be delivered")
        time.sleep(1.5)  # long enough for a resumed print to show in the trace
        sim.stop()
    record = farm.print_record(print_id)
    assert record["state"] == "interrupted", "only a person decides what happens to it"
    assert executed_file_lines(sim, sendable) == sendable[:executed_before], "nothing more of the file ran"
    assert executed_before < len(sendable)
    printer = farm.call("GET", f"/v1/printers/{printer_id}", farm.user)
    assert printer["state"] == "interrupted" and printer["online"]
    assert again.stop() == 0


def test_an_agent_restarted_before_the_lease_ran_out_reports_the_print_interrupted(
    farm: Farm, tmp_path: Path
) -> None:
    farm.start_api(PENTASLICE_LEASE_S="30")
    farm.make_user()
    printer_id, key = farm.make_printer()
    write_gcode(tmp_path / "part.gcode", 900)
    print_id = farm.queue_print(tmp_path / "part.gcode")
    state_dir = tmp_path / "state"

    with spawn_sim(*SIM_FLAGS, trace=tmp_path / "trace.tsv") as sim:
        agent = farm.start_agent(printer_id, key, sim.port, state_dir)
        watch(farm, print_id, lambda r: r["state"] == "printing" and r["progress"]["line"] > 50, 30)
        agent.kill()
        reported = farm.print_record(print_id)["progress"]["line"]
        again = farm.start_agent(printer_id, key, sim.port, state_dir)
        seen = watch(farm, print_id, lambda r: r["state"] == "interrupted", 20)
        sim.stop()
    record = seen[-1]
    assert record["reason"]["kind"] == "agent_restart"
    assert "not resumed" in record["reason"]["detail"], "the agent's own outcome, not the API's guess"
    assert record["checkpoint"]["line"] >= reported > 50
    assert again.stop() == 0


def test_a_stopped_agent_hands_its_print_back_interrupted(farm: Farm, tmp_path: Path) -> None:
    farm.start_api(PENTASLICE_LEASE_S="30")
    farm.make_user()
    printer_id, key = farm.make_printer()
    sendable = write_gcode(tmp_path / "part.gcode", 900)
    print_id = farm.queue_print(tmp_path / "part.gcode")

    with spawn_sim(*SIM_FLAGS, trace=tmp_path / "trace.tsv") as sim:
        agent = farm.start_agent(printer_id, key, sim.port, tmp_path / "state")
        watch(farm, print_id, lambda r: r["state"] == "printing" and r["progress"]["line"] > 20, 30)
        assert agent.stop() == 0  # SIGTERM, as systemd or docker stop sends it
        record = farm.print_record(print_id)
        sim.stop()
    assert record["state"] == "interrupted", "handed back at once, not after the 30 s lease"
    assert record["reason"]["kind"] == "agent_stopped"
    assert 20 < record["checkpoint"]["line"] < len(sendable)
    texts = [text for _, text in sim.trace()]
    assert any(re.fullmatch(r"M104( T\d)? S0", text) for text in texts), "heaters off: nobody watches the printer"
    assert list((tmp_path / "state" / "prints").iterdir()) == []


def test_a_cancel_from_the_api_stops_the_print_on_the_printer(farm: Farm, tmp_path: Path) -> None:
    farm.start_api(PENTASLICE_LEASE_S="4")
    farm.make_user()
    printer_id, key = farm.make_printer()
    sendable = write_gcode(tmp_path / "part.gcode", 900)
    print_id = farm.queue_print(tmp_path / "part.gcode")

    with spawn_sim(*SIM_FLAGS, trace=tmp_path / "trace.tsv") as sim:
        agent = farm.start_agent(printer_id, key, sim.port, tmp_path / "state")
        watch(farm, print_id, lambda r: r["state"] == "printing" and r["progress"]["line"] > 20, 30)
        farm.call("POST", f"/v1/prints/{print_id}/pause", farm.user)
        watch(farm, print_id, lambda r: r["state"] == "paused", 10)
        farm.call("POST", f"/v1/prints/{print_id}/cancel", farm.user)
        seen = watch(farm, print_id, lambda r: r["state"] == "canceled", 20)
        time.sleep(0.6)
        sim.stop()
    assert seen[-1]["progress"]["line"] < len(sendable)
    texts = [text for _, text in sim.trace()]
    assert any(re.fullmatch(r"M104( T\d)? S0", text) for text in texts), "heaters off after the cancel"
    assert len(executed_file_lines(sim, sendable)) < len(sendable)
    assert agent.stop() == 0


def test_a_wrong_agent_key_stops_the_agent_with_exit_code_2(farm: Farm, tmp_path: Path) -> None:
    farm.start_api()
    printer_id, _ = farm.make_printer("first")
    _, other_key = farm.make_printer("second")
    with spawn_sim(*SIM_FLAGS) as sim:
        for key, status in (("pa_not-a-key", "401"), (other_key, "403")):
            agent = farm.start_agent(printer_id, key, sim.port, tmp_path / "state")
            assert agent.process.wait(20) == 2
            assert f"({status})" in agent.log() and "check --key" in agent.log()
