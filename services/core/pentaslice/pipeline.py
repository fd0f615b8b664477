"""The only place where the stage order is written, for each mode.

planar: ingest -> orient -> support -> slice -> path -> gcode.
five-axis: ingest -> place -> segment -> slice (per component) -> path -> gcode -> baseline (the same
part 3-axis, with and without supports, for the savings in the report).
orient: ingest -> orient, the orientation preview (the placed model and the chosen direction, no G-code).

Stages run in one process (``slice_model``, the CLI) or one at a time from artifacts
(``run_stage``, the worker): both walk the same table, so the order cannot drift apart.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pentaslice import __version__, artifacts, artifacts_fiveaxis, report
from pentaslice.exports import preview
from pentaslice.fiveaxis.frames import moved_like
from pentaslice.forked import Forked, can_fork
from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.geometry.types import Mesh
from pentaslice.layers import LayerStack
from pentaslice.stages.gcode import GcodeProgram, write_gcode
from pentaslice.stages.gcode.templates import render_template, template_values
from pentaslice.stages.load import LoadedModel, ModelSource, load_parts
from pentaslice.stages.orient import orient_parts
from pentaslice.stages.paths import plan_paths
from pentaslice.stages.paths.components import plan_component_paths
from pentaslice.stages.slicing import slice_layers
from pentaslice.stages.slicing.components import slice_components
from pentaslice.stages.supports import plan_supports
from pentaslice.toolpaths import Toolpaths
from pentaslice_contracts import MeshError, PrinterProfile, Settings, SettingsError

StageProgress = Callable[[str, float], None]
"""Called with (stage name, fraction 0..1 of that stage)."""
Progress = Callable[[float], None]


@dataclass(frozen=True)
class Job:
    """What every stage may read: the settings, the printer and the tolerance."""

    settings: Settings
    profile: PrinterProfile
    tol: Tolerance = DEFAULT_TOLERANCE
    workers: int = 1
    """Processes the path stage may fork for its per-layer work (the CLI: every core; a worker: 1)."""


@dataclass(frozen=True)
class Stage:
    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    run: Callable[[Job, Mapping[str, Any], Progress | None], dict[str, Any]]
    ahead: bool = False
    """With spare cores (``Job.workers`` > 1), start it in a forked child as soon as its inputs are
    there, beside the stages before it in the list: nothing before its place reads its outputs."""


def _ingest(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    s = job.settings
    return {"parts": load_parts(values["sources"], s.load, job.tol, s.fiveaxis, job.workers)}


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
    model = oriented.model
    return {
        "model": model,
        "orientation": list(oriented.orientation),
        "preview_mesh": preview.planar_preview_mesh(model.mesh),
    }


def _support(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    return {"supports": plan_supports(values["model"].mesh, job.settings.support, job.settings.slice.layer_height_mm)}


def _slice(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    s = job.settings
    stack = slice_layers(values["model"].mesh, s.slice, job.tol, progress, values["supports"], s.support)
    return {"layers": stack}


def _path(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    s = job.settings
    return {"toolpaths": plan_paths(values["layers"], s.path, job.tol, progress, s.support, workers=job.workers)}


def _gcode(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    header = settings_header(job.settings, job.profile)
    program = write_gcode(values["toolpaths"], job.settings.gcode, job.profile, header, progress)
    support_mm = report.support_filament_mm(values["toolpaths"], job.settings, job.profile)
    return {
        "gcode": program,
        "estimate": report.estimate_dict(program, support_mm),
        "preview": _preview(job, program, values["toolpaths"], "planar"),
    }


def _preview(
    job: Job, program: GcodeProgram, toolpaths: Toolpaths, mode: str, components: Sequence[preview.ComponentPiece] = ()
) -> dict[str, Any]:
    """The preview index of ``program`` (``components``: the five-axis component tree's components)."""
    values = template_values(job.settings.gcode, job.profile, len(toolpaths.layers))
    end_lines = render_template(job.profile.end_gcode, values, "the printer profile's end_gcode")
    return preview.gcode_preview(program.text.encode(), toolpaths, mode, end_lines, program.poses, components)


PLANAR_STAGES: tuple[Stage, ...] = (
    Stage("ingest", ("sources",), ("parts",), _ingest),
    Stage("orient", ("parts",), ("model", "orientation", "preview_mesh"), _orient),
    Stage("support", ("model",), ("supports",), _support),
    Stage("slice", ("model", "supports"), ("layers",), _slice),
    Stage("path", ("layers",), ("toolpaths",), _path),
    Stage("gcode", ("toolpaths",), ("gcode", "estimate", "preview"), _gcode),
)


def _place(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    """Five-axis: the part stands as its file has it (or as ``orient.rotate_deg`` turns it)."""
    s = job.settings
    if len(values["parts"].parts) != 1:
        raise SettingsError("five-axis mode prints one part per job; slice the other parts as their own jobs")
    oriented = orient_parts(
        values["parts"],
        s.orient.model_copy(update={"mode": "none"}),
        s.load.arrange_spacing_mm,
        job.profile,
        s.slice.layer_height_mm,
        s.fiveaxis.overhang_angle_deg,
        first_layer_mm=s.slice.first_layer_height_mm,
        supported=False,
    )
    part = values["parts"].parts[0]
    model = oriented.model
    if part.cloud is not None:
        model = replace(model, cloud=moved_like(part.cloud, part.mesh.vertices, model.mesh.vertices))
    return {"model": model, "orientation": list(oriented.orientation)}


def _segment(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    # imported here: segmentation brings scikit-learn, which planar jobs never need
    from pentaslice.fiveaxis.table_fit import table_offset
    from pentaslice.kinematics.table_ac import TableAC
    from pentaslice.stages.segment import segment_branches

    tilt = job.profile.table.a_max_deg if job.profile.table is not None else 0.0
    model = values["model"]
    name = model.parts[0].name if model.parts else "the part"
    s = job.settings
    seg = segment_branches(
        model.mesh, s.fiveaxis, tilt, model.cloud, name, job.profile.nozzle_body, s.support.bridge_max_mm, job.workers
    )
    if job.profile.table is not None:
        seg = seg.moved(table_offset(seg.tree, TableAC.from_profile(job.profile)))
    return {"components": seg, "preview_mesh": preview.component_preview_mesh(seg.tree.components)}


def _slice_components(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    s = job.settings
    seg = values["components"]
    # the components sit where segmentation moved them on the table: the whole part moves with them
    whole = values["model"].mesh
    whole = Mesh(whole.vertices + np.asarray(seg.table_offset_mm), whole.faces)
    pieces = slice_components(seg.tree, whole, s.slice, s.path.top_layers, s.path.bottom_layers, job.tol, progress)
    return {"slices": pieces}


def _path_components(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    return {
        "toolpaths": plan_component_paths(values["slices"], job.settings.path, job.tol, progress, workers=job.workers)
    }


def _gcode_fiveaxis(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    s = job.settings
    from pentaslice.fiveaxis.collision import check_collisions  # five-axis only; it pulls in scipy.spatial

    found = check_collisions(values["toolpaths"], job.profile, s.fiveaxis.collision_clearance_mm)
    if found.count:
        first = found.collisions[0]
        what = "the table" if first.kind == "table" else "material printed before"
        raise MeshError(
            f"the nozzle would hit {what} while printing component {first.component}, layer"
            f" {first.layer_index} ({found.count} collisions in all); try other segmentation settings"
            " (fiveaxis.tilt_limit_deg, fiveaxis.skeleton_turn_deg) or print this part planar with supports"
        )
    header = settings_header(s, job.profile)
    program = write_gcode(
        values["toolpaths"], s.gcode, job.profile, header, progress, safe_lift_mm=s.fiveaxis.safe_lift_mm
    )
    return {
        "gcode": program,
        "estimate": report.estimate_dict(program, 0.0),
        "collisions": report.collisions_dict(found),
        "poses": [
            {"component": p.component, "a_deg": round(p.a_deg, 4), "c_deg": round(p.c_deg, 4)} for p in program.poses
        ],
        "preview": _preview(job, program, values["toolpaths"], "five-axis", values["components"].tree.components),
    }


def _baseline(job: Job, values: Mapping[str, Any], progress: Progress | None) -> dict[str, Any]:
    """The same part printed 3-axis as it stands, with support everywhere and without any."""
    if not job.settings.fiveaxis.baseline:
        return {"baseline": None}
    out: dict[str, Any] = {}
    stages = [s for s in PLANAR_STAGES if s.name in ("support", "slice", "path", "gcode")]
    for name, mode in (("with_supports", "everywhere"), ("without_supports", "none")):
        support = job.settings.support.model_copy(update={"mode": mode})
        planar = Job(job.settings.model_copy(update={"support": support}), job.profile, job.tol, job.workers)
        planar_values: dict[str, Any] = {"model": values["model"]}
        _run_in_process(stages, planar, planar_values, None)
        out[name] = planar_values["estimate"]
        if progress is not None:
            progress(0.5 if name == "with_supports" else 1.0)
    return {"baseline": out}


FIVE_AXIS_STAGES: tuple[Stage, ...] = (
    Stage("ingest", ("sources",), ("parts",), _ingest),
    Stage("place", ("parts",), ("model", "orientation"), _place),
    Stage("segment", ("model",), ("components", "preview_mesh"), _segment),
    Stage("slice", ("model", "components"), ("slices",), _slice_components),
    Stage("path", ("slices",), ("toolpaths",), _path_components),
    Stage(
        "gcode",
        ("toolpaths", "components"),
        ("gcode", "estimate", "collisions", "poses", "preview"),
        _gcode_fiveaxis,
    ),
    Stage("baseline", ("model",), ("baseline",), _baseline, ahead=True),
)
ORIENT_STAGES: tuple[Stage, ...] = tuple(s for s in PLANAR_STAGES if s.name in ("ingest", "orient"))
"""The orientation preview: the planar job's own ingest and orient, so it chooses what slicing would."""
MODES: dict[str, tuple[Stage, ...]] = {"planar": PLANAR_STAGES, "five-axis": FIVE_AXIS_STAGES, "orient": ORIENT_STAGES}
REPORT_INPUTS: dict[str, tuple[str, ...]] = {
    "planar": ("model", "orientation", "supports", "layers", "toolpaths", "estimate"),
    "five-axis": ("model", "orientation", "components", "toolpaths", "estimate", "collisions", "poses", "baseline"),
    "orient": ("model", "orientation"),
}
"""The stored artifacts each mode's job report is built from."""


def stages_for(mode: str) -> tuple[Stage, ...]:
    if mode not in MODES:
        raise SettingsError(f"mode '{mode}' is not available; available modes: {', '.join(MODES)}")
    return MODES[mode]


def report_inputs(mode: str) -> tuple[str, ...]:
    """The stage values the report of a ``mode`` job is built from (SettingsError for an unknown mode)."""
    stages_for(mode)
    return REPORT_INPUTS[mode]


@dataclass(frozen=True)
class LayersResult:
    model: LoadedModel
    stack: LayerStack
    stage_seconds: dict[str, float]


@dataclass(frozen=True)
class SliceResult:
    """stack: the planar layer stack (None in five-axis mode, whose layers are per component)."""

    model: LoadedModel
    stack: LayerStack | None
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
    dropped as soon as it is used (the file bytes after ingest, the unplaced parts after orient).
    A stage marked ``ahead`` runs in a forked child from when its inputs are there (if
    ``job.workers`` > 1), and its outputs join ``values`` at its own place in the order."""
    seconds: dict[str, float] = {}
    kept = set(keep)
    running: dict[int, Forked[tuple[dict[str, Any], float]]] = {}
    try:
        for n, stage in enumerate(stages):
            if progress is not None:
                progress(stage.name, 0.0)
            if n in running:
                outputs, took = running.pop(n).result()
            else:
                report: Progress | None = None
                if progress is not None:
                    report = (lambda name: lambda f: progress(name, f))(stage.name)
                outputs, took = _timed(stage, job, values, report)
            values.update(outputs)
            later = kept.union(*(s.inputs for s in stages[n + 1 :]))
            for used in stage.inputs:
                if used not in later:
                    values.pop(used, None)
            seconds[stage.name] = took
            if progress is not None:
                progress(stage.name, 1.0)
            if job.workers > 1 and can_fork():
                _start_ahead(stages, n, job, values, running)
    finally:
        for child in running.values():
            child.cancel()
    return seconds


def _timed(
    stage: Stage, job: Job, values: Mapping[str, Any], progress: Progress | None
) -> tuple[dict[str, Any], float]:
    start = time.perf_counter()
    outputs = stage.run(job, values, progress)
    return outputs, round(time.perf_counter() - start, 4)


def _start_ahead(
    stages: Sequence[Stage],
    done: int,
    job: Job,
    values: Mapping[str, Any],
    running: dict[int, Forked[tuple[dict[str, Any], float]]],
) -> None:
    """Fork every ``ahead`` stage after ``done`` whose inputs are now all in ``values``."""
    for m in range(done + 1, len(stages)):
        stage = stages[m]
        if stage.ahead and m not in running and all(name in values for name in stage.inputs):
            # one process in the child (a daemon, it may not fork): the stages beside it keep the other cores
            inputs = {name: values[name] for name in stage.inputs}
            running[m] = Forked(functools.partial(_timed, stage, replace(job, workers=1), inputs, None))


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
    mode: str = "planar",
    workers: int = 1,
) -> SliceResult:
    """The whole pipeline of ``mode`` in this process: model files to G-code and a report (``sources`` as above).

    ``workers``: processes the path stage may use (see ``Job.workers``); the result does not depend on it.
    """
    if mode == "orient":
        raise SettingsError("mode 'orient' makes no G-code: rank the orientations with `pentaslice orient` instead")
    values: dict[str, Any] = {"sources": sources}
    inputs = report_inputs(mode)
    job = Job(settings, profile, tol, workers)
    seconds = _run_in_process(stages_for(mode), job, values, progress, keep=inputs)
    built = _build_report(mode, values, seconds)
    return SliceResult(values["model"], values.get("layers"), values["toolpaths"], values["gcode"], built)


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
    "components": artifacts_fiveaxis.encode_segmentation,
    "slices": artifacts_fiveaxis.encode_slices,
    "collisions": _encode_json,
    "poses": _encode_json,
    "baseline": _encode_json,
    "preview": preview.encode_preview,
    "preview_mesh": preview.encode_stl,
}
_DECODE: dict[str, Callable[[bytes], Any]] = {
    "parts": artifacts.decode_parts,
    "model": artifacts.decode_model,
    "orientation": json.loads,
    "supports": artifacts.decode_supports,
    "layers": artifacts.decode_layers,
    "toolpaths": artifacts.decode_toolpaths,
    "estimate": json.loads,
    "components": artifacts_fiveaxis.decode_segmentation,
    "slices": artifacts_fiveaxis.decode_slices,
    "collisions": json.loads,
    "poses": json.loads,
    "baseline": json.loads,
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


def report_from_artifacts(
    mode: str, artifact_bytes: Mapping[str, bytes], stage_seconds: Mapping[str, float]
) -> dict[str, Any]:
    """The job report of a ``mode`` job, from the stored artifacts named in ``report_inputs(mode)``."""
    values = {name: _DECODE[name](artifact_bytes[name]) for name in report_inputs(mode)}
    return _build_report(mode, values, dict(stage_seconds))


def _build_report(mode: str, values: Mapping[str, Any], seconds: dict[str, float]) -> dict[str, Any]:
    if mode == "planar":
        return report.planar_report(values, values["estimate"], seconds)
    if mode == "orient":
        return report.orient_report(values, seconds)
    return report.fiveaxis_report(values, seconds)


def settings_header(settings: Settings, profile: PrinterProfile) -> dict[str, object]:
    """Every setting used, flat ``group.option`` -> value, for the G-code header."""
    header: dict[str, object] = {"printer": profile.name, "pentaslice_version": __version__}
    for group, values in settings.model_dump().items():
        header.update({f"{group}.{key}": value for key, value in values.items()})
    return header
