"""The only place where the stage order is written: load -> slice -> plan paths -> G-code."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from pentaslice import __version__
from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.layers import LayerStack
from pentaslice.stages.gcode import GcodeProgram, write_gcode
from pentaslice.stages.load import LoadedModel, ModelSource, load_model
from pentaslice.stages.paths import plan_paths
from pentaslice.stages.slicing import slice_layers
from pentaslice.toolpaths import Toolpaths
from pentaslice_contracts import PrinterProfile, Settings

StageProgress = Callable[[str, float], None]
"""Called with (stage name, fraction 0..1 of that stage)."""


@dataclass
class _Clock:
    seconds: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def stage(self, name: str, progress: StageProgress | None) -> Iterator[Callable[[float], None] | None]:
        start = time.perf_counter()
        report = (lambda f: progress(name, f)) if progress is not None else None
        if progress is not None:
            progress(name, 0.0)
        yield report
        self.seconds[name] = round(time.perf_counter() - start, 4)
        if progress is not None:
            progress(name, 1.0)


@dataclass(frozen=True)
class LayersResult:
    model: LoadedModel
    stack: LayerStack
    stage_seconds: dict[str, float]


@dataclass(frozen=True)
class SliceResult:
    model: LoadedModel
    stack: LayerStack
    toolpaths: Toolpaths
    gcode: GcodeProgram
    report: dict[str, Any]


def slice_to_layers(
    sources: Sequence[ModelSource],
    settings: Settings,
    profile: PrinterProfile,
    progress: StageProgress | None = None,
    tol: Tolerance = DEFAULT_TOLERANCE,
) -> LayersResult:
    """Load and slice: the contours of every layer (for layer exports and later stages)."""
    clock = _Clock()
    with clock.stage("load", progress):
        model = load_model(sources, settings.load, profile, tol)
    with clock.stage("slice", progress) as report:
        stack = slice_layers(model.mesh, settings.slice, tol, report)
    return LayersResult(model, stack, clock.seconds)


def slice_model(
    sources: Sequence[ModelSource],
    settings: Settings,
    profile: PrinterProfile,
    progress: StageProgress | None = None,
    tol: Tolerance = DEFAULT_TOLERANCE,
) -> SliceResult:
    """The whole planar pipeline, from model files to G-code and a report."""
    layered = slice_to_layers(sources, settings, profile, progress, tol)
    clock = _Clock(dict(layered.stage_seconds))
    with clock.stage("path", progress) as report:
        toolpaths = plan_paths(layered.stack, settings.path, tol, report)
    with clock.stage("gcode", progress) as report:
        gcode = write_gcode(toolpaths, settings.gcode, profile, settings_header(settings, profile), report)
    warnings = [*layered.model.warnings, *layered.stack.warnings, *toolpaths.warnings]
    return SliceResult(layered.model, layered.stack, toolpaths, gcode, build_report(layered, gcode, clock, warnings))


def settings_header(settings: Settings, profile: PrinterProfile) -> dict[str, object]:
    """Every setting used, flat ``group.option`` -> value, for the G-code header."""
    header: dict[str, object] = {"printer": profile.name, "pentaslice_version": __version__}
    for group, values in settings.model_dump().items():
        header.update({f"{group}.{key}": value for key, value in values.items()})
    return header


def build_report(layered: LayersResult, gcode: GcodeProgram, clock: _Clock, warnings: list[str]) -> dict[str, Any]:
    est = gcode.estimate
    repairs = layered.stack.repairs
    return {
        "pentaslice_version": __version__,
        "layers": len(layered.stack.layers),
        "height_mm": round(layered.stack.height_mm, 4),
        "print_time_s": round(est.print_time_s, 1),
        "filament_mm": round(est.filament_mm, 1),
        "filament_mm3": round(est.filament_mm3, 1),
        "filament_g": round(est.filament_g, 2),
        "gcode_lines": gcode.lines,
        "stage_seconds": clock.seconds,
        "parts": [
            {"name": p.name, "triangles": p.triangles, "offset_mm": p.offset_mm, "size_mm": p.size_mm}
            for p in layered.model.parts
        ],
        "mesh_repairs": layered.model.repairs.summary(),
        "section_repairs": {
            "joined_ends": repairs.joined_ends,
            "closed_gaps": repairs.closed_gaps,
            "wide_gaps": repairs.wide_gaps,
            "widest_gap_mm": round(repairs.widest_gap_mm, 3),
            "layers_repaired": repairs.layers_repaired,
        },
        "warnings": warnings,
    }
