"""The matching rules of the farm scheduler, table-tested (pure: no Redis, no API)."""

from __future__ import annotations

from datetime import datetime, timedelta

import pytest

from pentaslice_api.farm_match import match, unmet
from pentaslice_contracts.farm import (
    PrintConstraints,
    PrinterCapabilities,
    PrinterRecord,
    PrinterState,
    PrintRecord,
    PrintState,
)

T0 = datetime(2026, 1, 1)
XYZ = PrinterCapabilities(kinematics="xyz", build_volume_mm=(200, 200, 200), material="PLA")
BIG = PrinterCapabilities(kinematics="xyz", build_volume_mm=(300, 300, 300), material="PLA")
FIVE = PrinterCapabilities(kinematics="xyzac-trt", build_volume_mm=(200, 200, 200), material="PLA")


def printer(pid: str, caps: PrinterCapabilities, tags: tuple[str, ...] = ()) -> PrinterRecord:
    return PrinterRecord(id=pid, name=pid, capabilities=caps, tags=list(tags), state=PrinterState.IDLE)


def job(pid: str, owner: str = "u", minute: int = 0, priority: int = 0, printer_id: str | None = None,
        **constraints: object) -> PrintRecord:  # fmt: skip
    return PrintRecord(
        id=pid,
        owner=owner,
        job_id="j" + pid,
        name="part.stl",
        constraints=PrintConstraints.model_validate(constraints),
        priority=priority,
        requested_printer=printer_id,
        state=PrintState.QUEUED,
        gcode_key="k",
        gcode_sha256="k",
        gcode_bytes=1,
        created_at=T0 + timedelta(minutes=minute),
    )


@pytest.mark.parametrize(
    ("constraints", "caps", "missing"),
    [
        ({}, XYZ, []),
        ({"kinematics": "xyzac-trt"}, XYZ, ["a five-axis (xyzac-trt) machine"]),
        ({"kinematics": "xyz"}, FIVE, []),  # a five-axis table at A = C = 0 prints 3-axis G-code
        ({"min_build_volume_mm": (250, 100, 100)}, XYZ, ["a build volume of X 250 mm"]),
        ({"material": "petg"}, XYZ, ["petg loaded"]),
        ({"material": "pla"}, XYZ, []),
        ({"nozzle_diameter_mm": 0.6}, XYZ, ["a 0.6 mm nozzle"]),
        ({"tags": ["enclosed", "ams"]}, XYZ, ["tags ams, enclosed"]),
    ],
)
def test_unmet_names_what_is_missing(
    constraints: dict[str, object], caps: PrinterCapabilities, missing: list[str]
) -> None:
    assert unmet(PrintConstraints.model_validate(constraints), caps) == missing


def test_higher_priority_first_then_oldest() -> None:
    queued = [job("old", minute=0), job("urgent", minute=5, priority=10), job("new", minute=3)]
    pairs = match(queued, [printer("p1", XYZ)], [])
    assert [(m.print_id, m.printer_id) for m in pairs] == [("urgent", "p1")]
    pairs = match([queued[0], queued[2]], [printer("p1", XYZ)], [])
    assert [m.print_id for m in pairs] == ["old"]


def test_fair_across_users_within_a_priority() -> None:
    queued = [job(f"a{i}", owner="ann", minute=i) for i in range(4)] + [job("b0", owner="bob", minute=10)]
    pairs = match(queued, [printer("p1", XYZ), printer("p2", XYZ)], [])
    assert {m.print_id for m in pairs} == {"a0", "b0"}
    # ann already has a print out: bob goes first even though ann's print is older
    pairs = match(queued, [printer("p1", XYZ)], [job("running", owner="ann")])
    assert [m.print_id for m in pairs] == ["b0"]


def test_least_capable_printer_is_spent_first() -> None:
    pairs = match([job("plain")], [printer("five", FIVE), printer("big", BIG), printer("small", XYZ)], [])
    assert [m.printer_id for m in pairs] == ["small"]
    queued = [job("plain"), job("fiveaxis", minute=1, kinematics="xyzac-trt")]
    pairs = match(queued, [printer("five", FIVE), printer("small", XYZ)], [])
    assert {(m.print_id, m.printer_id) for m in pairs} == {("plain", "small"), ("fiveaxis", "five")}


def test_a_print_nobody_can_take_does_not_block_the_queue() -> None:
    queued = [job("tpu", material="TPU", priority=5), job("pla", minute=1)]
    pairs = match(queued, [printer("p1", XYZ)], [])
    assert [m.print_id for m in pairs] == ["pla"]


def test_requested_printer_and_admin_tags() -> None:
    queued = [job("mine", printer_id="p2"), job("tagged", minute=1, tags=["enclosed"])]
    printers = [printer("p1", XYZ), printer("p2", XYZ), printer("p3", XYZ, tags=("enclosed",))]
    pairs = {(m.print_id, m.printer_id) for m in match(queued, printers, [])}
    assert pairs == {("mine", "p2"), ("tagged", "p3")}


def test_printer_without_capabilities_gets_nothing() -> None:
    bare = PrinterRecord(id="p", name="p", state=PrinterState.IDLE)
    assert match([job("x")], [bare], []) == []
