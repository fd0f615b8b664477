"""The only place where the stage order is written: ingest -> orient -> support -> slice -> path -> gcode.

Stages run in one process (``slice_model``, the CLI) or one at a time from artifacts
(``run_stage``, the worker): both walk the same table, so the order cannot drift apart.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pentaslice import __version__, artifacts
from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.layers import LayerStack
from pentaslice.stages.gcode import GcodeProgram, write_gcode
from pentaslice.stages.load import LoadedModel, ModelSource, load_parts
from pentaslice.stages.orient import orient_parts
from pentaslice.stages.paths import plan_paths
from pentaslice.stages.slicing import slice_layers
from pentaslice.stages.supports import plan_supports
from pentaslice.supports import SupportPlan
from pentaslice.toolpaths import Extrusion, Role, Toolpaths, bead_area_mm2
from pentaslice_contracts import PrinterProfile, Settings, SettingsError

StageProgress = Callable[[str, float], None]
"""Called with (stage name, fraction 0..1 of that stage)."""
Progress = Callable[[float], None]


@dataclass(frozen=True)
class Job:
    """What every stage may read: the settings, the printer and the tolerance."""

    settings: Settings
    profile: PrinterProfile
    tol: Tolerance = DEFAULT_TOLERANCE


@dataclass(frozen=True)
class Stage:
    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    run: Callable[[Job, Mapping[str, Any], Progress | None], dict[str, Any]]


def _ingest(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    return {"parts": load_parts(values["sources"], job.settings.load, job.tol)}


def _orient(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    s = job.settings
    oriented = orient_parts(
        values["parts"],
        s.orient,
        s.load.arrange_spacing_mm,
        job.profile,
        s.slice.layer_height_mm,
        s.support.overhang_angle_deg,
        first_layer_mm=s.slice.first_layer_height_mm,
        supported=s.support.mode != "none",
    )
    return {"model": oriented.model, "orientation": list(oriented.orientation)}


def _support(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    return {"supports": plan_supports(values["model"].mesh, job.settings.support, job.settings.slice.layer_height_mm)}


def _slice(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    s = job.settings
    stack = slice_layers(values["model"].mesh, s.slice, job.tol, progress, values["supports"], s.support)
    return {"layers": stack}


def _path(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    return {"toolpaths": plan_paths(values["layers"], job.settings.path, job.tol, progress, job.settings.support)}


def _gcode(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    header = settings_header(job.settings, job.profile)
    program = write_gcode(values["toolpaths"], job.settings.gcode, job.profile, header, progress)
    return {"gcode": program, "estimate": _estimate_dict(program, _support_filament_mm(values["toolpaths"], job))}


PLANAR_STAGES: tuple[Stage, ...] = (
    Stage("ingest", ("sources",), ("parts",), _ingest),
    Stage("orient", ("parts",), ("model", "orientation"), _orient),
    Stage("support", ("model",), ("supports",), _support),
    Stage("slice", ("model", "supports"), ("layers",), _slice),
    Stage("path", ("layers",), ("toolpaths",), _path),
    Stage("gcode", ("toolpaths",), ("gcode", "estimate"), _gcode),
)
MODES: dict[str, tuple[Stage, ...]] = {"planar": PLANAR_STAGES}
REPORT_INPUTS = ("model", "orientation", "supports", "layers", "toolpaths", "estimate")
"""The stored artifacts the job report is built from."""


def stages_for(mode: str) -> tuple[Stage, ...]:
    if mode not in MODES:
        raise SettingsError(f"mode '{mode}' is not available; available modes: {', '.join(MODES)}")
    return MODES[mode]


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


def _run_in_process(
    stages: Sequence[Stage],
    job: Job,
    values: dict[str, Any],
    progress: StageProgress | None,
    keep: Iterable[str] = (),
) -> dict[str, float]:
    """Run ``stages`` in order on ``values``; a value no later stage reads and not in ``keep`` is
    dropped as soon as it is used (the file bytes after ingest, the unplaced parts after orient)."""
    seconds: dict[str, float] = {}
    kept = set(keep)
    for n, stage in enumerate(stages):
        start = time.perf_counter()
        report: Progress | None = None
        if progress is not None:
            progress(stage.name, 0.0)
            report = (lambda name: lambda f: progress(name, f))(stage.name)
        values.update(stage.run(job, values, report))
        later = kept.union(*(s.inputs for s in stages[n + 1 :]))
        for used in stage.inputs:
            if used not in later:
                values.pop(used, None)
        seconds[stage.name] = round(time.perf_counter() - start, 4)
        if progress is not None:
            progress(stage.name, 1.0)
    return seconds


def slice_to_layers(
    sources: Iterable[ModelSource],
    settings: Settings,
    profile: PrinterProfile,
    progress: StageProgress | None = None,
    tol: Tolerance = DEFAULT_TOLERANCE,
) -> LayersResult:
    """Load and slice: the contours of every layer (for layer exports).

    ``sources`` may be an iterator that reads each file when asked (as the CLI passes): nothing here
    keeps a reference to it past loading, so the file bytes go as soon as the model is loaded.
    """
    values: dict[str, Any] = {"sources": sources}
    stages = [s for s in PLANAR_STAGES if s.name in ("ingest", "orient", "support", "slice")]
    seconds = _run_in_process(stages, Job(settings, profile, tol), values, progress, keep=("model",))
    return LayersResult(values["model"], values["layers"], seconds)


def slice_model(
    sources: Iterable[ModelSource],
    settings: Settings,
    profile: PrinterProfile,
    progress: StageProgress | None = None,
    tol: Tolerance = DEFAULT_TOLERANCE,
) -> SliceResult:
    """The whole planar pipeline in this process, from model files to G-code and a report (``sources`` as above)."""
    values: dict[str, Any] = {"sources": sources}
    seconds = _run_in_process(PLANAR_STAGES, Job(settings, profile, tol), values, progress, keep=REPORT_INPUTS)
    report = _report(values, values["estimate"], seconds)
    return SliceResult(values["model"], values["layers"], values["toolpaths"], values["gcode"], report)


# Artifact codecs: how each stage value is stored between processes.
def _encode_json(value: Any) -> bytes:
    return json.dumps(value).encode()


_ENCODE: dict[str, Callable[[Any], bytes]] = {
    "parts": artifacts.encode_parts,
    "model": artifacts.encode_model,
    "orientation": _encode_json,
    "supports": artifacts.encode_supports,
    "layers": artifacts.encode_layers,
    "toolpaths": artifacts.encode_toolpaths,
    "gcode": lambda program: program.text.encode(),
    "estimate": _encode_json,
}
_DECODE: dict[str, Callable[[bytes], Any]] = {
    "parts": artifacts.decode_parts,
    "model": artifacts.decode_model,
    "orientation": json.loads,
    "supports": artifacts.decode_supports,
    "layers": artifacts.decode_layers,
    "toolpaths": artifacts.decode_toolpaths,
    "estimate": json.loads,
}


def run_stage(
    stage: Stage, job: Job, inputs: Mapping[str, bytes], source_name: str = "model", progress: Progress | None = None
) -> dict[str, bytes]:
    """Run one stage on stored artifacts (``name -> bytes``) and return its outputs as bytes."""
    values: dict[str, Any] = {}
    for name in stage.inputs:
        values[name] = [ModelSource(source_name, inputs[name])] if name == "sources" else _DECODE[name](inputs[name])
    outputs = stage.run(job, values, progress)
    return {name: _ENCODE[name](value) for name, value in outputs.items()}


def report_from_artifacts(artifact_bytes: Mapping[str, bytes], stage_seconds: Mapping[str, float]) -> dict[str, Any]:
    """The job report, from the stored artifacts named in ``REPORT_INPUTS``."""
    values = {name: _DECODE[name](artifact_bytes[name]) for name in REPORT_INPUTS}
    return _report(values, values["estimate"], dict(stage_seconds))


def settings_header(settings: Settings, profile: PrinterProfile) -> dict[str, object]:
    """Every setting used, flat ``group.option`` -> value, for the G-code header."""
    header: dict[str, object] = {"printer": profile.name, "pentaslice_version": __version__}
    for group, values in settings.model_dump().items():
        header.update({f"{group}.{key}": value for key, value in values.items()})
    return header


def _support_filament_mm(toolpaths: Toolpaths, job: Job) -> float:
    """Filament the support extrusions take, as the G-code writer meters it (bead volume / filament area)."""
    volume = sum(
        move.length_mm * bead_area_mm2(move.width_mm, move.height_mm)
        for plan in toolpaths.layers
        for move in plan.moves
        if isinstance(move, Extrusion) and move.role in (Role.SUPPORT, Role.SUPPORT_INTERFACE)
    )
    filament_area = float(np.pi) * (job.profile.filament_diameter_mm / 2.0) ** 2
    return volume * job.settings.gcode.extrusion_multiplier_ratio / filament_area


def _estimate_dict(gcode: GcodeProgram, support_filament_mm: float) -> dict[str, Any]:
    est = gcode.estimate
    return {
        "print_time_s": round(est.print_time_s, 1),
        "filament_mm": round(est.filament_mm, 1),
        "filament_mm3": round(est.filament_mm3, 1),
        "filament_g": round(est.filament_g, 2),
        "support_filament_mm": round(support_filament_mm, 1),
        "gcode_lines": gcode.lines,
    }


def _report(values: Mapping[str, Any], estimate: Mapping[str, Any], seconds: dict[str, float]) -> dict[str, Any]:
    model: LoadedModel = values["model"]
    stack: LayerStack = values["layers"]
    toolpaths: Toolpaths = values["toolpaths"]
    plan: SupportPlan = values["supports"]
    repairs = stack.repairs
    return {
        "pentaslice_version": __version__,
        "layers": len(stack.layers),
        "height_mm": round(stack.height_mm, 4),
        **estimate,
        "support_volume_mm3": round(plan.volume_mm3, 1),
        "support_contact_mm2": round(plan.contact_mm2, 1),
        "supports": {
            "style": plan.style,
            "volume_mm3": round(plan.volume_mm3, 1),
            "contact_mm2": round(plan.contact_mm2, 1),
            "bridged_mm2": round(plan.bridged_mm2, 1),
            "columns": len(plan.columns),
            "branches": len(plan.tree),
        },
        "orientation": values["orientation"],
        "stage_seconds": seconds,
        "parts": [
            {
                "name": p.name,
                "triangles": p.triangles,
                "offset_mm": p.offset_mm,
                "size_mm": p.size_mm,
                "rotation_deg": p.rotation_deg,
            }
            for p in model.parts
        ],
        "mesh_repairs": model.repairs.summary(),
        "section_repairs": {
            "joined_ends": repairs.joined_ends,
            "closed_gaps": repairs.closed_gaps,
            "wide_gaps": repairs.wide_gaps,
            "widest_gap_mm": round(repairs.widest_gap_mm, 3),
            "layers_repaired": repairs.layers_repaired,
        },
        "warnings": [*model.warnings, *plan.warnings, *stack.warnings, *toolpaths.warnings],
    }
