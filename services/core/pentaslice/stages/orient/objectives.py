"""Objectives of build directions, computed for many directions at once from facts computed once."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.hulls import convex_hull_2d, convex_hull_3d
from pentaslice.geometry.raycast import (
    GridHits,
    cast_grid,
    cluster_mesh,
    frame,
    overhang_limit,
    support_footprint,
    support_volume_fast,
)
from pentaslice.geometry.types import FloatArray, IntArray, Mesh
from pentaslice.stages.orient.candidates import flat_faces, rotation_to_z
from pentaslice.stages.orient.model import OrientationScore
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.settings import OrientSettings

_F = TypeVar("_F", bound=np.floating[Any])
_FLAT_FACES = 8
"""Largest flat faces of the mesh kept for threshold candidates (the stage uses those large enough)."""
_FACE_ROWS = 512
"""Faces per (faces x directions) block of the per-face objectives: ~0.4 MB float32 buffers for
200 directions stay in cache, several times faster than one block of the whole mesh."""


@dataclass(frozen=True)
class MeshFacts:
    """What every direction's objectives need, computed once per mesh.

    normals: (m, 3) float32 unit normals, areas: (m,) float32 mm^2 and centroids: (m, 3) float32
    mm from centre_of_mass, of the mesh's own faces (float32 halves the memory traffic of the
    per-face objectives; their sums are accumulated in float64). cast_vertices/cast_faces: the mesh
    clustered to half a ray spacing for the ray cast; cast_normals: (m', 3) float64 the normals of
    the faces they come from (the surface's, for the overhang threshold). hull_points: (h, 3) mm
    convex hull corners; hull_normals (f, 3) / hull_areas (f,) mm^2: its triangles; centre_of_mass:
    (3,) mm. flat_normals (g, 3) / flat_areas (g,) mm^2: the mesh's largest flat faces
    (:func:`flat_faces`).
    """

    normals: NDArray[np.float32]
    areas: NDArray[np.float32]
    centroids: NDArray[np.float32]
    cast_vertices: FloatArray
    cast_faces: IntArray
    cast_normals: FloatArray
    hull_points: FloatArray
    hull_normals: FloatArray
    hull_areas: FloatArray
    centre_of_mass: FloatArray
    flat_normals: FloatArray
    flat_areas: FloatArray
    volume_mm3: float
    surface_mm2: float
    diameter_mm: float
    cell_mm: float


def mesh_facts(mesh: Mesh, ray_grid_cells: int) -> MeshFacts:
    """Face normals, areas and centroids, volume and centre of mass, hull, and the ray-cast mesh."""
    if len(mesh.faces) == 0:
        raise MeshError("the model has no triangles, so it has no orientation")
    corners = mesh.triangles
    # Signed tetrahedra from the origin: exact volume and centre of mass of a closed mesh.
    tetra = np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])) / 6.0
    volume = float(tetra.sum())
    if not volume > 0:
        raise MeshError("the model encloses no volume (open or inside-out surface), so it cannot be oriented")
    centre = (tetra[:, None] * corners.mean(axis=1)).sum(axis=0) * 0.75 / volume
    hull = convex_hull_3d(mesh.vertices)
    if hull is None:
        raise MeshError("the model is flat (no convex hull), so it cannot be oriented")
    diameter = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    cell = diameter / ray_grid_cells
    normals, double_area, centroids = _face_geometry(corners)
    # Details finer than half a ray spacing cannot change the cast; dropping them makes the cast
    # several times faster on finely tessellated parts. The per-face objectives use every face.
    cast_vertices, cast_faces, source = cluster_mesh(mesh.vertices, mesh.faces, cell / 2.0)
    hull_normals, hull_double_area, _ = _face_geometry(hull.corners[hull.triangles])
    flat_normals, flat_areas = flat_faces(normals, double_area / 2.0, _FLAT_FACES)
    return MeshFacts(
        normals=normals.astype(np.float32),
        areas=(double_area / 2.0).astype(np.float32),
        centroids=(centroids - centre).astype(np.float32),
        cast_vertices=cast_vertices,
        cast_faces=cast_faces,
        cast_normals=normals[source],
        hull_points=hull.corners,
        hull_normals=hull_normals,
        hull_areas=hull_double_area / 2.0,
        centre_of_mass=centre,
        flat_normals=flat_normals,
        flat_areas=flat_areas,
        volume_mm3=volume,
        surface_mm2=float(double_area.sum() / 2.0),
        diameter_mm=diameter,
        cell_mm=cell,
    )


def _face_geometry(corners: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unit normals (m, 3), twice the areas (m,) mm^2 and centroids (m, 3) mm of (m, 3, 3) corners."""
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    normals = cross / np.where(double_area > 0, double_area, 1.0)[:, None]
    return normals, double_area, corners.mean(axis=1)


def support_volumes(
    facts: MeshFacts, directions: FloatArray, overhang_angle_deg: float
) -> tuple[FloatArray, list[FloatArray]]:
    """The ray-cast support of each unit direction ((k, 3) float64), by the support stage's rule.

    Returns ((k,) float64 mm^3 of support, and per direction the (p, 2) float64 mm (u, v) points,
    in :func:`frame`'s plane, that outline where the part or its support stands on the bed: each
    grid row's outermost standing rays). Only the outside stretches below faces steeper than the
    overhang threshold count, judged by the normals of the mesh's own faces, not the clustered copy's.
    """
    limit = overhang_limit(overhang_angle_deg)
    volumes = np.zeros(len(directions))
    outlines = []
    for i, d in enumerate(directions):
        hits = cast_grid(facts.cast_vertices, facts.cast_faces, d, facts.cell_mm)
        entry_dot = _dots(facts.cast_normals, d[:1], d[1:2], d[2:])[:, 0]
        volumes[i] = support_volume_fast(hits, entry_dot, limit)
        outlines.append(_row_ends(hits, support_footprint(hits, entry_dot, limit)))
    return volumes, outlines


def _row_ends(hits: GridHits, rays: IntArray) -> FloatArray:
    """(p, 2) float64 mm: the first and last of ``rays`` on each grid row, in the grid's (u, v) plane.

    Enough for a convex hull of every ray, at a fraction of the points.
    """
    if len(rays) == 0:
        return np.zeros((0, 2))
    row, column = np.divmod(rays, hits.columns)
    first = np.full(hits.rows, hits.columns)
    last = np.full(hits.rows, -1)
    np.minimum.at(first, row, column)
    np.maximum.at(last, row, column)
    used = np.flatnonzero(last >= 0)
    columns = np.concatenate([first[used], last[used]])
    rows = np.concatenate([used, used])
    return np.column_stack([hits.origin_uv[0] + columns * hits.cell_mm, hits.origin_uv[1] + rows * hits.cell_mm])


def evaluate(
    facts: MeshFacts,
    directions: FloatArray,
    settings: OrientSettings,
    layer_height_mm: float,
    weights: dict[str, float],
    overhang_angle_deg: float = 45.0,
    supported: bool = False,
) -> list[OrientationScore]:
    """One OrientationScore per row of ``directions`` ((k, 3) float64, normalised here).

    supported: support will be built, so the part also stands on it (its bed footprint joins the
    part's own bed contact in the stability objective); else it stands on that contact alone.
    """
    dirs = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    heights = _dots(facts.hull_points, *dirs.T)
    bed, top = heights.min(axis=0), heights.max(axis=0)
    contact_tol = 0.5 * layer_height_mm
    bed_from_centre = bed - facts.centre_of_mass @ dirs.T
    contact, surface = _face_objectives(facts, dirs, bed_from_centre, overhang_angle_deg, contact_tol)
    supports, outlines = support_volumes(facts, dirs, overhang_angle_deg)
    load = None if settings.load_direction is None else np.asarray(settings.load_direction, dtype=np.float64)
    scores = []
    for i, d in enumerate(dirs):
        support = float(supports[i])
        height = float(top[i] - bed[i])
        layers = max(1.0, float(np.ceil(height / layer_height_mm - 1e-9)))
        extruded = facts.volume_mm3 + support * settings.support_density_ratio
        time_s = layers * settings.layer_overhead_s + extruded / settings.volumetric_flow_mm3_s
        strength = 0.0 if load is None else abs(float(load @ d)) / float(np.linalg.norm(load))
        footprint = outlines[i] if supported else np.zeros((0, 2))
        values = {
            "support": support,
            "contact": float(contact[i]),
            "height": height,
            "time": time_s,
            "surface": float(surface[i]),
            "stability": _stability(facts, d, heights[:, i], bed[i], contact_tol, footprint),
            "strength": strength,
        }
        score = _weighted(values, facts, settings, layer_height_mm, weights)
        scores.append(_as_score(d, values, score))
    return scores


def _face_objectives(
    facts: MeshFacts, dirs: FloatArray, bed: FloatArray, overhang_deg: float, contact_tol: float
) -> tuple[FloatArray, FloatArray]:
    """(k,) support contact mm^2 and (k,) surface error mm^2 of (k, 3) unit directions, on every face.

    bed: (k,) mm, the lowest point along each direction measured from the centre of mass. Blocks
    of faces reuse the same (faces x directions) buffers: fresh megabyte temporaries would each be
    mapped and zero-filled by the system, which costs as much as the arithmetic.
    """
    contact, surface = np.zeros(len(dirs)), np.zeros(len(dirs))
    limit = np.float32(overhang_limit(overhang_deg))
    axes = dirs.T.astype(np.float32)
    floor = (bed + contact_tol).astype(np.float32)
    cos_buffer, height_buffer, scratch_buffer = (np.empty((_FACE_ROWS, len(dirs)), np.float32) for _ in range(3))
    steep_buffer, above_buffer = (np.empty((_FACE_ROWS, len(dirs)), bool) for _ in range(2))
    for start in range(0, len(facts.areas), _FACE_ROWS):
        areas = facts.areas[start : start + _FACE_ROWS]
        size = len(areas)
        cos, height, scratch = cos_buffer[:size], height_buffer[:size], scratch_buffer[:size]
        steep, above_bed = steep_buffer[:size], above_buffer[:size]
        _dots_into(facts.normals[start : start + size], axes, cos, scratch)
        _dots_into(facts.centroids[start : start + size], axes, height, scratch)
        np.less(cos, limit, out=steep)
        np.greater(height, floor, out=above_bed)
        steep &= above_bed
        contact += np.einsum("i,ik->k", areas, steep.astype(np.float32))
        # |cos| sin = sqrt(cos^2 - cos^4), in place.
        np.multiply(cos, cos, out=cos)
        np.multiply(cos, cos, out=scratch)
        np.subtract(cos, scratch, out=cos)
        np.maximum(cos, 0.0, out=cos)
        surface += np.einsum("i,ik->k", areas, np.sqrt(cos, out=cos))
    return contact, surface


def _dots_into(
    points: NDArray[np.float32], axes: NDArray[np.float32], out: NDArray[np.float32], scratch: NDArray[np.float32]
) -> None:
    """``out = points @ axes`` for (r, 3) points and (3, k) axes, as three broadcast products (see :func:`_dots`)."""
    np.multiply(points[:, 0:1], axes[0], out=out)
    for i in (1, 2):
        np.multiply(points[:, i : i + 1], axes[i], out=scratch)
        out += scratch


def _dots(points: NDArray[_F], dx: NDArray[_F], dy: NDArray[_F], dz: NDArray[_F]) -> NDArray[_F]:
    """(r, k) ``points @ [dx; dy; dz]`` of (r, 3) points and (k,) direction components, in their dtype.

    Summed outer products rather than matmul: OpenBLAS threads these thin products and, while
    another process keeps the other core busy, runs them several times slower than plain passes.
    """
    out: NDArray[_F] = np.multiply.outer(points[:, 0], dx)
    out += np.multiply.outer(points[:, 1], dy)
    out += np.multiply.outer(points[:, 2], dz)
    return out


def _stability(
    facts: MeshFacts, direction: FloatArray, heights: FloatArray, bed: float, contact_tol: float, footprint: FloatArray
) -> float:
    """Signed depth of the centre of mass inside the bed contact's hull / radius of a disc of its area.

    The contact is the hull corners within ``contact_tol`` of the bed, and the (p, 2) ``footprint``
    points in the (u, v) plane of :func:`frame` (where support stands on the bed).
    """
    u, v, _ = frame(direction)
    on_bed = facts.hull_points[heights - bed <= contact_tol]
    plane = np.vstack([np.column_stack([on_bed @ u, on_bed @ v]), footprint])
    if len(plane) < 3:
        return -1.0
    hull = convex_hull_2d(plane)
    if hull is None:
        return -1.0  # collinear contact: the part rests on a line
    radius = float(np.sqrt(hull.area_mm2 / np.pi))
    if radius < 1e-6 * facts.diameter_mm:
        return -1.0
    com = np.array([facts.centre_of_mass @ u, facts.centre_of_mass @ v])
    depth = -float(np.max(hull.signed_distances(com)))
    return depth / radius


def _weighted(
    values: dict[str, float],
    facts: MeshFacts,
    settings: OrientSettings,
    layer_height_mm: float,
    weights: dict[str, float],
) -> float:
    """Weighted sum of objectives on natural scales (not the candidates' range), so a user's own
    direction scores the same whichever other directions were tried."""
    reference_time = (facts.diameter_mm / layer_height_mm) * settings.layer_overhead_s + facts.volume_mm3 * (
        1.0 + settings.support_density_ratio
    ) / settings.volumetric_flow_mm3_s
    normalised = {
        "support": values["support"] / facts.volume_mm3,
        "contact": values["contact"] / facts.surface_mm2,
        "height": values["height"] / facts.diameter_mm,
        "time": values["time"] / reference_time,
        "surface": 2.0 * values["surface"] / facts.surface_mm2,
        "stability": 1.0 - min(1.0, max(0.0, values["stability"])),
        "strength": values["strength"],
    }
    return float(sum(weight * normalised[name] for name, weight in weights.items()))


def _as_score(direction: FloatArray, values: dict[str, float], score: float) -> OrientationScore:
    d = np.array(direction, dtype=np.float64)
    rotation = rotation_to_z(d)
    d.flags.writeable = False
    rotation.flags.writeable = False
    return OrientationScore(
        direction=d,
        rotation=rotation,
        support_volume_mm3=values["support"],
        support_contact_mm2=values["contact"],
        build_height_mm=values["height"],
        build_time_s=values["time"],
        surface_error_mm2=values["surface"],
        stability_ratio=values["stability"],
        strength_penalty=values["strength"],
        score=score,
    )
