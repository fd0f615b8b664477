"""Objectives of build directions, computed for many directions at once from facts computed once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from pentaslice.geometry.raycast import cast_grid, cluster_vertices, frame, support_volume_fast
from pentaslice.geometry.types import FloatArray, IntArray, Mesh
from pentaslice.stages.orient.candidates import rotation_to_z
from pentaslice.stages.orient.model import OrientationScore
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.settings import OrientSettings

_CHUNK = 16
"""Directions per (faces x directions) block: bounds the temporary arrays to ~30 MB on 225k faces."""


@dataclass(frozen=True)
class MeshFacts:
    """What every direction's objectives need, computed once per mesh.

    normals: (m, 3) unit; areas: (m,) mm^2; centroids: (m, 3) mm; cast_vertices/cast_faces: the
    mesh clustered to half a ray spacing for the ray cast; hull_points: (h, 3) mm convex hull
    corners; hull_normals (f, 3) / hull_areas (f,) mm^2: its triangles; centre_of_mass: (3,) mm.
    """

    normals: FloatArray
    areas: FloatArray
    centroids: FloatArray
    cast_vertices: FloatArray
    cast_faces: IntArray
    hull_points: FloatArray
    hull_normals: FloatArray
    hull_areas: FloatArray
    centre_of_mass: FloatArray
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
    try:
        hull = ConvexHull(mesh.vertices)
    except QhullError:
        raise MeshError("the model is flat (no convex hull), so it cannot be oriented") from None
    diameter = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    cell = diameter / ray_grid_cells
    # Details finer than half a ray spacing cannot change the cast; dropping them makes the cast
    # and the per-face objectives several times faster on finely tessellated parts.
    cast_vertices, cast_faces = cluster_vertices(mesh.vertices, mesh.faces, cell / 2.0)
    normals, double_area, centroids = _face_geometry(cast_vertices[cast_faces])
    hull_normals, hull_double_area, _ = _face_geometry(mesh.vertices[hull.simplices])
    return MeshFacts(
        normals=normals,
        areas=double_area / 2.0,
        centroids=centroids,
        cast_vertices=cast_vertices,
        cast_faces=cast_faces,
        hull_points=mesh.vertices[hull.vertices],
        hull_normals=hull_normals,
        hull_areas=hull_double_area / 2.0,
        centre_of_mass=centre,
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


def evaluate(
    facts: MeshFacts,
    directions: FloatArray,
    settings: OrientSettings,
    layer_height_mm: float,
    weights: dict[str, float],
) -> list[OrientationScore]:
    """One OrientationScore per row of ``directions`` ((k, 3) float64, normalised here)."""
    dirs = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    heights = facts.hull_points @ dirs.T
    bed, top = heights.min(axis=0), heights.max(axis=0)
    contact_tol = 0.5 * layer_height_mm
    contact, surface = _face_objectives(facts, dirs, bed, settings.overhang_angle_deg, contact_tol)
    load = None if settings.load_direction is None else np.asarray(settings.load_direction, dtype=np.float64)
    scores = []
    for i, d in enumerate(dirs):
        support = support_volume_fast(cast_grid(facts.cast_vertices, facts.cast_faces, d, facts.cell_mm))
        height = float(top[i] - bed[i])
        layers = max(1.0, float(np.ceil(height / layer_height_mm - 1e-9)))
        extruded = facts.volume_mm3 + support * settings.support_density_ratio
        time_s = layers * settings.layer_overhead_s + extruded / settings.volumetric_flow_mm3_s
        strength = 0.0 if load is None else abs(float(load @ d)) / float(np.linalg.norm(load))
        values = {
            "support": support,
            "contact": float(contact[i]),
            "height": height,
            "time": time_s,
            "surface": float(surface[i]),
            "stability": _stability(facts, d, heights[:, i], bed[i], contact_tol),
            "strength": strength,
        }
        score = _weighted(values, facts, settings, layer_height_mm, weights)
        scores.append(_as_score(d, values, score))
    return scores


def _face_objectives(
    facts: MeshFacts, dirs: FloatArray, bed: FloatArray, overhang_deg: float, contact_tol: float
) -> tuple[FloatArray, FloatArray]:
    """(k,) support contact mm^2 and (k,) surface error mm^2, in blocks of directions."""
    contact, surface = np.zeros(len(dirs)), np.zeros(len(dirs))
    limit = -np.sin(np.radians(overhang_deg))
    for start in range(0, len(dirs), _CHUNK):
        block = dirs[start : start + _CHUNK]
        cos = facts.normals @ block.T
        above_bed = facts.centroids @ block.T - bed[start : start + _CHUNK] > contact_tol
        contact[start : start + _CHUNK] = facts.areas @ ((cos < limit) & above_bed)
        absolute = np.abs(cos)
        surface[start : start + _CHUNK] = facts.areas @ (
            absolute * np.sqrt(np.clip(1.0 - absolute * absolute, 0.0, 1.0))
        )
    return contact, surface


def _stability(facts: MeshFacts, direction: FloatArray, heights: FloatArray, bed: float, contact_tol: float) -> float:
    """Signed depth of the centre of mass inside the bed contact's hull / radius of a disc of its area."""
    u, v, _ = frame(direction)
    on_bed = facts.hull_points[heights - bed <= contact_tol]
    plane = np.column_stack([on_bed @ u, on_bed @ v])
    if len(plane) < 3:
        return -1.0
    try:
        hull = ConvexHull(plane)
    except QhullError:
        return -1.0  # collinear contact: the part rests on a line
    radius = float(np.sqrt(hull.volume / np.pi))
    if radius < 1e-6 * facts.diameter_mm:
        return -1.0
    com = np.array([facts.centre_of_mass @ u, facts.centre_of_mass @ v])
    depth = -float(np.max(hull.equations[:, :2] @ com + hull.equations[:, 2]))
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
