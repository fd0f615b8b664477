"""The only place where the stage order is written: ingest -> slice -> path -> gcode.

Stages run in one process (``slice_model``, the CLI) or one at a time from artifacts
(``run_stage``, the worker): both walk the same table, so the order cannot drift apart.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pentaslice import __version__, artifacts
from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.layers import LayerStack
from pentaslice.stages.gcode import GcodeProgram, write_gcode
from pentaslice.stages.load import LoadedModel, ModelSource, load_model
from pentaslice.stages.paths import plan_paths
from pentaslice.stages.slicing import slice_layers
from pentaslice.toolpaths import Toolpaths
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
    return {"model": load_model(values["sources"], job.settings.load, job.profile, job.tol)}


def _slice(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    return {"layers": slice_layers(values["model"].mesh, job.settings.slice, job.tol, progress)}


def _path(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    return {"toolpaths": plan_paths(values["layers"], job.settings.path, job.tol, progress)}


def _gcode(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    header = settings_header(job.settings, job.profile)
    return {"gcode": write_gcode(values["toolpaths"], job.settings.gcode, job.profile, header, progress)}


PLANAR_STAGES: tuple[Stage, ...] = (
    Stage("ingest", ("sources",), ("model",), _ingest),
    Stage("slice", ("model",), ("layers",), _slice),
    Stage("path", ("layers",), ("toolpaths",), _path),
    Stage("gcode", ("toolpaths",), ("gcode",), _gcode),
)
MODES: dict[str, tuple[Stage, ...]] = {"planar": PLANAR_STAGES}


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
    stages: Sequence[Stage], job: Job, values: dict[str, Any], progress: StageProgress | None
) -> dict[str, float]:
    seconds: dict[str, float] = {}
    for stage in stages:
        start = time.perf_counter()
        report: Progress | None = None
        if progress is not None:
            progress(stage.name, 0.0)
            report = (lambda name: lambda f: progress(name, f))(stage.name)
        values.update(stage.run(job, values, report))
        if stage.name == "ingest":
            values.pop("sources")  # the file bytes are not needed past loading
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
    stages = [s for s in PLANAR_STAGES if s.name in ("ingest", "slice")]
    seconds = _run_in_process(stages, Job(settings, profile, tol), values, progress)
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
    seconds = _run_in_process(PLANAR_STAGES, Job(settings, profile, tol), values, progress)
    report = build_report(values["model"], values["layers"], values["toolpaths"], values["gcode"], seconds)
    return SliceResult(values["model"], values["layers"], values["toolpaths"], values["gcode"], report)


# Artifact codecs: how each stage value is stored between processes.
_ENCODE: dict[str, Callable[[Any], bytes]] = {
    "model": artifacts.encode_model,
    "layers": artifacts.encode_layers,
    "toolpaths": artifacts.encode_toolpaths,
    "gcode": lambda program: program.text.encode(),
}
_DECODE: dict[str, Callable[[bytes], Any]] = {
    "model": artifacts.decode_model,
    "layers": artifacts.decode_layers,
    "toolpaths": artifacts.decode_toolpaths,
}


def run_stage(
    stage: Stage, job: Job, inputs: Mapping[str, bytes], source_name: str = "model", progress: Progress | None = None
) -> dict[str, bytes]:
    """Run one stage on stored artifacts (``name -> bytes``) and return its outputs as bytes."""
    values: dict[str, Any] = {}
    for name in stage.inputs:
        values[name] = [ModelSource(source_name, inputs[name])] if name == "sources" else _DECODE[name](inputs[name])
    outputs = stage.run(job, values, progress)
    encoded = {name: _ENCODE[name](value) for name, value in outputs.items()}
    if "gcode" in outputs:
        # the estimate travels with the G-code: the report is built from it and earlier artifacts
        encoded["estimate"] = json.dumps(_estimate_dict(outputs["gcode"])).encode()
    return encoded


def report_from_artifacts(artifact_bytes: Mapping[str, bytes], stage_seconds: Mapping[str, float]) -> dict[str, Any]:
    """The job report, from the stored model, layers, toolpaths and G-code estimate."""
    model = artifacts.decode_model(artifact_bytes["model"])
    stack = artifacts.decode_layers(artifact_bytes["layers"])
    toolpaths = artifacts.decode_toolpaths(artifact_bytes["toolpaths"])
    estimate = json.loads(artifact_bytes["estimate"])
    return _report(model, stack, toolpaths, estimate, dict(stage_seconds))


def settings_header(settings: Settings, profile: PrinterProfile) -> dict[str, object]:
    """Every setting used, flat ``group.option`` -> value, for the G-code header."""
    header: dict[str, object] = {"printer": profile.name, "pentaslice_version": __version__}
    for group, values in settings.model_dump().items():
        header.update({f"{group}.{key}": value for key, value in values.items()})
    return header


def _estimate_dict(gcode: GcodeProgram) -> dict[str, Any]:
    est = gcode.estimate
    return {
        "print_time_s": round(est.print_time_s, 1),
        "filament_mm": round(est.filament_mm, 1),
        "filament_mm3": round(est.filament_mm3, 1),
        "filament_g": round(est.filament_g, 2),
        "gcode_lines": gcode.lines,
    }


def build_report(
    model: LoadedModel, stack: LayerStack, toolpaths: Toolpaths, gcode: GcodeProgram, stage_seconds: dict[str, float]
) -> dict[str, Any]:
    return _report(model, stack, toolpaths, _estimate_dict(gcode), stage_seconds)


def _report(
    model: LoadedModel, stack: LayerStack, toolpaths: Toolpaths, estimate: Mapping[str, Any], seconds: dict[str, float]
) -> dict[str, Any]:
    repairs = stack.repairs
    return {
        "pentaslice_version": __version__,
        "layers": len(stack.layers),
        "height_mm": round(stack.height_mm, 4),
        **estimate,
        "stage_seconds": seconds,
        "parts": [
            {"name": p.name, "triangles": p.triangles, "offset_mm": p.offset_mm, "size_mm": p.size_mm}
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
        "warnings": [*model.warnings, *stack.warnings, *toolpaths.warnings],
    }
