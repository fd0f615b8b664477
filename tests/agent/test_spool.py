"""The print journal: what survives a crash (torn last line, any cut point), seq continuity, delivery state."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from pentaslice_agent.spool import PrintSpool, SpoolError, open_spools
from pentaslice_contracts.farm import Assignment, Checkpoint, PrintProgress, Reason


def assignment(print_id: str = "pr_1", lease_id: str = "ls_1") -> Assignment:
    return Assignment(
        print_id=print_id,
        job_id="job_1",
        name="part.stl",
        lease_id=lease_id,
        lease_expires_at=datetime.now(UTC) + timedelta(seconds=30),
        lease_s=30.0,
        gcode_sha256="ab" * 32,
        gcode_bytes=1234,
        gcode_path=f"/v1/printers/p1/agent/prints/{print_id}/gcode",
    )


def progress(line: int, layer: int = 0) -> PrintProgress:
    return PrintProgress(line=line, lines_total=1000, percent=line / 10, layer=layer, layers_total=20)


def test_reports_are_numbered_from_one_and_survive_a_reopen(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    seqs = [spool.add_report(progress(n)).seq for n in (10, 20, 30)]
    spool.sync()
    spool.close()
    assert seqs == [1, 2, 3]

    again = PrintSpool.load(tmp_path / "pr_1.jsonl")
    assert again is not None
    assert [r.seq for r in again.pending_reports(100)] == [1, 2, 3]
    assert [r.progress.line for r in again.pending_reports(100)] == [10, 20, 30]
    assert again.add_report(progress(40)).seq == 4  # the numbering goes on across restarts
    assert (again.assignment.print_id, again.assignment.lease_id) == ("pr_1", "ls_1")


def test_acknowledged_reports_are_not_pending_after_a_reopen(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    for n in range(1, 6):
        spool.add_report(progress(n))
    spool.ack(3)
    assert [r.seq for r in spool.pending_reports(100)] == [4, 5]
    assert [r.seq for r in spool.pending_reports(1)] == [4]
    spool.close()

    again = PrintSpool.load(spool.path)
    assert again is not None
    assert again.acked_seq == 3
    assert [r.seq for r in again.pending_reports(100)] == [4, 5]


def test_an_ack_beyond_the_journal_lifts_the_numbering_above_it(tmp_path: Path) -> None:
    # The API holds seqs this journal never had (the state dir was lost): new ones must go above them.
    spool = PrintSpool.create(tmp_path, assignment())
    spool.add_report(progress(1))
    spool.ack(40)
    assert spool.pending_reports(10) == []
    assert spool.add_report(progress(2)).seq == 41


def test_every_cut_point_of_the_last_record_keeps_all_earlier_records(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    for n in range(1, 4):
        spool.add_report(progress(n))
    spool.close()
    whole = spool.path.read_bytes()
    last_start = whole.rstrip(b"\n").rfind(b"\n") + 1
    for cut in range(last_start, len(whole)):  # a crash anywhere inside the write of report 3
        spool.path.write_bytes(whole[:cut])
        again = PrintSpool.load(spool.path)
        assert again is not None
        assert [r.seq for r in again.pending_reports(10)] == [1, 2], cut
        assert spool.path.read_bytes() == whole[:last_start], "the torn record is cut off"
        assert again.add_report(progress(9)).seq == 3
        again.close()
        reread = PrintSpool.load(spool.path)
        assert reread is not None
        assert [r.progress.line for r in reread.pending_reports(10)] == [1, 2, 9]
        reread.close()


def test_zero_filled_tail_after_a_power_cut_is_dropped(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    spool.add_report(progress(1))
    spool.close()
    with spool.path.open("ab") as tail:
        tail.write(b"\0" * 300 + b"\n" + b"\0" * 40)
    again = PrintSpool.load(spool.path)
    assert again is not None
    assert [r.seq for r in again.pending_reports(10)] == [1]
    assert again.add_report(progress(2)).seq == 2
    again.close()
    assert b"\0" not in spool.path.read_bytes()


def test_a_bad_record_inside_the_journal_is_skipped_and_the_rest_kept(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    spool.add_report(progress(1))
    spool.close()
    with spool.path.open("ab") as out:
        out.write(b'{"t":"report","v":{"seq":"x"}}\n' + b"not json\n")
    with spool.path.open("ab") as out:
        report = {"seq": 2, "at": "2025-01-01T00:00:00Z", "state": "printing", "progress": {"line": 2}}
        out.write(json.dumps({"t": "report", "v": report}).encode() + b"\n")
    again = PrintSpool.load(spool.path)
    assert again is not None
    assert [r.seq for r in again.pending_reports(10)] == [1, 2]


def test_outcome_follows_the_last_report_and_survives_a_reopen(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    spool.add_report(progress(10, layer=2))
    spool.add_report(progress(20, layer=3))
    outcome = spool.set_outcome("done")
    assert outcome.seq == 3
    assert outcome.lease_id == "ls_1"
    assert outcome.progress == progress(20, layer=3)
    spool.close()

    again = PrintSpool.load(spool.path)
    assert again is not None
    assert again.outcome == outcome
    again.interrupt_if_unfinished(Reason(kind="agent_restart", detail="x"))
    assert again.outcome == outcome, "a finished print is not turned into an interrupted one"


def test_an_unfinished_print_is_interrupted_with_its_last_position(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    spool.add_report(progress(120, layer=4))
    spool.add_report(progress(130, layer=5))
    spool.close()

    again = PrintSpool.load(spool.path)
    assert again is not None and again.outcome is None
    again.interrupt_if_unfinished(Reason(kind="agent_restart", detail="restarted"))
    outcome = again.outcome
    assert outcome is not None
    assert (outcome.state, outcome.seq) == ("interrupted", 3)
    assert again.pending_reports(10) == [], "a print that no longer runs gets no more reports"
    assert outcome.reason == Reason(kind="agent_restart", detail="restarted")
    assert outcome.checkpoint is not None
    assert (outcome.checkpoint.line, outcome.checkpoint.layer) == (130, 5)


def test_a_journaled_checkpoint_wins_over_the_last_report(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    spool.add_report(progress(100, layer=3))
    spool.add_checkpoint(Checkpoint(line=104, layer=3, z_mm=0.8))
    spool.close()
    again = PrintSpool.load(spool.path)
    assert again is not None
    again.interrupt_if_unfinished(Reason(kind="agent_restart", detail="restarted"))
    assert again.outcome is not None and again.outcome.checkpoint is not None
    assert (again.outcome.checkpoint.line, again.outcome.checkpoint.z_mm) == (104, 0.8)


def test_renumbered_outcome_goes_above_what_the_api_holds(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    spool.add_report(progress(1))
    assert spool.set_outcome("canceled").seq == 2
    spool.ack(7)
    renumbered = spool.renumber_outcome()
    assert renumbered is not None and renumbered.seq == 8
    spool.close()
    again = PrintSpool.load(spool.path)
    assert again is not None and again.outcome is not None
    assert again.outcome.seq == 8


def test_a_new_lease_of_the_same_print_continues_the_numbering(tmp_path: Path) -> None:
    first = PrintSpool.create(tmp_path, assignment(lease_id="ls_1"))
    first.add_report(progress(5))
    first.add_report(progress(6))
    first.set_outcome("interrupted")
    first.close()

    second = PrintSpool.create(tmp_path, assignment(lease_id="ls_2"))
    assert second.assignment.lease_id == "ls_2"
    assert second.outcome is None
    assert second.pending_reports(10) == [], "the old lease's reports cannot go under the new one"
    assert second.add_report(progress(1)).seq == 4
    second.close()
    again = PrintSpool.load(second.path)
    assert again is not None
    assert again.assignment.lease_id == "ls_2" and again.outcome is None
    assert [r.seq for r in again.pending_reports(10)] == [4]


def test_open_spools_finds_the_journals_and_drops_empty_ones(tmp_path: Path) -> None:
    assert open_spools(tmp_path / "absent") == []
    for print_id in ("pr_a", "pr_b"):
        spool = PrintSpool.create(tmp_path, assignment(print_id))
        spool.add_report(progress(1))
        spool.close()
    (tmp_path / "pr_c.jsonl").write_bytes(b'{"t":"assign')  # created, then the agent died mid-write
    spools = open_spools(tmp_path)
    assert sorted(s.assignment.print_id for s in spools) == ["pr_a", "pr_b"]
    assert not (tmp_path / "pr_c.jsonl").exists()
    for spool in spools:
        spool.remove()
    assert list(tmp_path.glob("*.jsonl")) == []


def test_an_unreadable_assignment_is_reported_not_guessed(tmp_path: Path) -> None:
    (tmp_path / "pr_x.jsonl").write_text('{"t":"assignment","v":{"print_id":"pr_x"}}\n')
    with pytest.raises(SpoolError, match="assignment is unreadable"):
        open_spools(tmp_path)
    seen: list[Path] = []
    assert open_spools(tmp_path, lambda path, _error: seen.append(path)) == []
    assert seen == [tmp_path / "pr_x.jsonl"]


def test_abandoned_reports_stay_abandoned_after_a_reopen(tmp_path: Path) -> None:
    spool = PrintSpool.create(tmp_path, assignment())
    spool.add_report(progress(1))
    spool.add_report(progress(2))
    spool.ack(1)
    spool.close()
    again = PrintSpool.load(spool.path)
    assert again is not None and [r.seq for r in again.pending_reports(10)] == [2]
    again.interrupt_if_unfinished(Reason(kind="agent_restart", detail="restarted"))
    again.close()
    third = PrintSpool.load(spool.path)
    assert third is not None
    assert third.pending_reports(10) == []
    assert third.outcome is not None and third.outcome.seq == 3
    assert third.outcome.progress == progress(2)
