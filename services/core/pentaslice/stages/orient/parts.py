"""``orient_parts``: turn every loaded part to its build direction, then place them all on the bed."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pentaslice.geometry.hulls import convex_hull_2d
from pentaslice.geometry.rotations import euler_xyz_deg, euler_xyz_matrix
from pentaslice.geometry.types import FloatArray, Mesh
from pentaslice.model import LoadedModel, LoadedParts, ModelPart
from pentaslice.placement import place_parts
from pentaslice.stages.orient.stage import choose_orientation, score_orientation
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import OrientSettings

_MIN_CONTACT_MM2 = 1.0
"""Less first-layer footprint than this is a point or an edge on the bed, not a base to stand on."""


@dataclass(frozen=True)
class OrientedModel:
    """The placed model and, per part, how it was turned (JSON-ready, for the report)."""

    model: LoadedModel
    orientation: tuple[dict[str, Any], ...]


def orient_parts(
    loaded: LoadedParts,
    settings: OrientSettings,
    spacing_mm: float,
    profile: PrinterProfile,
    layer_height_mm: float,
    overhang_angle_deg: float,
    first_layer_mm: float = 0.2,
    supported: bool = False,
) -> OrientedModel:
    """Turn each part (by hand with ``rotate_deg``, automatically in mode ``auto``, or not at all),
    then arrange them on the bed.

    ``supported`` says support will be built: orientation may then stand a part on its support,
    and a part touching the bed at a point or an edge (less than 1 mm^2 of it within the first
    layer) is accepted when the support under it makes a base it stands on. Otherwise such a part
    is refused with a MeshError; one whose centre of mass is not over its footprint gets a warning.
    """
    turned: list[ModelPart] = []
    turns: list[tuple[float, float, float]] = []
    report: list[dict[str, Any]] = []
    for part in loaded.parts:
        rotation, entry = _rotation(part, settings, layer_height_mm, overhang_angle_deg, supported)
        mesh = _rotated(part.mesh, rotation)
        footprint_mm2, balanced = _footprint(mesh, first_layer_mm)
        held = supported and (
            entry["mode"] == "auto" or _stands_on_support(mesh, settings, layer_height_mm, overhang_angle_deg)
        )
        if footprint_mm2 < _MIN_CONTACT_MM2 and not held:
            raise MeshError(
                f"{part.name} cannot stand as placed: it touches the bed only at a point or an edge"
                f" ({footprint_mm2:.2f} mm^2 within the first layer); turn it onto a flat face (orient.mode=auto or"
                " orient.rotate_deg) or add a base to the model"
            )
        warnings = part.warnings
        if not balanced and not supported:
            warnings += (
                f"{part.name}: its centre of mass is not over the {footprint_mm2:.0f} mm^2 it rests on, so it may"
                " topple while printing; turn it (orient.mode=auto) or give it a brim or a base",
            )
        turn = _euler_deg(rotation)
        turned.append(ModelPart(part.name, mesh, part.repairs, warnings))
        turns.append(turn)
        report.append({"name": part.name, **entry, "rotation_deg": list(turn)})
    return OrientedModel(place_parts(turned, spacing_mm, profile, turns), tuple(report))


def _rotation(
    part: ModelPart, settings: OrientSettings, layer_height_mm: float, overhang_angle_deg: float, supported: bool
) -> tuple[FloatArray, dict[str, Any]]:
    if settings.rotate_deg is not None:
        matrix = euler_xyz_matrix(settings.rotate_deg)
        return matrix, {"mode": "rotate", "direction": _direction(matrix)}
    if settings.mode == "none":
        return np.eye(3), {"mode": "none", "direction": [0.0, 0.0, 1.0]}
    result = choose_orientation(part.mesh, settings, layer_height_mm, overhang_angle_deg, supported)
    entry = {
        "mode": "auto",
        "preset": settings.preset if settings.weights is None else "custom",
        "direction": _direction(result.best.rotation),
        "chosen": result.best.objectives(),
        "input": result.input_score.objectives(),
        "candidates": len(result.candidates),
    }
    return np.asarray(result.best.rotation, dtype=np.float64), entry


def _stands_on_support(mesh: Mesh, settings: OrientSettings, layer_height_mm: float, overhang_angle_deg: float) -> bool:
    """Does the part, as placed, stand on itself and the support built under it from the bed?"""
    score = score_orientation(mesh, [0.0, 0.0, 1.0], settings, layer_height_mm, overhang_angle_deg, supported=True)
    return score.stability_ratio > settings.min_stability_ratio


def _direction(rotation: FloatArray) -> list[float]:
    """The direction in the file's frame that the rotation turns to +Z."""
    return [round(float(c), 6) for c in np.asarray(rotation).T @ np.array([0.0, 0.0, 1.0])]


def _rotated(mesh: Mesh, rotation: FloatArray) -> Mesh:
    if np.allclose(rotation, np.eye(3)):
        return mesh
    centre = (mesh.bounds[0] + mesh.bounds[1]) / 2.0
    return Mesh((mesh.vertices - centre) @ rotation.T + centre, mesh.faces)


def _euler_deg(rotation: FloatArray) -> tuple[float, float, float]:
    if np.allclose(rotation, np.eye(3)):
        return (0.0, 0.0, 0.0)
    # 1e-10 degree: fed back as orient.rotate_deg the turn places a 1 m part to 2e-12 mm of where the
    # automatic choice put it (the orientation preview relies on it), and float noise stays out.
    x, y, z = euler_xyz_deg(rotation)
    return (round(float(x), 10) + 0.0, round(float(y), 10) + 0.0, round(float(z), 10) + 0.0)


def _footprint(mesh: Mesh, first_layer_mm: float) -> tuple[float, bool]:
    """Area (mm^2) of the convex hull of the part within the first layer, and whether the centre
    of mass is over it. Every face reaching below the layer's top has a vertex there."""
    low = mesh.vertices[mesh.vertices[:, 2] - mesh.bounds[0, 2] <= first_layer_mm, :2]
    if len(low) < 3:
        return 0.0, False
    hull = convex_hull_2d(low)
    if hull is None:
        return 0.0, False  # the contact is a line
    corners = mesh.triangles
    tetra = np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])) / 6.0
    volume = float(tetra.sum())
    if not volume > 0:
        return hull.area_mm2, True  # not a closed solid: the loader has warned
    centre = (tetra[:, None] * corners.mean(axis=1)).sum(axis=0) * 0.75 / volume
    return hull.area_mm2, bool(np.all(hull.signed_distances(centre[:2]) <= 1e-9))
