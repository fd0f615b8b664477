"""Raw arrays -> a clean indexed Mesh in mm: vertices merged, bad faces dropped, winding fixed.

Everything is vectorized: the 810k-triangle dragon goes through in well under a second. Holes and
non-manifold edges are counted, not fixed: the slicer closes the gaps they leave in a section.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.components import connected_components
from pentaslice.geometry.tolerance import Tolerance
from pentaslice.geometry.types import FloatArray, IntArray, Mesh
from pentaslice.model import MeshRepairs
from pentaslice.stages.load.arrays import chunks, group_rows, number_by_first
from pentaslice.stages.load.readers import RawMesh
from pentaslice.stages.load.winding import EdgeTopology, edge_topology, orient_bodies
from pentaslice_contracts.errors import MeshError


@dataclass(frozen=True)
class RepairedMesh:
    mesh: Mesh
    repairs: MeshRepairs
    volume_mm3: float
    non_orientable_bodies: int
    declared_unit: bool
    """Whether the file declared its own unit (3MF), which then replaced the default unit."""


def repair_mesh(name: str, raw: RawMesh, default_unit_to_mm: float, scale_ratio: float, tol: Tolerance) -> RepairedMesh:
    """Clean ``raw`` into an indexed Mesh in mm; MeshError when nothing printable is left.

    Pass ``raw`` as a temporary (``repair_mesh(name, read_mesh(...), ...)``): it is released as
    soon as it is indexed, which keeps the peak memory of big STLs down.
    """
    if raw.face_count == 0:
        raise MeshError(f"{name} contains no triangles")
    declared_unit = raw.unit_to_mm is not None
    to_mm = (raw.unit_to_mm or default_unit_to_mm) * scale_ratio
    file_vertices, faces, exact_merged = _index_exact(raw)
    del raw
    vertices: FloatArray = file_vertices.astype(np.float64)
    del file_vertices
    vertices *= to_mm
    _check_finite(name, vertices)
    faces, repeated = _drop_repeated(faces)
    if len(faces) == 0:
        raise MeshError(f"{name} has no usable triangles: all {repeated:,} are degenerate (repeated corners)")
    topology = edge_topology(faces, len(vertices))
    labels = keep = np.arange(len(vertices))
    if topology.open_edges:
        # Merging near vertices only closes cracks: a mesh without open edges has none to close.
        labels, keep = _merge_near(vertices, tol.merge_mm)
        vertices = vertices[keep]
        faces, merged_repeated = _drop_repeated(labels[faces])
        repeated += merged_repeated
        if len(faces) == 0:
            raise MeshError(f"{name} has no usable triangles: all {repeated:,} are degenerate (repeated corners)")
    faces, duplicates = _drop_duplicates(faces)
    if duplicates or len(keep) < len(labels):
        topology = edge_topology(faces, len(vertices))
    faces, zero_area = _drop_loose_zero_area(vertices, faces, topology, tol.degenerate_area_mm2)
    if zero_area:
        topology = edge_topology(faces, len(vertices))
    vertices, faces = _drop_unreferenced(vertices, faces)
    orientation = orient_bodies(vertices, faces, topology)
    if orientation.flip.any():
        faces = faces.copy()
        faces[orientation.flip, 1:] = faces[orientation.flip, :0:-1]
    repairs = MeshRepairs(
        merged_vertices=exact_merged + len(labels) - len(keep),
        dropped_degenerate_faces=repeated + zero_area,
        dropped_duplicate_faces=duplicates,
        flipped_faces=int(np.count_nonzero(orientation.flip)),
        open_edges=topology.open_edges,
        non_manifold_edges=topology.non_manifold_edges,
        bodies=orientation.bodies,
    )
    mesh = Mesh(vertices, faces)
    return RepairedMesh(mesh, repairs, orientation.volume_mm3, orientation.non_orientable_bodies, declared_unit)


def _index_exact(raw: RawMesh) -> tuple[NDArray[np.floating], IntArray, int]:
    """Unique referenced vertices, faces into them, and how many vertices an indexed file repeated."""
    first, inverse = group_rows(raw.vertices)
    if raw.faces is None:
        return raw.vertices[first], inverse.reshape(-1, 3), 0
    faces = inverse[raw.faces]
    used = np.zeros(len(first), dtype=bool)
    used[faces] = True
    referenced_in_file = int(np.count_nonzero(np.bincount(raw.faces.reshape(-1), minlength=len(raw.vertices))))
    if not used.all():
        renumber = np.cumsum(used) - 1
        first, faces = first[used], renumber[faces]
    return raw.vertices[first], faces, referenced_in_file - len(first)


def _check_finite(name: str, vertices: FloatArray) -> None:
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        bad = int((~finite).sum())
        raise MeshError(f"{name} has {bad:,} vertices with non-finite coordinates (NaN or infinity)")


def _merge_near(vertices: FloatArray, merge_mm: float) -> tuple[IntArray, IntArray]:
    """Merge vertices closer than merge_mm (transitively).

    Returns labels: (n,) int64 new index of every vertex, and keep: (u,) int64 the vertex kept for
    each new index (the first of its cluster).
    """
    identity = np.arange(len(vertices))
    if merge_mm <= 0 or len(vertices) < 2:
        return identity, identity
    # Here, not at the top: scipy.spatial costs 0.4 s of start-up, and only meshes with open edges come this way.
    from scipy.spatial import cKDTree

    # A k-d tree finds pairs across grid-cell borders that rounding coordinates would miss.
    pairs = cKDTree(vertices, balanced_tree=False, compact_nodes=False).query_pairs(merge_mm, output_type="ndarray")
    if len(pairs) == 0:
        return identity, identity
    _, labels = connected_components(len(vertices), pairs[:, 0], pairs[:, 1])
    _, keep = np.unique(labels, return_index=True)
    keep, labels = number_by_first(keep.astype(np.int64), labels.astype(np.int64))
    return labels, keep


def _drop_repeated(faces: IntArray) -> tuple[IntArray, int]:
    """Drop faces that use a vertex twice (often two corners merged into one)."""
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    keep = (a != b) & (b != c) & (a != c)
    return (faces, 0) if keep.all() else (faces[keep], int(np.count_nonzero(~keep)))


def _drop_loose_zero_area(
    vertices: FloatArray, faces: IntArray, topology: EdgeTopology, min_area_mm2: float
) -> tuple[IntArray, int]:
    """Drop zero-area faces (three distinct collinear corners) unless the surface needs them.

    A sliver whose edge is shared by exactly one other face stitches that face to its neighbours
    (a vertex lying on an edge, as CAD exporters leave them); dropping it would open a hole.
    """
    twice_area_sq = np.concatenate([_twice_area_sq(vertices, faces[chunk]) for chunk in chunks(len(faces))])
    drop = twice_area_sq < 4.0 * min_area_mm2**2
    if not drop.any():
        return faces, 0
    drop &= np.all(topology.edge_face_counts != 2, axis=1)
    return (faces, 0) if not drop.any() else (faces[~drop], int(np.count_nonzero(drop)))


def _twice_area_sq(vertices: FloatArray, faces: IntArray) -> FloatArray:
    corner = np.take(vertices, faces[:, 0], axis=0)
    u = np.take(vertices, faces[:, 1], axis=0) - corner
    v = np.take(vertices, faces[:, 2], axis=0) - corner
    squared: FloatArray = (
        (u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]) ** 2
        + (u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]) ** 2
        + (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]) ** 2
    )
    return squared


def _drop_duplicates(faces: IntArray) -> tuple[IntArray, int]:
    """Collapse faces on the same three vertices into their net result.

    Copies with the same winding are one face; a face and its reversed copy cancel out (a
    zero-thickness double wall), so both go. The first face of the surviving winding is kept.
    """
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    # Each face's corners in ascending order, written straight into one (m, 3) array.
    sorted_corners = np.empty_like(faces)
    low, middle, high = sorted_corners[:, 0], sorted_corners[:, 1], sorted_corners[:, 2]
    np.minimum(np.minimum(a, b, out=low), c, out=low)
    np.maximum(np.maximum(a, b, out=high), c, out=high)
    np.add(a, b, out=middle)
    middle += c
    middle -= low
    middle -= high
    first, group = group_rows(sorted_corners)
    if len(first) == len(faces):
        return faces, 0
    in_sorted_order = np.where(a == low, b == middle, np.where(b == low, c == middle, a == middle))
    del sorted_corners, low, middle, high
    sign = np.where(in_sorted_order, np.int8(1), np.int8(-1))
    del in_sorted_order
    survivor_sign = np.sign(np.bincount(group, weights=sign)).astype(np.int8)[group]
    candidates = np.flatnonzero(sign == survivor_sign)
    del sign, survivor_sign
    _, first_candidate = np.unique(group[candidates], return_index=True)
    keep = np.sort(candidates[first_candidate])
    return faces[keep], len(faces) - len(keep)


def _drop_unreferenced(vertices: FloatArray, faces: IntArray) -> tuple[FloatArray, IntArray]:
    used = np.zeros(len(vertices), dtype=bool)
    used[faces] = True
    if used.all():
        return vertices, faces
    renumber = np.cumsum(used) - 1
    return vertices[used], renumber[faces]
