"""Which queued print goes to which idle printer: pure, so the rules are table-tested.

Order: higher priority first; within a priority, fair across users (the user with the fewest prints
already on printers, counting the ones matched in this pass, goes next), then oldest first. Each
print takes the least capable idle printer that satisfies it, so a five-axis machine is not spent on
a job a 3-axis one can do while five-axis work waits.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from pentaslice_contracts.farm import PrintConstraints, PrinterCapabilities, PrinterRecord, PrintRecord

NOZZLE_TOLERANCE_MM = 0.011


@dataclass(frozen=True)
class Match:
    print_id: str
    printer_id: str


def unmet(constraints: PrintConstraints, caps: PrinterCapabilities) -> list[str]:
    """What the printer lacks for the print, in words (empty: it can take it)."""
    missing: list[str] = []
    if constraints.kinematics == "xyzac-trt" and caps.kinematics != "xyzac-trt":
        missing.append("a five-axis (xyzac-trt) machine")
    if constraints.min_build_volume_mm is not None:
        short = [
            f"{axis} {need:g} mm"
            for axis, need, have in zip("XYZ", constraints.min_build_volume_mm, caps.build_volume_mm, strict=True)
            if have + 1e-6 < need
        ]
        if short:
            missing.append("a build volume of " + ", ".join(short))
    if constraints.material is not None and (caps.material or "").casefold() != constraints.material.casefold():
        missing.append(f"{constraints.material} loaded")
    if (
        constraints.nozzle_diameter_mm is not None
        and abs(caps.nozzle_diameter_mm - constraints.nozzle_diameter_mm) > NOZZLE_TOLERANCE_MM
    ):
        missing.append(f"a {constraints.nozzle_diameter_mm:g} mm nozzle")
    lacking_tags = sorted(set(constraints.tags) - set(caps.tags))
    if lacking_tags:
        missing.append("tags " + ", ".join(lacking_tags))
    return missing


def fits(print_: PrintRecord, printer: PrinterRecord) -> bool:
    if print_.requested_printer is not None and print_.requested_printer != printer.id:
        return False
    caps = effective_capabilities(printer)
    return caps is not None and not unmet(print_.constraints, caps)


def effective_capabilities(printer: PrinterRecord) -> PrinterCapabilities | None:
    """The agent's capabilities with the printer's admin-given tags added."""
    if printer.capabilities is None:
        return None
    if not printer.tags:
        return printer.capabilities
    return printer.capabilities.model_copy(update={"tags": sorted({*printer.capabilities.tags, *printer.tags})})


def _spare(printer: PrinterRecord) -> tuple[int, float, int, str]:
    """How much capability a printer would waste on a print: smaller is spent first."""
    caps = effective_capabilities(printer)
    assert caps is not None
    x, y, z = caps.build_volume_mm
    return (int(caps.kinematics == "xyzac-trt"), x * y * z, len(caps.tags), printer.id)


def match(
    queued: Sequence[PrintRecord], idle_printers: Sequence[PrinterRecord], active: Iterable[PrintRecord]
) -> list[Match]:
    """Pairs for this pass. ``active``: prints holding printers now (they count towards fairness)."""
    on_printers: dict[str, int] = defaultdict(int)
    for record in active:
        on_printers[record.owner] += 1
    free = sorted((p for p in idle_printers if p.capabilities is not None), key=_spare)
    waiting = sorted(queued, key=lambda p: (-p.priority, p.created_at, p.id))
    matches: list[Match] = []
    while waiting and free:
        top = waiting[0].priority
        same_priority = [p for p in waiting if p.priority == top]
        firsts: dict[str, PrintRecord] = {}
        for p in same_priority:
            firsts.setdefault(p.owner, p)
        # Fairness first: each owner's oldest print, the owner with the fewest prints out first; then
        # the later prints of those owners, oldest first, in case only they fit a free printer.
        fair = sorted(firsts.values(), key=lambda p: (on_printers[p.owner], p.created_at, p.id))
        first_ids = {p.id for p in fair}
        candidates = fair + [p for p in same_priority if p.id not in first_ids]
        pair = next(((c, printer) for c in candidates for printer in free if fits(c, printer)), None)
        if pair is None:
            waiting = [p for p in waiting if p.priority != top]  # nothing of this priority fits now
            continue
        candidate, printer = pair
        matches.append(Match(candidate.id, printer.id))
        free.remove(printer)
        waiting.remove(candidate)
        on_printers[candidate.owner] += 1
    return matches
