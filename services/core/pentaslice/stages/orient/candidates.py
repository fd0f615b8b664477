"""Candidate build directions: a uniform sphere, the convex hull's largest flat faces, refinement."""

from __future__ import annotations

import numpy as np
import trimesh

from pentaslice.geometry.raycast import frame
from pentaslice.geometry.types import FloatArray

_SUBDIVISIONS = {12: 0, 42: 1, 162: 2, 642: 3}
_SAME_DIRECTION_COS = float(np.cos(np.radians(0.25)))


def uniform_directions(count: int) -> FloatArray:
    """(count, 3) float64 unit vectors: the vertices of an icosahedron subdivided to ``count`` (12, 42, 162, 642)."""
    vertices = trimesh.creation.icosphere(subdivisions=_SUBDIVISIONS[count]).vertices
    return np.asarray(vertices / np.linalg.norm(vertices, axis=1, keepdims=True), dtype=np.float64)


def spacing_rad(count: int) -> float:
    """Typical angle between neighbouring uniform directions (the sphere shared out evenly)."""
    return float(np.sqrt(4.0 * np.pi / count))


def hull_face_directions(normals: FloatArray, areas: FloatArray, count: int) -> FloatArray:
    """(<= count, 3) float64: build directions that put the largest flat hull faces on the bed.

    normals: (f, 3) outward unit normals of the hull's triangles; areas: (f,) mm^2. Triangles with
    the same normal (to 1e-4) form one flat face; its build direction is minus its normal.
    """
    if count == 0 or len(normals) == 0:
        return np.zeros((0, 3))
    keys = np.round(normals * 1e4).astype(np.int64)
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.ravel()
    face_area = np.bincount(group, weights=areas)
    summed = np.column_stack([np.bincount(group, weights=normals[:, i] * areas) for i in range(3)])
    largest = np.argsort(-face_area, kind="stable")[:count]
    directions = -summed[largest]
    return np.asarray(directions / np.linalg.norm(directions, axis=1, keepdims=True), dtype=np.float64)


def ring_around(direction: FloatArray, angle_rad: float, count: int = 6) -> FloatArray:
    """(count, 3) float64 unit directions on a cone of half-angle ``angle_rad`` about ``direction``."""
    u, v, d = frame(direction)
    turns = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    ring = np.cos(angle_rad) * d + np.sin(angle_rad) * (np.outer(np.cos(turns), u) + np.outer(np.sin(turns), v))
    return np.asarray(ring / np.linalg.norm(ring, axis=1, keepdims=True), dtype=np.float64)


def without_repeats(directions: FloatArray, known: FloatArray | None = None) -> FloatArray:
    """The directions less than a quarter degree from an earlier one (or from ``known``) dropped, order kept."""
    kept: list[FloatArray] = [] if known is None else list(known)
    first_new = len(kept)
    for direction in directions:
        if not kept or float(np.max(np.asarray(kept) @ direction)) < _SAME_DIRECTION_COS:
            kept.append(direction)
    return np.asarray(kept[first_new:], dtype=np.float64).reshape(-1, 3)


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
