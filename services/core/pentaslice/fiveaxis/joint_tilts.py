"""Which way a joint plane points, and how far it may tilt.

Orientation: a normal points into the branch, away from the base: the cloud's lowest points
(those on the bed) lie on its negative side; for a plane through the base itself, it points to
the side that holds less of the cloud. Tilt limit: a joint hangs from the nearest other plane
whose positive side holds its centre (that plane's centre being on its negative side), or from
the base; its normal is tilted back, about its centre, to ``tilt_limit_deg`` from its parent's
normal (+Z for the base).
"""

from __future__ import annotations

import numpy as np

from pentaslice.fiveaxis.supervoxels import Supervoxels
from pentaslice.geometry.types import FloatArray

BASE_BAND_FRACTION = 0.02
"""The base: points this close to the lowest point, as a fraction of the part's height."""
_UP = np.array([0.0, 0.0, 1.0])


def signed_distances(points: FloatArray, centres: FloatArray, normals: FloatArray) -> FloatArray:
    """Signed distances (h, m) mm of m points from h planes."""
    result: FloatArray = points @ normals.T - np.sum(centres * normals, axis=1)
    return result.T


def base_point(points: FloatArray) -> FloatArray:
    """(3,) mm: the centroid of the points that stand on the bed."""
    z = points[:, 2]
    low = z <= z.min() + BASE_BAND_FRACTION * max(float(np.ptp(z)), 1e-9)
    result: FloatArray = points[low].mean(axis=0)
    return result


def orient_normals(
    normals: FloatArray, centres: FloatArray, cloud: Supervoxels, base: FloatArray, band: float
) -> FloatArray:
    """Flip normals (h, 3) so that the base lies behind them (see the module doc)."""
    base_side = np.sum((base - centres) * normals, axis=1)
    mass = cloud.point_counts.astype(np.float64)
    ahead = (signed_distances(cloud.centroids, centres, normals) > 0.0) @ mass
    less_ahead = ahead <= 0.5 * mass.sum()
    flip = np.where(np.abs(base_side) > band, base_side > 0.0, ~less_ahead)
    return np.where(flip[:, None], -normals, normals)


def _clamp(normal: FloatArray, reference: FloatArray, limit_deg: float) -> tuple[FloatArray, bool]:
    """``normal`` tilted back towards ``reference`` (both unit) to at most ``limit_deg`` from it."""
    cosine = float(np.dot(normal, reference))
    if cosine >= np.cos(np.radians(limit_deg)) - 1e-12:
        return normal, False
    across = normal - cosine * reference
    if np.linalg.norm(across) < 1e-9:  # straight against the reference: any way to tilt will do
        across = np.cross(reference, _UP if abs(reference[2]) < 0.9 else np.array([1.0, 0.0, 0.0]))
    across = across / np.linalg.norm(across)
    limit = np.radians(limit_deg)
    return np.cos(limit) * reference + np.sin(limit) * across, True


def _parents(centres: FloatArray, normals: FloatArray, band: float) -> list[int]:
    """Per plane, the plane it hangs from (module doc), -1 for the base."""
    sides = signed_distances(centres, centres, normals)  # sides[j, i]: plane i's centre seen from plane j
    parents: list[int] = []
    for i in range(len(centres)):
        above = [j for j in range(len(centres)) if j != i and sides[j, i] > band and sides[i, j] < -band]
        parents.append(min(above, key=lambda j: float(sides[j, i])) if above else -1)
    return parents


def limit_tilts(
    centres: FloatArray, normals: FloatArray, limit_deg: float, band: float
) -> tuple[FloatArray, list[bool]]:
    """Normals clamped to ``limit_deg`` from their parents' (+Z for the base), parents first; and which were."""
    parents = _parents(centres, normals, band)
    out = normals.copy()
    clamped = [False] * len(normals)
    done: set[int] = set()
    while len(done) < len(normals):  # parents first; a cycle of parents (never seen) falls back to +Z
        ready = [i for i in range(len(normals)) if i not in done and (parents[i] < 0 or parents[i] in done)]
        for i in ready or [min(set(range(len(normals))) - done)]:
            reference = out[parents[i]] if parents[i] in done else _UP
            out[i], clamped[i] = _clamp(normals[i], reference, limit_deg)
            done.add(i)
    return out, clamped
