"""``load_model``: input files -> one repaired mesh placed on the bed."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.geometry.types import FloatArray, Mesh
from pentaslice.stages.load.model import LoadedModel, MeshRepairs, ModelSource, PlacedPart
from pentaslice.stages.load.placement import arrange_parts, check_build_volume
from pentaslice.stages.load.readers import read_mesh
from pentaslice.stages.load.repair import repair_mesh
from pentaslice_contracts.errors import InputError, MeshError
from pentaslice_contracts.formats import SNIFF_BYTES, sniff_format
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import LoadSettings

UNIT_TO_MM = {"mm": 1.0, "in": 25.4, "m": 1000.0}
_ZERO_VOLUME_RATIO = 1e-9
"""A mesh enclosing less than this share of its bounding box holds no printable volume."""
_TINY_MM = 1.0
_TOO_LARGE_HINT = "scale it down with load.scale_ratio or choose a larger printer"


@dataclass(frozen=True)
class _Part:
    name: str
    mesh: Mesh
    repairs: MeshRepairs
    warnings: tuple[str, ...]


def load_model(
    sources: Iterable[ModelSource],
    settings: LoadSettings,
    profile: PrinterProfile,
    tol: Tolerance = DEFAULT_TOLERANCE,
) -> LoadedModel:
    """Read, repair and place every source; one mesh on the bed, z = 0, centred in XY.

    ``sources`` is iterated once: an iterator that reads each file when asked holds only one
    file's bytes at a time. Raises InputError for files that cannot be read and MeshError for
    models that cannot be printed (no triangles, non-finite, zero volume, larger than the build volume).
    """
    parts = [_load_part(source, settings, tol) for source in sources]
    if not parts:
        raise InputError("no input model given")
    for part in parts:
        size = part.mesh.bounds[1] - part.mesh.bounds[0]
        check_build_volume(f"{part.name} is", size, profile, _TOO_LARGE_HINT)
    arrangement = arrange_parts([part.mesh.bounds for part in parts], settings.arrange_spacing_mm, profile)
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
        )
        for part, offset in zip(parts, arrangement.offsets, strict=True)
    )
    warnings = [warning for part in parts for warning in part.warnings]
    if arrangement.rows > 1:
        warnings.append(f"The {len(parts)} parts do not fit in one row, so they are packed in {arrangement.rows} rows.")
    repairs = sum((part.repairs for part in parts), MeshRepairs())
    return LoadedModel(mesh=mesh, parts=placed, repairs=repairs, warnings=tuple(warnings))


def _load_part(source: ModelSource, settings: LoadSettings, tol: Tolerance) -> _Part:
    file_format = sniff_format(source.name, source.data[:SNIFF_BYTES])
    repaired = repair_mesh(
        source.name,
        read_mesh(source.name, source.data, file_format),
        UNIT_TO_MM[settings.units],
        settings.scale_ratio,
        tol,
    )
    warnings = []
    if repaired.declared_unit and settings.units != "mm":
        warnings.append(f"{source.name} declares its own unit, so load.units={settings.units} was ignored.")
    size = repaired.mesh.bounds[1] - repaired.mesh.bounds[0]
    _check_volume(source.name, size, repaired.volume_mm3, tol)
    if not repaired.declared_unit and settings.units == "mm" and size.max() < _TINY_MM:
        warnings.append(
            f"{source.name} is only {size.max():.3g} mm across; if it was modelled in metres or inches,"
            " set load.units to m or in."
        )
    if repaired.non_orientable_bodies:
        warnings.append(
            f"{source.name}: {repaired.non_orientable_bodies:,} bodies are one-sided (like a Moebius strip),"
            " so their winding was left as it is."
        )
    return _Part(source.name, repaired.mesh, repaired.repairs, tuple(warnings))


def _check_volume(name: str, size: FloatArray, volume_mm3: float, tol: Tolerance) -> None:
    thinnest = int(np.argmin(size))
    if size[thinnest] <= tol.merge_mm:
        raise MeshError(
            f"{name} has zero volume: it is flat ({size[thinnest]:.3g} mm thick in {'XYZ'[thinnest]}), a surface"
            " rather than a solid"
        )
    if abs(volume_mm3) <= _ZERO_VOLUME_RATIO * float(np.prod(size)):
        raise MeshError(f"{name} has zero volume: its faces enclose no space (an open sheet, or faces that cancel out)")


def _join(meshes: Sequence[Mesh], offsets: FloatArray) -> Mesh:
    if len(meshes) == 1:
        return meshes[0].translated(offsets[0])
    starts = np.cumsum([0] + [len(mesh.vertices) for mesh in meshes[:-1]])
    vertices = np.concatenate([mesh.vertices + offset for mesh, offset in zip(meshes, offsets, strict=True)])
    faces = np.concatenate([mesh.faces + start for mesh, start in zip(meshes, starts, strict=True)])
    return Mesh(vertices, faces)


def _triple(values: FloatArray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))
