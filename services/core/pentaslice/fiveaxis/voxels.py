"""Octree voxelisation of an oriented point cloud at its leaf resolution, and the leaves' adjacency.

Only the leaf level of the octree is ever read by the supervoxel step (as in PCL's
``OctreePointCloudAdjacency`` / octree voxel centroid, whose leaves hold a centroid and a mean
normal), so the octree is stored as what its leaf level is: a hashed grid of occupied leaves with
integer keys. Sorting the packed keys once gives the lookup structure: a leaf's 26 neighbours are
found for all leaves at once with ``np.searchsorted``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice_contracts.errors import InputError, SettingsError

# 13 of the 26 neighbour offsets: the other 13 are their negatives, so each edge is found once.
_ALL_OFFSETS = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)], dtype=np.int64)
_HALF_OFFSETS = _ALL_OFFSETS[(_ALL_OFFSETS[:, 0] * 9 + _ALL_OFFSETS[:, 1] * 3 + _ALL_OFFSETS[:, 2]) > 0]

# Packed keys must stay inside int64 with room for the +-1 neighbour offsets.
_MAX_PACKED_CELLS = 2**62


def _readonly(array: NDArray[Any]) -> NDArray[Any]:
    array.flags.writeable = False
    return array


@dataclass(frozen=True)
class Voxels:
    """The occupied leaves of an octree over a point cloud.

    centroids: (v, 3) float64 mm, mean of each leaf's points; normals: (v, 3) float64 unit, mean
    of the points' normals renormalised; counts: (v,) int64 points per leaf; point_voxel: (n,)
    int64 leaf of every input point; keys: (v, 3) int64 integer leaf coordinates
    ``floor((p - origin) / resolution_mm)``, all >= 0, sorted lexicographically (x, then y, then z);
    origin: (3,) float64 mm; resolution_mm: leaf edge length.
    """

    centroids: FloatArray
    normals: FloatArray
    counts: IntArray
    point_voxel: IntArray
    keys: IntArray
    origin: FloatArray
    resolution_mm: float

    def __len__(self) -> int:
        return len(self.centroids)


def _check_cloud(points: FloatArray, normals: FloatArray) -> tuple[FloatArray, FloatArray]:
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InputError(f"a point cloud must be a non-empty (n, 3) array, got shape {pts.shape}")
    if nrm.shape != pts.shape:
        raise InputError(f"the cloud has {len(pts)} points but normals of shape {nrm.shape}: give one normal per point")
    if not (np.isfinite(pts).all() and np.isfinite(nrm).all()):
        raise InputError("the point cloud holds NaN or infinite coordinates or normals: remove those points")
    return pts, nrm


def _pack(keys: IntArray, dims: IntArray) -> IntArray:
    """One int64 code per (k, 3) key, +1 padded so the neighbour offsets never wrap around."""
    padded = keys + 1
    return np.asarray((padded[:, 0] * dims[1] + padded[:, 1]) * dims[2] + padded[:, 2], dtype=np.int64)


def _dims(keys: IntArray) -> IntArray:
    dims = np.asarray(keys.max(axis=0) + 3, dtype=np.int64)
    if int(dims[0]) * int(dims[1]) * int(dims[2]) >= _MAX_PACKED_CELLS:
        raise SettingsError("the voxel resolution is far too fine for the size of the part: choose a larger one")
    return dims


def voxelize(points: FloatArray, normals: FloatArray, resolution_mm: float) -> Voxels:
    """Bin ``points`` (n, 3) float64 mm with ``normals`` (n, 3) unit into leaves of ``resolution_mm``.

    Returns the occupied leaves only (see ``Voxels``). A leaf whose normals cancel out (the two
    sides of a wall thinner than a leaf) keeps the normal of its first point rather than none.
    """
    if not resolution_mm > 0.0:
        raise SettingsError(f"the voxel resolution must be positive, got {resolution_mm} mm")
    pts, nrm = _check_cloud(points, normals)
    origin = pts.min(axis=0)
    raw_keys = np.floor((pts - origin) / resolution_mm).astype(np.int64)
    codes = _pack(raw_keys, _dims(raw_keys))
    unique_codes, first, point_voxel, counts = np.unique(
        codes, return_index=True, return_inverse=True, return_counts=True
    )
    point_voxel = point_voxel.reshape(-1).astype(np.int64)
    count = len(unique_codes)
    sums = np.zeros((count, 3))
    np.add.at(sums, point_voxel, pts)
    normal_sums = np.zeros((count, 3))
    np.add.at(normal_sums, point_voxel, nrm)
    lengths = np.linalg.norm(normal_sums, axis=1)
    fallback = nrm[first] / np.maximum(np.linalg.norm(nrm[first], axis=1), 1e-300)[:, None]
    mean_normals = np.where(
        (lengths > 1e-9 * counts)[:, None], normal_sums / np.maximum(lengths, 1e-300)[:, None], fallback
    )
    return Voxels(
        centroids=_readonly(sums / counts[:, None]),
        normals=_readonly(mean_normals),
        counts=_readonly(counts.astype(np.int64)),
        point_voxel=_readonly(point_voxel),
        keys=_readonly(raw_keys[first]),
        origin=_readonly(origin.copy()),
        resolution_mm=float(resolution_mm),
    )


def voxel_adjacency(voxels: Voxels) -> IntArray:
    """Edges (e, 2) int64 between leaves that touch by a face, an edge or a corner (26-neighbourhood).

    Every undirected edge appears once, as (smaller index, larger index), rows sorted.
    """
    if len(voxels) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    dims = _dims(voxels.keys)
    codes = _pack(voxels.keys, dims)  # sorted, because the keys are (np.unique sorts the codes)
    steps = (_HALF_OFFSETS[:, 0] * dims[1] + _HALF_OFFSETS[:, 1]) * dims[2] + _HALF_OFFSETS[:, 2]
    targets = codes[None, :] + steps[:, None]
    found = np.searchsorted(codes, targets).clip(max=len(codes) - 1)
    hit = codes[found] == targets
    sources = np.broadcast_to(np.arange(len(codes), dtype=np.int64), targets.shape)
    edges = np.stack([sources[hit], found[hit]], axis=1)
    edges.sort(axis=1)
    return edges[np.lexsort((edges[:, 1], edges[:, 0]))]
