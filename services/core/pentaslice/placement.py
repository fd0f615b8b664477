"""Arrange parts on the bed and check that they fit the build volume."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray, Mesh
from pentaslice.model import LoadedModel, MeshRepairs, ModelPart, PlacedPart
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.profiles import PrinterProfile

_FIT_SLACK_MM = 1e-6
"""A part exactly as wide as the bed fits; float noise beyond that is not an overflow."""
_AXES = (("X", "wider"), ("Y", "deeper"), ("Z", "taller"))
_TOO_LARGE_HINT = "scale it down with load.scale_ratio or choose a larger printer"


def place_parts(
    parts: Sequence[ModelPart],
    spacing_mm: float,
    profile: PrinterProfile,
    rotations_deg: Sequence[tuple[float, float, float]] | None = None,
) -> LoadedModel:
    """Put every part (already turned as it will print) on the bed, z = 0, side by side, centred.

    Raises MeshError when a part, or the arrangement of all of them, exceeds the build volume.
    ``rotations_deg`` only records how each part was turned, for the report.
    """
    if not parts:
        raise MeshError("no input model given")
    turns = list(rotations_deg) if rotations_deg is not None else [(0.0, 0.0, 0.0)] * len(parts)
    for part in parts:
        size = part.mesh.bounds[1] - part.mesh.bounds[0]
        check_build_volume(f"{part.name} is", size, profile, _TOO_LARGE_HINT)
    arrangement = arrange_parts([part.mesh.bounds for part in parts], spacing_mm, profile)
    mesh = _join([part.mesh for part in parts], arrangement.offsets)
    if len(parts) > 1:
        size = mesh.bounds[1] - mesh.bounds[0]
        subject = f"the {len(parts)} parts arranged on the bed take"
        check_build_volume(subject, size, profile, "slice fewer of them at once")
    placed = tuple(
        PlacedPart(
            name=part.name,
            triangles=len(part.mesh.faces),
            offset_mm=_triple(offset),
            size_mm=_triple(part.mesh.bounds[1] - part.mesh.bounds[0]),
            rotation_deg=turn,
        )
        for part, offset, turn in zip(parts, arrangement.offsets, turns, strict=True)
    )
    warnings = [warning for part in parts for warning in part.warnings]
    if arrangement.rows > 1:
        warnings.append(f"The {len(parts)} parts do not fit in one row, so they are packed in {arrangement.rows} rows.")
    repairs = sum((part.repairs for part in parts), MeshRepairs())
    return LoadedModel(mesh=mesh, parts=placed, repairs=repairs, warnings=tuple(warnings))


def _join(meshes: Sequence[Mesh], offsets: FloatArray) -> Mesh:
    if len(meshes) == 1:
        return meshes[0].translated(offsets[0])
    starts = np.cumsum([0] + [len(mesh.vertices) for mesh in meshes[:-1]])
    vertices = np.concatenate([mesh.vertices + offset for mesh, offset in zip(meshes, offsets, strict=True)])
    faces = np.concatenate([mesh.faces + start for mesh, start in zip(meshes, starts, strict=True)])
    return Mesh(vertices, faces)


def _triple(values: FloatArray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


@dataclass(frozen=True)
class Arrangement:
    """offsets: (k, 3) float64 mm added to each part; rows: how many shelves along Y were needed."""

    offsets: FloatArray
    rows: int


def arrange_parts(bounds: Sequence[FloatArray], spacing_mm: float, profile: PrinterProfile) -> Arrangement:
    """Offsets that put parts with (2, 3) bounds side by side, centred on the bed, on z = 0.

    Parts go in one row along X in input order when it fits the bed; otherwise they are packed on
    shelves (deepest first) no wider than the bed. The whole group is centred on the bed centre.
    """
    sizes = np.array([b[1] - b[0] for b in bounds]).reshape(-1, 3)
    row_width = sizes[:, 0].sum() + spacing_mm * (len(sizes) - 1)
    if row_width <= profile.bed_x_mm + _FIT_SLACK_MM or len(sizes) == 1:
        corners = np.zeros((len(sizes), 2))
        corners[:, 0] = np.concatenate([[0.0], np.cumsum(sizes[:-1, 0] + spacing_mm)])
        corners[:, 1] = -sizes[:, 1] / 2.0  # centre every part on the row's axis
        rows = 1
    else:
        corners, rows = _shelf_pack(sizes, spacing_mm, profile.bed_x_mm)
    group_low = corners.min(axis=0)
    group_high = (corners + sizes[:, :2]).max(axis=0)
    bed_centre = np.array([profile.bed_x_mm, profile.bed_y_mm]) / 2.0
    shift = bed_centre - (group_low + group_high) / 2.0
    offsets = np.zeros((len(sizes), 3))
    for index, part_bounds in enumerate(bounds):
        offsets[index, :2] = corners[index] + shift - part_bounds[0, :2]
        offsets[index, 2] = 0.0 - part_bounds[0, 2]  # 0.0 - 0.0 is +0.0, not -0.0
    return Arrangement(offsets, rows)


def _shelf_pack(sizes: FloatArray, spacing_mm: float, width_mm: float) -> tuple[FloatArray, int]:
    """(k, 2) min corners of parts packed on shelves along X no wider than width_mm, and the shelf count."""
    corners = np.zeros((len(sizes), 2))
    x = y = shelf_depth = 0.0
    rows = 1
    for index in np.argsort(-sizes[:, 1], kind="stable"):
        width, depth = sizes[index, 0], sizes[index, 1]
        if x > 0.0 and x + width > width_mm + _FIT_SLACK_MM:
            y += shelf_depth + spacing_mm
            x = shelf_depth = 0.0
            rows += 1
        corners[index] = (x, y)
        x += width + spacing_mm
        shelf_depth = max(shelf_depth, depth)
    return corners, rows


def check_build_volume(subject: str, size_mm: FloatArray, profile: PrinterProfile, hint: str) -> None:
    """MeshError saying by how much on which axis when a (3,) size exceeds the build volume.

    subject ends with its verb: "part.stl is", "the 3 parts arranged on the bed take".
    """
    volume = np.array([profile.bed_x_mm, profile.bed_y_mm, profile.height_mm])
    excess = size_mm - volume
    over = [(excess[axis], *_AXES[axis]) for axis in range(3) if excess[axis] > _FIT_SLACK_MM]
    if not over:
        return
    dimensions = " x ".join(f"{value:.1f}" for value in size_mm)
    build = " x ".join(f"{value:g}" for value in volume)
    if len(over) == 1:
        amount, axis, word = over[0]
        what = f"{amount:.1f} mm {word} than the {build} mm build volume in {axis}"
    else:
        parts = " and ".join(f"{amount:.1f} mm {word} in {axis}" for amount, axis, word in over)
        what = f"{parts} than the {build} mm build volume"
    raise MeshError(f"{subject} {dimensions} mm, {what}; {hint}")
