"""Candidate build directions: uniform, the largest hull faces, large faces tilted onto the overhang threshold."""

from __future__ import annotations

import numpy as np

from pentaslice.geometry.raycast import frame
from pentaslice.geometry.types import FloatArray

_SUBDIVISIONS = {12: 0, 42: 1, 162: 2, 642: 3}
_SAME_DIRECTION_COS = float(np.cos(np.radians(0.25)))


_A, _B = 0.5257311121191336, 0.85065080835204  # 1 / sqrt(1 + phi^2), phi / sqrt(1 + phi^2)
_ICOSAHEDRON = np.array(
    [[-_A, _B, 0], [_A, _B, 0], [-_A, -_B, 0], [_A, -_B, 0], [0, -_A, _B], [0, _A, _B],
     [0, -_A, -_B], [0, _A, -_B], [_B, 0, -_A], [_B, 0, _A], [-_B, 0, -_A], [-_B, 0, _A]],
    dtype=np.float64,
)  # fmt: skip
_ICOSAHEDRON_FACES = np.array(
    [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
     [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
     [8, 6, 7], [9, 8, 1]],
    dtype=np.int64,
)  # fmt: skip


def uniform_directions(count: int) -> FloatArray:
    """(count, 3) float64 unit vectors: the vertices of an icosahedron subdivided to ``count`` (12, 42, 162, 642).

    Each round puts a vertex at the middle of every edge, pushed out onto the sphere, in the order
    trimesh's ``icosphere`` makes them (a test holds the two equal), without importing trimesh and the
    scipy it brings (0.7 s of start-up).
    """
    vertices, faces = _ICOSAHEDRON, _ICOSAHEDRON_FACES
    for _ in range(_SUBDIVISIONS[count]):
        edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, first, inverse = np.unique(edges[:, 1] * (len(vertices) + 1) + edges[:, 0], True, True)
        middle = inverse.reshape(-1, 3) + len(vertices)
        a, b, c = faces.T
        ab, bc, ca = middle.T
        faces = np.column_stack([a, ab, ca, ab, b, bc, ca, bc, c, ab, bc, ca]).reshape(-1, 3)
        vertices = _onto_sphere(np.vstack([vertices, vertices[edges[first]].mean(axis=1)]))
    return np.asarray(vertices / np.linalg.norm(vertices, axis=1, keepdims=True), dtype=np.float64)


def _onto_sphere(vertices: FloatArray) -> FloatArray:
    """Push points out onto the unit sphere, rounding as trimesh does (so the directions are the same bits)."""
    radius = np.sqrt(np.dot(vertices**2, [1.0, 1.0, 1.0]))
    out: FloatArray = vertices + (vertices / radius[:, None]) * (1.0 - radius)[:, None]
    return out


def spacing_rad(count: int) -> float:
    """Typical angle between neighbouring uniform directions (the sphere shared out evenly)."""
    return float(np.sqrt(4.0 * np.pi / count))


def flat_faces(normals: FloatArray, areas: FloatArray, count: int) -> tuple[FloatArray, FloatArray]:
    """The ``count`` largest flat faces: triangles with the same normal (to 1e-4) taken as one.

    normals: (m, 3) unit; areas: (m,) mm^2. Returns ((<= count, 3) float64 area-weighted unit
    normals, (<= count,) float64 mm^2 areas), largest first.
    """
    if count == 0 or len(normals) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    keys = np.round(np.asarray(normals, dtype=np.float64) * 1e4).astype(np.int64) + 10_001
    # One int64 key per normal (components in [1, 20002] < 2^15): a 1-D unique, several times
    # faster than unique(axis=0) on a few hundred thousand faces.
    _, group = np.unique((keys[:, 0] << 30) | (keys[:, 1] << 15) | keys[:, 2], return_inverse=True)
    group = group.ravel()
    weights = np.asarray(areas, dtype=np.float64)
    face_area = np.bincount(group, weights=weights)
    summed = np.column_stack([np.bincount(group, weights=normals[:, i] * weights) for i in range(3)])
    largest = np.argsort(-face_area, kind="stable")[:count]
    length = np.linalg.norm(summed[largest], axis=1, keepdims=True)
    unit = summed[largest] / np.where(length > 0, length, 1.0)
    return np.asarray(unit, dtype=np.float64), np.asarray(face_area[largest], dtype=np.float64)


def hull_face_directions(normals: FloatArray, areas: FloatArray, count: int) -> FloatArray:
    """(<= count, 3) float64: build directions that put the largest flat hull faces on the bed.

    normals: (f, 3) outward unit normals of the hull's triangles; areas: (f,) mm^2. Triangles with
    the same normal (to 1e-4) form one flat face; its build direction is minus its normal.
    """
    flat, _ = flat_faces(normals, areas, count)
    return -flat


def threshold_directions(normals: FloatArray, slope_dot: float) -> FloatArray:
    """(<= 2 p, 3) float64: for each pair of ``normals`` ((g, 3) unit), the directions d that tilt
    both faces to ``n . d = slope_dot`` exactly (the steepest self-supporting slope).

    Support volume drops where a large face stops being an overhang, so the least support is
    often found with large faces just at the threshold: a thin set of directions that uniform
    candidates and rings around them would only hit by chance. Solves d = a (n_i + n_j) + c
    (n_i x n_j) with |d| = 1; pairs that are (anti)parallel or cannot both reach the slope give none.
    """
    found: list[FloatArray] = []
    for i in range(len(normals)):
        for j in range(i + 1, len(normals)):
            n_i, n_j = normals[i], normals[j]
            cos = float(n_i @ n_j)
            axis = np.cross(n_i, n_j)
            sin_sq = float(axis @ axis)
            if sin_sq < 1e-6:
                continue
            a = slope_dot / (1.0 + cos)
            c_sq = (1.0 - 2.0 * a * slope_dot) / sin_sq
            if c_sq < 0:
                continue
            base = a * (n_i + n_j)
            found += [base + np.sqrt(c_sq) * axis, base - np.sqrt(c_sq) * axis]
    if not found:
        return np.zeros((0, 3))
    directions = np.asarray(found)
    return np.asarray(directions / np.linalg.norm(directions, axis=1, keepdims=True), dtype=np.float64)


def threshold_cones(normals: FloatArray, slope_dot: float, count: int) -> FloatArray:
    """(g x count, 3) float64: per unit normal ((g, 3)), ``count`` directions evenly around the cone
    of directions d that tilt that face to ``n . d = slope_dot`` (the steepest self-supporting slope).
    """
    if len(normals) == 0 or count == 0:
        return np.zeros((0, 3))
    # On the cone about -n, at angle acos(-slope_dot) from it (45 degrees for a 45-degree threshold).
    half_angle = float(np.arccos(np.clip(-slope_dot, -1.0, 1.0)))
    return np.vstack([ring_around(-n, half_angle, count) for n in normals])


def snapped_to_cones(directions: FloatArray, normals: FloatArray, slope_dot: float, reach: float) -> FloatArray:
    """(s, 3) float64: each direction turned the least to put a face just on its threshold cone.

    For every pair (direction d, face normal n) with ``slope_dot - reach <= n . d < slope_dot`` (a
    face slightly steeper than the threshold, so it needs support), the direction nearest d with
    ``n . d = slope_dot``, where that face needs none.
    """
    dots = directions @ normals.T
    pick_d, pick_n = np.nonzero((dots >= slope_dot - reach) & (dots < slope_dot))
    if len(pick_d) == 0:
        return np.zeros((0, 3))
    d, axis = directions[pick_d], -normals[pick_n]
    along = np.einsum("ij,ij->i", d, axis)
    across = d - along[:, None] * axis
    length = np.linalg.norm(across, axis=1, keepdims=True)
    half_angle = float(np.arccos(np.clip(-slope_dot, -1.0, 1.0)))
    snapped = np.cos(half_angle) * axis + np.sin(half_angle) * across / np.where(length > 0, length, 1.0)
    return np.asarray(snapped[length[:, 0] > 1e-9], dtype=np.float64)


def ring_around(direction: FloatArray, angle_rad: float, count: int = 6) -> FloatArray:
    """(count, 3) float64 unit directions on a cone of half-angle ``angle_rad`` about ``direction``."""
    u, v, d = frame(direction)
    turns = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    ring = np.cos(angle_rad) * d + np.sin(angle_rad) * (np.outer(np.cos(turns), u) + np.outer(np.sin(turns), v))
    return np.asarray(ring / np.linalg.norm(ring, axis=1, keepdims=True), dtype=np.float64)


def without_repeats(directions: FloatArray, known: FloatArray | None = None) -> FloatArray:
    """The directions less than a quarter degree from an earlier one (or from ``known``) dropped, order kept."""
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    fresh = np.ones(len(directions), dtype=bool)
    if known is not None and len(known) and len(directions):
        fresh = np.max(directions @ np.asarray(known).T, axis=1) < _SAME_DIRECTION_COS
    similar = directions @ directions.T >= _SAME_DIRECTION_COS
    kept: list[int] = []
    for i in np.flatnonzero(fresh):
        if not kept or not similar[i, kept].any():
            kept.append(int(i))
    return directions[kept]


def rotation_to_z(direction: FloatArray) -> FloatArray:
    """(3, 3) float64 rotation R with R @ direction = +Z (the smallest turn; half a turn about X for -Z)."""
    d = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(d, z)
    sin, cos = float(np.linalg.norm(axis)), float(d @ z)
    if sin < 1e-12:
        return np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / sin
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.asarray(np.eye(3) + sin * cross + (1.0 - cos) * cross @ cross, dtype=np.float64)
