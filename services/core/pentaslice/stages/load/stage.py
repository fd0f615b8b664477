"""``load_parts``: input files -> repaired meshes; ``load_model`` also places them on the bed as they are."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.geometry.types import FloatArray, PointCloud
from pentaslice.model import LoadedModel, LoadedParts, MeshRepairs, ModelPart, ModelSource
from pentaslice.placement import place_parts
from pentaslice.stages.load.clouds import ply_is_point_cloud, read_point_cloud
from pentaslice.stages.load.readers import read_mesh
from pentaslice.stages.load.repair import repair_mesh
from pentaslice_contracts.errors import InputError, MeshError
from pentaslice_contracts.formats import SNIFF_BYTES, sniff_format
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import FiveAxisSettings, LoadSettings

UNIT_TO_MM = {"mm": 1.0, "in": 25.4, "m": 1000.0}
_ZERO_VOLUME_RATIO = 1e-9
"""A mesh enclosing less than this share of its bounding box holds no printable volume."""
_TINY_MM = 1.0


def load_parts(
    sources: Iterable[ModelSource],
    settings: LoadSettings,
    tol: Tolerance = DEFAULT_TOLERANCE,
    cloud_settings: FiveAxisSettings | None = None,
    workers: int = 1,
) -> LoadedParts:
    """Read and repair every source, each in its file's own orientation (not placed yet).

    ``sources`` is iterated once: an iterator that reads each file when asked holds only one
    file's bytes at a time. A point cloud (XYZ, PCD, a PLY without faces) is cleaned and given
    outward normals by ``cloud_settings`` and becomes the closed surface through its samples (its
    neighbour queries on ``workers`` threads).
    Raises InputError for files that cannot be read and MeshError for models that cannot be
    printed (no triangles, non-finite, zero volume, an unusable cloud).
    """
    clouds = cloud_settings or FiveAxisSettings()
    parts = tuple(_load_part(source, settings, clouds, tol, workers) for source in sources)
    if not parts:
        raise InputError("no input model given")
    return LoadedParts(parts)


def load_model(
    sources: Iterable[ModelSource],
    settings: LoadSettings,
    profile: PrinterProfile,
    tol: Tolerance = DEFAULT_TOLERANCE,
) -> LoadedModel:
    """Read, repair and place every source as its file has it: one mesh on the bed, z = 0, centred in XY.

    Raises as :func:`load_parts`, and MeshError when the parts do not fit the build volume.
    """
    return place_parts(load_parts(sources, settings, tol).parts, settings.arrange_spacing_mm, profile)


def _load_cloud(
    source: ModelSource, file_format: str, settings: LoadSettings, clouds: FiveAxisSettings, workers: int
) -> ModelPart:
    # imported here: scikit-image and the normal estimation are needed for point clouds only
    from pentaslice.fiveaxis.normals import prepare_cloud
    from pentaslice.fiveaxis.reconstruct import surface_from_cloud

    raw = read_point_cloud(source.name, source.data, file_format)
    scale = UNIT_TO_MM[settings.units] * settings.scale_ratio
    cloud = PointCloud(raw.cloud.points * scale, raw.cloud.normals)
    prepared = prepare_cloud(cloud, clouds, source.name, workers)
    mesh = surface_from_cloud(prepared.cloud, prepared.spacing_mm, source.name, workers)
    size = mesh.bounds[1] - mesh.bounds[0]
    _check_volume(source.name, size, float(np.prod(size)), DEFAULT_TOLERANCE)
    return ModelPart(source.name, mesh, MeshRepairs(), (*raw.warnings, *prepared.warnings), prepared.cloud)


def _load_part(
    source: ModelSource, settings: LoadSettings, clouds: FiveAxisSettings, tol: Tolerance, workers: int
) -> ModelPart:
    file_format = sniff_format(source.name, source.data[:SNIFF_BYTES])
    if file_format in ("xyz", "pcd") or (file_format == "ply" and ply_is_point_cloud(source.data)):
        return _load_cloud(source, file_format, settings, clouds, workers)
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
    return ModelPart(source.name, repaired.mesh, repaired.repairs, tuple(warnings))


def _check_volume(name: str, size: FloatArray, volume_mm3: float, tol: Tolerance) -> None:
    thinnest = int(np.argmin(size))
    if size[thinnest] <= tol.merge_mm:
        raise MeshError(
            f"{name} has zero volume: it is flat ({size[thinnest]:.3g} mm thick in {'XYZ'[thinnest]}), a surface"
            " rather than a solid"
        )
    if abs(volume_mm3) <= _ZERO_VOLUME_RATIO * float(np.prod(size)):
        raise MeshError(f"{name} has zero volume: its faces enclose no space (an open sheet, or faces that cancel out)")
