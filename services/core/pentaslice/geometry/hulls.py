"""Convex hulls of point sets: 3D from manifold3d, 2D from shapely (GEOS).

They stand in for scipy.spatial.ConvexHull (Qhull), whose import costs about 0.4 s of a cold CLI
start. Where Qhull raises on flat or collinear input, these return None.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import shapely
from numpy.typing import ArrayLike

from pentaslice.geometry.types import FloatArray, IntArray

_FLAT_VOLUME_RATIO = 1e-12
"""A 3D hull holding less than this share of its bounding box's diagonal cubed is flat: the
rounding noise of a planar point set's hull is some 1e-16 of it, a real solid's many orders more."""


@dataclass(frozen=True)
class Hull3D:
    """corners: (h, 3) float64 the hull's vertices (copies of input points); triangles: (f, 3)
    int64 indices into corners, counter-clockwise seen from outside (unlike Qhull's simplices,
    half of which are wound inwards), none of zero area."""

    corners: FloatArray
    triangles: IntArray


@dataclass(frozen=True)
class Hull2D:
    """area_mm2: the hull's area; equations: (k, 3) float64 one row (nx, ny, offset) per edge with
    (nx, ny) its outward unit normal, so that ``equations[:, :2] @ p + equations[:, 2]`` are the
    signed distances of a point p from the edges' lines (all <= 0 inside), like Qhull's."""

    area_mm2: float
    equations: FloatArray

    def signed_distances(self, point: ArrayLike) -> FloatArray:
        """(k,) float64 mm: how far ``point`` ((2,)) lies outside each edge's line (negative inside)."""
        distances: FloatArray = self.equations[:, :2] @ np.asarray(point, dtype=np.float64) + self.equations[:, 2]
        return distances


def convex_hull_3d(points: ArrayLike) -> Hull3D | None:
    """The convex hull of (n, 3) points, or None when they are flat (coplanar, collinear, fewer than 4)."""
    xyz = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if len(xyz) < 4:
        return None
    hull = mf.Manifold.hull_points(xyz)
    diagonal = float(np.linalg.norm(xyz.max(axis=0) - xyz.min(axis=0)))
    # manifold3d returns a flat "solid" rather than failing on coplanar points.
    if not hull.volume() > _FLAT_VOLUME_RATIO * diagonal**3:
        return None
    mesh = hull.to_mesh64()
    corners = np.array(mesh.vert_properties, dtype=np.float64)[:, :3]
    triangles = np.array(mesh.tri_verts, dtype=np.int64).reshape(-1, 3)
    a, b, c = (corners[triangles[:, k]] for k in range(3))
    # manifold3d keeps corners on an edge of the hull, with zero-area triangles that have no normal.
    return Hull3D(corners=corners, triangles=triangles[np.any(np.cross(b - a, c - a) != 0.0, axis=1)])


def convex_hull_2d(points: ArrayLike) -> Hull2D | None:
    """The convex hull of (n, 2) points, or None when it has no area (collinear or repeated points)."""
    xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    hull = shapely.convex_hull(shapely.multipoints(xy))
    if not isinstance(hull, shapely.Polygon) or not hull.area > 0.0:
        return None
    ring = shapely.get_coordinates(hull.exterior)
    if not shapely.is_ccw(hull.exterior):
        ring = ring[::-1]
    edges = np.diff(ring, axis=0)
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    keep = lengths > 0.0
    # Counter-clockwise, the outside of an edge (dx, dy) is to its right: normal (dy, -dx).
    normals = np.column_stack([edges[keep, 1], -edges[keep, 0]]) / lengths[keep, None]
    offsets = -np.einsum("ij,ij->i", normals, ring[:-1][keep])
    return Hull2D(area_mm2=float(hull.area), equations=np.column_stack([normals, offsets]))
