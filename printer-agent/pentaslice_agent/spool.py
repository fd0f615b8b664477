"""Each print's journal on disk, so no progress report and no outcome is lost to an API outage or a restart.

One append-only JSON-lines file per print (``<state dir>/prints/<print id>.jsonl``), one record a
line: ``{"t": kind, "v": value}`` with kind assignment, report, checkpoint, ack, abandon or outcome.
Reports are written and flushed at once (a killed agent loses nothing the kernel has) and fsync'd in
batches by ``sync`` (before they are sent, so a sequence number the API has seen is on disk). A
crash can leave a torn last line: it is ignored, and cut off before the next append. Sequence
numbers continue from the highest one in the file, so they keep increasing per print across
restarts; the API drops any report it already has, so sending one twice is harmless and
acknowledgements need no fsync.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from pydantic import ValidationError

from pentaslice_contracts.farm import (
    Assignment,
    Checkpoint,
    PrintOutcome,
    PrintProgress,
    ProgressReport,
    Reason,
)
from pentaslice_contracts.jobs import utcnow

log = logging.getLogger("pentaslice_agent")

SPOOL_DIR = "prints"
OutcomeState = Literal["done", "failed", "canceled", "interrupted"]


class SpoolError(Exception):
    """A journal that cannot be used (unreadable, or without its assignment)."""


def _fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class PrintSpool:
    """The journal of one print. Used by one thread at a time (the daemon's reporter)."""

    def __init__(self, path: Path, assignment: Assignment) -> None:
        self.path = path
        self.assignment = assignment
        self.last_seq = 0
        self.acked_seq = 0
        self.last_progress: PrintProgress | None = None
        self.checkpoint: Checkpoint | None = None
        self.outcome: PrintOutcome | None = None
        self._pending: list[ProgressReport] = []
        self._file = path.open("ab")
        self._unsynced = False

    # --- opening -----------------------------------------------------------------------------------

    @classmethod
    def create(cls, directory: Path, assignment: Assignment) -> PrintSpool:
        """The journal of ``assignment``'s print; an older journal of the same print is continued."""
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / f"{assignment.print_id}.jsonl"
        spool = cls.load(path) if path.exists() else None
        if spool is None:
            spool = cls(path, assignment)
            _fsync_directory(directory)
        # A new lease of the print is a new attempt: what the old one did not deliver cannot go under it.
        spool.assignment = assignment
        spool.outcome = None
        spool._pending = []
        spool._append("assignment", assignment.model_dump(mode="json"))
        spool.sync()
        return spool

    @classmethod
    def load(cls, path: Path) -> PrintSpool | None:
        """Replay a journal; None when it holds no assignment (created, then the agent died)."""
        try:
            data = path.read_bytes()
        except OSError as error:
            raise SpoolError(f"cannot read the print journal {path}: {error}") from None
        records, good_end = _parse_records(data, path)
        if good_end < len(data):
            log.warning("print journal %s: ignoring %d bytes of a torn last record", path, len(data) - good_end)
            with path.open("r+b") as torn:
                torn.truncate(good_end)
        first = next((value for kind, value in records if kind == "assignment"), None)
        if first is None:
            return None
        try:
            spool = cls(path, Assignment.model_validate(first))
        except ValidationError as error:
            why = error.errors()[0]["msg"]
            raise SpoolError(f"print journal {path}: its assignment is unreadable: {why}") from None
        for kind, value in records:
            try:
                spool._replay(kind, value)
            except (TypeError, ValueError) as error:  # pydantic.ValidationError is a ValueError
                log.warning("print journal %s: skipping a bad %s record: %s", path, kind, error)
        return spool

    def _replay(self, kind: str, value: Any) -> None:
        if kind == "assignment":  # a new lease starts a new attempt (see ``create``)
            self.assignment = Assignment.model_validate(value)
            self.outcome = None
            self._pending = []
        elif kind == "report":
            report = ProgressReport.model_validate(value)
            self.last_seq = max(self.last_seq, report.seq)
            self.last_progress = report.progress
            self._pending.append(report)
        elif kind == "checkpoint":
            self.checkpoint = Checkpoint.model_validate(value)
        elif kind == "outcome":
            self.outcome = PrintOutcome.model_validate(value)
            self.last_seq = max(self.last_seq, self.outcome.seq)
        elif kind == "ack":
            self._acked(int(value))
        elif kind == "abandon":
            self._abandoned(int(value))

    # --- writing -----------------------------------------------------------------------------------

    def _append(self, kind: str, value: Any) -> None:
        line = json.dumps({"t": kind, "v": value}, separators=(",", ":")) + "\n"
        self._file.write(line.encode())
        self._file.flush()
        self._unsynced = True

    def sync(self) -> None:
        """fsync what was appended since the last call (one fsync for a batch of reports)."""
        if self._unsynced:
            os.fsync(self._file.fileno())
            self._unsynced = False

    def add_report(
        self, progress: PrintProgress, state: Literal["printing", "paused"] = "printing", at: datetime | None = None
    ) -> ProgressReport:
        report = ProgressReport(seq=self.last_seq + 1, at=at or utcnow(), state=state, progress=progress)
        self._append("report", report.model_dump(mode="json"))
        self.last_seq = report.seq
        self.last_progress = progress
        self._pending.append(report)
        return report

    def add_checkpoint(self, checkpoint: Checkpoint) -> None:
        self._append("checkpoint", checkpoint.model_dump(mode="json"))
        self.checkpoint = checkpoint

    def set_outcome(
        self,
        state: OutcomeState,
        reason: Reason | None = None,
        checkpoint: Checkpoint | None = None,
        progress: PrintProgress | None = None,
    ) -> PrintOutcome:
        """Record how the print ended (after every report: its seq is the next one), fsync'd at once."""
        outcome = PrintOutcome(
            lease_id=self.assignment.lease_id,
            seq=self.last_seq + 1,
            state=state,
            reason=reason,
            checkpoint=checkpoint or self.checkpoint,
            progress=progress or self.last_progress,
        )
        self._append("outcome", outcome.model_dump(mode="json"))
        self.sync()
        self.last_seq = outcome.seq
        self.outcome = outcome
        return outcome

    def interrupt_if_unfinished(self, reason: Reason) -> None:
        """After a restart: a print without an outcome was cut off; it is never resumed, only reported.

        Its unsent reports are abandoned: they would renew the lease of (or revive) a print that no
        longer runs. The outcome carries the last progress and the checkpoint instead.
        """
        if self.outcome is not None:
            return
        checkpoint = self.checkpoint
        if checkpoint is None and self.last_progress is not None:
            checkpoint = Checkpoint(line=self.last_progress.line, layer=self.last_progress.layer)
        if self._pending:
            self._append("abandon", self.last_seq)
            self._abandoned(self.last_seq)
        self.set_outcome("interrupted", reason, checkpoint)

    # --- delivery ----------------------------------------------------------------------------------

    def pending_reports(self, limit: int) -> list[ProgressReport]:
        """The oldest ``limit`` reports the API has not acknowledged, in order."""
        return self._pending[:limit]

    def ack(self, last_seq: int) -> None:
        """The API holds every report up to ``last_seq``."""
        if last_seq > self.acked_seq:
            self._append("ack", last_seq)
            self._acked(last_seq)

    def _acked(self, last_seq: int) -> None:
        self.acked_seq = max(self.acked_seq, last_seq)
        # The API may know higher seqs than this journal (it was lost): new reports must go above them.
        self.last_seq = max(self.last_seq, self.acked_seq)
        self._pending = [report for report in self._pending if report.seq > self.acked_seq]

    def _abandoned(self, last_seq: int) -> None:
        self._pending = [report for report in self._pending if report.seq > last_seq]

    def renumber_outcome(self) -> PrintOutcome | None:
        """The outcome again after the API said it holds seqs beyond it (so it would drop it as old)."""
        if self.outcome is not None and self.outcome.seq <= self.acked_seq:
            outcome = self.outcome.model_copy(update={"seq": self.acked_seq + 1})
            self._append("outcome", outcome.model_dump(mode="json"))
            self.sync()
            self.last_seq = outcome.seq
            self.outcome = outcome
        return self.outcome

    def close(self) -> None:
        self._file.close()

    def remove(self) -> None:
        """The outcome was delivered (or can never be): the journal has nothing left to say."""
        self.close()
        self.path.unlink(missing_ok=True)


def _parse_records(data: bytes, path: Path) -> tuple[list[tuple[str, Any]], int]:
    """The well-formed records and the byte offset after the last one; bad records at the end are torn."""
    records: list[tuple[str, Any]] = []
    offset = good_end = 0
    for raw in data.split(b"\n")[:-1]:  # what follows the last newline was never completely written
        offset += len(raw) + 1
        try:
            record = json.loads(raw)
            kind, value = record["t"], record["v"]
        except (ValueError, TypeError, KeyError):
            log.warning("print journal %s: skipping an unreadable record at byte %d", path, offset - len(raw) - 1)
            continue
        records.append((str(kind), value))
        good_end = offset
    return records, good_end


def open_spools(directory: Path, on_error: Callable[[Path, Exception], None] | None = None) -> list[PrintSpool]:
    """Every journal left in ``directory`` (by an earlier run), oldest first; empty ones are removed."""
    if not directory.is_dir():
        return []
    spools = []
    for path in sorted(directory.glob("*.jsonl"), key=lambda p: p.stat().st_mtime):
        try:
            spool = PrintSpool.load(path)
        except SpoolError as error:
            if on_error is None:
                raise
            on_error(path, error)
            continue
        if spool is None:
            path.unlink()
        else:
            spools.append(spool)
    return spools
