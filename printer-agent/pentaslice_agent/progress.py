"""A print's progress from where it stands: pure arithmetic on the program and the lines done."""

from __future__ import annotations

from collections.abc import Mapping

from pentaslice_agent.gcode import GcodeProgram
from pentaslice_contracts.farm import PrintProgress, Temperature


def progress_of(
    program: GcodeProgram, done: int, temperatures: Mapping[str, Temperature], active_s: float
) -> PrintProgress:
    """``done`` lines acknowledged after ``active_s`` seconds of printing (pauses not counted)."""
    total = len(program.lines)
    return PrintProgress(
        line=done,
        lines_total=total,
        percent=min(100.0, 100.0 * done / total) if total else 0.0,
        layer=min(program.layer_at(done), program.layers_total),
        layers_total=program.layers_total,
        temperatures=dict(temperatures),
        eta_s=eta_s(program, done, active_s),
    )


def eta_s(program: GcodeProgram, done: int, active_s: float) -> float | None:
    """Seconds left: the file's estimate for the part not printed yet, scaled by how the printed part
    compared with it; the printing pace alone when the file has no estimate; None before any pace."""
    total = len(program.lines)
    if not total:
        return None
    if done >= total:
        return 0.0
    fraction = done / total
    estimate = program.estimated_time_s
    if estimate:
        expected = estimate * fraction
        pace = active_s / expected if fraction >= 0.05 and expected > 0 and active_s > 0 else 1.0
        return max(0.0, estimate * (1.0 - fraction) * pace)
    if fraction >= 0.01 and active_s > 0:
        return active_s * (1.0 - fraction) / fraction
    return None
