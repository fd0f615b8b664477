"""Three real agents on three virtual printers, ten prints with mixed constraints: each print ends on a
printer that can print it, and a print no printer can take waits in the queue."""

from __future__ import annotations

import contextlib
import uuid
from pathlib import Path

from livekit import wait_until
from test_daemon_live import Farm, write_gcode

from pentaslice_contracts.jobs import JobRecord, JobStatus
from pentaslice_sim.testing import spawn_sim
from pentaslice_store.artifacts import open_store
from pentaslice_store.jobs import JobStore
from pentaslice_store.tokens import TokenStore

FAST_SIM = ("--time-scale", "0")


def queue(farm: Farm, gcode: Path, job_printer: str, **request: object) -> str:
    """A succeeded job sliced for ``job_printer`` with ``gcode`` as its artifact, sent to the queue."""
    info = TokenStore(farm.redis).verify(farm.user["Authorization"].split(" ", 1)[1])
    assert info is not None
    data = gcode.read_bytes() + f"; {uuid.uuid4().hex}\n".encode()  # a distinct file per print
    key = open_store(str(farm.data_dir / "artifacts")).put_bytes(data)
    job = JobRecord(
        id=uuid.uuid4().hex, owner=info.id, status=JobStatus.SUCCEEDED, printer=job_printer,
        source_name="part.stl", source_key=key, source_bytes=10, artifacts={"gcode": key},
        report={"parts": [{"offset_mm": [10, 10, 0], "size_mm": [20, 20, 10]}]},
    )  # fmt: skip
    JobStore(farm.redis).create(job)
    print_id: str = farm.call("POST", "/v1/prints", farm.user, json={"job_id": job.id, **request})["id"]
    return print_id


def test_three_agents_and_ten_prints_with_mixed_constraints(farm: Farm, tmp_path: Path) -> None:
    farm.start_api(PENTASLICE_LEASE_S="10")
    farm.make_user()
    write_gcode(tmp_path / "part.gcode", 120, layers=4)
    plain, plain_key = farm.make_printer("plain")
    petg, petg_key = farm.make_printer("petg")
    five, five_key = farm.make_printer("five")
    allowed: dict[str, set[str]] = {}

    def add(job_printer: str, printers: set[str], **request: object) -> None:
        allowed[queue(farm, tmp_path / "part.gcode", job_printer, **request)] = printers

    add("five-axis-ac", {five})  # sliced for the five-axis machine's 0.3 mm nozzle and table
    add("five-axis-ac", {five}, material="PLA")
    add("generic-3axis", {petg}, material="PETG")
    add("generic-3axis", {petg}, tags=["enclosed"])
    add("generic-3axis", {plain}, material="PLA")
    add("generic-3axis", {plain, petg})
    add("generic-3axis", {petg}, printer_id=petg)
    add("generic-3axis", {plain, petg}, priority=5)
    add("generic-3axis", {plain}, material="pla")
    waiting = queue(farm, tmp_path / "part.gcode", "generic-3axis", material="TPU")  # nobody has TPU loaded

    with contextlib.ExitStack() as stack:
        sims = [stack.enter_context(spawn_sim(*FAST_SIM, "--axes", axes)) for axes in ("3", "3", "5")]
        farm.start_agent(plain, plain_key, sims[0].port, tmp_path / "a1")
        farm.start_agent(petg, petg_key, sims[1].port, tmp_path / "a2", "--material", "PETG", "--tag", "enclosed")
        farm.start_agent(five, five_key, sims[2].port, tmp_path / "a3", "--kinematics", "xyzac-trt",
                         "--nozzle", "0.3")  # fmt: skip

        def all_done() -> bool:
            # a person clears each bed as a print comes off it
            for printer in farm.call("GET", "/v1/printers", farm.user):
                if printer["state"] == "needs_bed_clear":
                    farm.call("POST", f"/v1/printers/{printer['id']}/clear", farm.user)
            states = {pid: farm.print_record(pid)["state"] for pid in allowed}
            assert "failed" not in states.values() and "interrupted" not in states.values(), states
            return all(state == "done" for state in states.values())

        wait_until(all_done, 120, "the nine matchable prints to be done", 0.2)
    for print_id, printers in allowed.items():
        record = farm.print_record(print_id)
        assert record["printer_id"] in printers, (record["constraints"], record["printer_id"], printers)
    assert farm.print_record(waiting)["state"] == "queued"
