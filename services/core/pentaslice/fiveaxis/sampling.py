"""Surface samples of a mesh, so meshes and scanned clouds go through the same segmentation."""

from __future__ import annotations

import numpy as np

from pentaslice.geometry.types import Mesh, PointCloud
from pentaslice_contracts.errors import MeshError


def sample_surface(mesh: Mesh, count: int, seed: int = 0) -> PointCloud:
    """``count`` points uniformly distributed over ``mesh``'s surface, with their faces' unit normals.

    Faces are drawn with probability proportional to their area and a point is placed uniformly
    inside each drawn face, so the density is the same everywhere. The normals follow the faces'
    counter-clockwise winding: outward for a correctly wound solid. The same seed gives the same
    samples. Raises MeshError when the mesh has no surface area.
    """
    corners = mesh.triangles  # (m, 3, 3) mm
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    doubled_area = np.linalg.norm(cross, axis=1)
    total = float(doubled_area.sum())
    if not np.isfinite(total) or total <= 0.0:
        raise MeshError("the mesh has no surface area to sample")
    rng = np.random.default_rng(seed)
    cumulative = np.cumsum(doubled_area)
    faces = np.searchsorted(cumulative, rng.random(count) * cumulative[-1], side="right")
    faces = np.minimum(faces, len(cumulative) - 1)
    u, v = rng.random(count), rng.random(count)
    # Points with u + v > 1 fall in the other half of the parallelogram: mirror them back.
    outside = u + v > 1.0
    u[outside], v[outside] = 1.0 - u[outside], 1.0 - v[outside]
    chosen = corners[faces]
    points = chosen[:, 0] + u[:, None] * (chosen[:, 1] - chosen[:, 0]) + v[:, None] * (chosen[:, 2] - chosen[:, 0])
    normals = cross[faces] / doubled_area[faces, None]
    return PointCloud(points, normals)


def with_noise(cloud: PointCloud, sigma_mm: float, seed: int = 0) -> PointCloud:
    """``cloud`` with isotropic Gaussian noise: every coordinate moves by N(0, ``sigma_mm``^2).

    Isotropic rather than along the normal, because tangential scatter also disturbs the local
    planes that normals are estimated from. The normals are kept as they were (the true ones).
    """
    rng = np.random.default_rng(seed)
    return PointCloud(cloud.points + rng.normal(0.0, sigma_mm, cloud.points.shape), cloud.normals)
