"""The job report: what was printed and how, built from the stage values (in process or from artifacts)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from pentaslice import __version__
from pentaslice.layers import LayerStack
from pentaslice.model import LoadedModel
from pentaslice.stages.gcode import GcodeProgram
from pentaslice.supports import SupportPlan
from pentaslice.toolpaths import Extrusion, Role, Toolpaths, bead_area_mm2
from pentaslice_contracts import PrinterProfile, Settings


def support_filament_mm(toolpaths: Toolpaths, settings: Settings, profile: PrinterProfile) -> float:
    """Filament the support extrusions take, as the G-code writer meters it (bead volume / filament area)."""
    support = [
        move
        for plan in toolpaths.layers
        for move in plan.moves
        if isinstance(move, Extrusion) and move.role in (Role.SUPPORT, Role.SUPPORT_INTERFACE)
    ]
    if not support:
        return 0.0
    # Every support extrusion's length in one pass (a big support has tens of thousands of them).
    points = np.concatenate([move.points for move in support])
    steps = np.append(np.linalg.norm(np.diff(points, axis=0), axis=1), 0.0)
    first = np.cumsum([0] + [len(move.points) for move in support[:-1]])
    lengths = np.add.reduceat(steps, first)
    lengths[:-1] -= steps[first[1:] - 1]  # the step from one extrusion's end to the next one's start
    areas = np.array([bead_area_mm2(move.width_mm, move.height_mm) for move in support])
    volume = float(lengths @ areas)
    filament_area = float(np.pi) * (profile.filament_diameter_mm / 2.0) ** 2
    return volume * settings.gcode.extrusion_multiplier_ratio / filament_area


def estimate_dict(gcode: GcodeProgram, support_filament_mm: float) -> dict[str, Any]:
    est = gcode.estimate
    return {
        "print_time_s": round(est.print_time_s, 1),
        "filament_mm": round(est.filament_mm, 1),
        "filament_mm3": round(est.filament_mm3, 1),
        "filament_g": round(est.filament_g, 2),
        "support_filament_mm": round(support_filament_mm, 1),
        "gcode_lines": gcode.lines,
    }


def _placement(values: Mapping[str, Any], model: LoadedModel, seconds: dict[str, float]) -> dict[str, Any]:
    """The report entries every mode shares: how the parts were turned and placed, and stage times."""
    return {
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
    }


def planar_report(values: Mapping[str, Any], estimate: Mapping[str, Any], seconds: dict[str, float]) -> dict[str, Any]:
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
        **_placement(values, model, seconds),
        "section_repairs": {
            "joined_ends": repairs.joined_ends,
            "closed_gaps": repairs.closed_gaps,
            "wide_gaps": repairs.wide_gaps,
            "widest_gap_mm": round(repairs.widest_gap_mm, 3),
            "layers_repaired": repairs.layers_repaired,
        },
        "warnings": [*model.warnings, *plan.warnings, *stack.warnings, *toolpaths.warnings],
    }


def collisions_dict(found: Any) -> dict[str, Any]:
    """The collision check's result for the report (``fiveaxis.collision.CollisionReport``)."""
    return {
        "count": int(found.count),
        "checked_layers": int(found.checked_layers),
        "first": [
            {
                "component": c.component,
                "layer": c.layer_index,
                "kind": c.kind,
                "point_mm": [round(float(v), 3) for v in c.point],
            }
            for c in found.collisions
        ],
    }


def _savings(ours: Mapping[str, Any], baseline: Mapping[str, Any] | None) -> dict[str, Any] | None:
    if not baseline:
        return None
    with_support, without = baseline["with_supports"], baseline["without_supports"]

    def ratio(key: str, other: Mapping[str, Any]) -> float | None:
        return round(float(ours[key]) / float(other[key]), 4) if other.get(key) else None

    return {
        "material_vs_supports_ratio": ratio("filament_mm", with_support),
        "time_vs_supports_ratio": ratio("print_time_s", with_support),
        "material_vs_no_supports_ratio": ratio("filament_mm", without),
        "time_vs_no_supports_ratio": ratio("print_time_s", without),
    }


def fiveaxis_report(values: Mapping[str, Any], seconds: dict[str, float]) -> dict[str, Any]:
    """The report of a five-axis job: the components, what still overhangs, collisions and the 3-axis baseline."""
    model: LoadedModel = values["model"]
    seg = values["components"]
    toolpaths: Toolpaths = values["toolpaths"]
    estimate = values["estimate"]
    layers_of = np.bincount([p.component for p in toolpaths.layers], minlength=len(seg.tree.components))
    overhang = seg.residual_overhang_mm2
    poses = {p["component"]: p for p in values["poses"]}
    components = []
    for c in seg.tree.components:
        pose = poses.get(c.index, {"a_deg": None, "c_deg": None})
        components.append(
            {
                "index": c.index,
                "parent": c.parent,
                "cut": None if c.plane is None else c.plane.kind,
                "plane_point_mm": None if c.plane is None else [round(float(v), 3) for v in c.plane.point],
                "plane_normal": None if c.plane is None else [round(float(v), 5) for v in c.plane.normal],
                "build_direction": [round(float(v), 5) for v in c.build_direction],
                "a_deg": pose["a_deg"],
                "c_deg": pose["c_deg"],
                "volume_mm3": round(c.volume_mm3, 1),
                "layers": int(layers_of[c.index]),
                "residual_overhang_mm2": round(overhang[c.index], 1),
            }
        )
    baseline = values.get("baseline")
    return {
        "pentaslice_version": __version__,
        "mode": "five-axis",
        "layers": len(toolpaths.layers),
        **estimate,
        "components": components,
        "residual_overhang_mm2": round(sum(overhang), 1),
        "collisions": values["collisions"],
        "baseline": None if baseline is None else {**baseline, "savings": _savings(estimate, baseline)},
        "segmentation": {
            "surface_points": seg.surface_points,
            "supervoxels": seg.supervoxels,
            "concave_edge_points": seg.concave_edge_points,
            "planes": len(seg.planes),
            "table_offset_mm": [round(float(v), 3) for v in seg.table_offset_mm],
        },
        **_placement(values, model, seconds),
        "warnings": [*model.warnings, *seg.warnings, *toolpaths.warnings],
    }


def orient_report(values: Mapping[str, Any], seconds: dict[str, float]) -> dict[str, Any]:
    """The report of an orient job (the orientation preview, no G-code): per part the build direction
    chosen and its objective scores against the file's own orientation, and the ``orient.rotate_deg``
    that slices the parts in exactly the placement shown (``rotate_deg``; None when the parts were
    turned differently, which one setting cannot say)."""
    model: LoadedModel = values["model"]
    orientation = [{**entry, "rotate_deg": list(entry["rotation_deg"])} for entry in values["orientation"]]
    turns = [entry["rotate_deg"] for entry in orientation]
    common = turns[0] if all(np.allclose(turn, turns[0], rtol=0.0, atol=1e-9) for turn in turns) else None
    return {
        "pentaslice_version": __version__,
        "mode": "orient",
        "rotate_deg": common,
        **_placement({**values, "orientation": orientation}, model, seconds),
        "warnings": list(model.warnings),
    }
