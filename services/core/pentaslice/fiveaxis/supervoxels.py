"""Supervoxels in the manner of VCCS (Papon et al. 2013, PCL's ``SupervoxelClustering``).

Seeds sit on a grid of the seed resolution; supervoxels then grow over the voxel adjacency graph
(flow constrained: a voxel can only join a supervoxel that already holds one of its neighbours),
breadth first from all seeds at once, each voxel joining the neighbouring supervoxel nearest by

    D = sqrt(w_c Dc^2 + w_s Ds^2 / (3 R_seed^2) + w_n Dn^2)

with Ds the distance from the supervoxel's centre and Dn = 1 - n . n_s. PCL uses 1 - |n . n_s|
because its normals are unoriented; ours are oriented outwards, and the signed form keeps a
supervoxel from wrapping round to the far side of a thin wall. Clouds here carry no colour, so
there is no w_c Dc term (the paper's w_c is 0 too) and no setting for it. After each growth
pass every supervoxel's centre and normal are recomputed from its voxels and it grows again
from the voxel nearest its new centre.

The growth is vectorised in rounds instead of PCL's per-voxel queue: in each round every voxel
next to one that changed hands in the previous round considers the supervoxels of those
neighbours and takes the best one if it beats its current owner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pentaslice.fiveaxis.voxels import Voxels, voxel_adjacency, voxelize
from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice_contracts.errors import InputError
from pentaslice_contracts.settings import FiveAxisSettings

# Growth passes: the first from the seeds, the others from recomputed centres (PCL refines twice).
GROWTH_PASSES = 3
# The automatic resolutions, as fractions of the cloud's bounding-box diagonal (issue 5).
AUTO_VOXEL_FRACTION = 1.0 / 100.0
AUTO_SEED_FRACTION = 1.0 / 25.0
# Caps that keep time and memory bounded whatever resolutions are asked for: beyond them the
# resolution is coarsened (and the coarser value reported in ``Supervoxels``).
MAX_VOXELS = 400_000
MAX_SEEDS = 6_000
# Points whose nearest-neighbour distance estimates the cloud's spacing, and the finest leaf
# as a multiple of it: at 1.5 a sparse cloud (2,000-5,000 points on a 50 mm Y) segments as a
# dense one does more often than at 1 or 2.
SPACING_SAMPLE = 2_000
VOXEL_SPACING_RATIO = 1.5
# A seed needs a supervoxel's worth of voxels round it to be kept (PCL: 5 % of the disc of radius
# R_seed / 2 in leaves): fewer means it sits on an isolated speck of noise.
SEED_SUPPORT_FRACTION = 0.05


@dataclass(frozen=True)
class Supervoxels:
    """Supervoxels of an oriented cloud.

    centroids: (s, 3) float64 mm, mean of each supervoxel's points; normals: (s, 3) float64 unit,
    mean of its points' normals renormalised; point_counts: (s,) int64; point_label: (n,) int64
    supervoxel of every input point; adjacency: (e, 2) int64 pairs (i < j) of supervoxels whose
    voxels touch; voxel_resolution_mm, seed_resolution_mm: the resolutions actually used.
    voxels: the leaves grown over; voxel_label: (v,) int64 supervoxel of every leaf; voxel_edges:
    (f, 2) int64 the leaves' adjacency (``voxel_adjacency``).
    """

    centroids: FloatArray
    normals: FloatArray
    point_counts: IntArray
    point_label: IntArray
    adjacency: IntArray
    voxel_resolution_mm: float
    seed_resolution_mm: float
    voxels: Voxels
    voxel_label: IntArray
    voxel_edges: IntArray

    def __len__(self) -> int:
        return len(self.centroids)


def _weighted_means(
    labels: IntArray, count: int, weights: IntArray, positions: FloatArray, normals: FloatArray
) -> tuple[FloatArray, FloatArray, IntArray]:
    """Count-weighted centre (count, 3), renormalised mean normal (count, 3) and weight per label."""
    mass = weights.astype(np.float64)
    total = np.bincount(labels, weights=mass, minlength=count)
    sums = [np.bincount(labels, weights=mass * positions[:, k], minlength=count) for k in range(3)]
    centre: FloatArray = np.stack(sums, axis=1) / np.maximum(total, 1.0)[:, None]
    sums = [np.bincount(labels, weights=mass * normals[:, k], minlength=count) for k in range(3)]
    direction: FloatArray = np.stack(sums, axis=1)
    length = np.linalg.norm(direction, axis=1)
    direction = np.where((length > 1e-12)[:, None], direction / np.maximum(length, 1e-300)[:, None], [0.0, 0.0, 1.0])
    return centre, direction, np.rint(total).astype(np.int64)


def _nearest_in_group(groups: IntArray, distances: FloatArray, count: int) -> IntArray:
    """Index of the smallest distance in each group 0..count-1 (-1 for an empty group)."""
    order = np.lexsort((distances, groups))
    first = np.ones(len(order), dtype=bool)
    first[1:] = groups[order][1:] != groups[order][:-1]
    out = np.full(count, -1, dtype=np.int64)
    out[groups[order][first]] = order[first]
    return out


def _seeds(voxels: Voxels, seed_resolution_mm: float) -> IntArray:
    """One seed voxel per occupied seed-grid cell: the voxel nearest the centroid of the cell's voxels."""
    cells = np.floor((voxels.centroids - voxels.origin) / seed_resolution_mm).astype(np.int64)
    _, cell = np.unique(cells, axis=0, return_inverse=True)
    cell = cell.reshape(-1)
    cell_count = int(cell.max()) + 1
    centre, _, _ = _weighted_means(cell, cell_count, voxels.counts, voxels.centroids, voxels.normals)
    gap = np.linalg.norm(voxels.centroids - centre[cell], axis=1)
    seeds = _nearest_in_group(cell, gap, cell_count)
    radius = 0.5 * seed_resolution_mm
    needed = SEED_SUPPORT_FRACTION * np.pi * (radius / voxels.resolution_mm) ** 2
    around = cKDTree(voxels.centroids).query_ball_point(voxels.centroids[seeds], radius, return_length=True)
    kept = seeds[np.asarray(around) >= needed]
    return kept if len(kept) else seeds[:1]


def _grow(
    voxels: Voxels,
    edges: IntArray,
    seeds: IntArray,
    centres: FloatArray,
    normals: FloatArray,
    weights: tuple[float, float],
) -> IntArray:
    """Labels (v,) int64 after flow-constrained growth from ``seeds`` with the given supervoxel features.

    ``edges`` are the voxel adjacency in both directions (sorted by source); ``weights`` are
    (w_s / (3 R_seed^2), w_n): the squared distance D^2 is compared, which orders like D.
    """
    spatial, normal = weights

    def distance_squared(voxel: IntArray, label: IntArray) -> FloatArray:
        ds = np.sum((voxels.centroids[voxel] - centres[label]) ** 2, axis=1)
        dn = 1.0 - np.sum(voxels.normals[voxel] * normals[label], axis=1)
        result: FloatArray = spatial * ds + normal * dn * dn
        return result

    count = len(voxels)
    label = np.full(count, -1, dtype=np.int64)
    best = np.full(count, np.inf)
    label[seeds] = np.arange(len(seeds))
    best[seeds] = distance_squared(seeds, label[seeds])
    changed = seeds
    starts = np.searchsorted(edges[:, 0], np.arange(count + 1))
    while len(changed):
        # Edges leaving the voxels that changed hands last round, gathered without a Python loop.
        lengths = starts[changed + 1] - starts[changed]
        offsets = np.repeat(starts[changed] - np.cumsum(lengths) + lengths, lengths) + np.arange(lengths.sum())
        source, target = edges[offsets, 0], edges[offsets, 1]
        claim = label[source]
        d2 = distance_squared(target, claim)
        better = (d2 < best[target]) & (claim != label[target])
        target, claim, d2 = target[better], claim[better], d2[better]
        order = np.lexsort((d2, target))
        first = np.ones(len(order), dtype=bool)
        first[1:] = target[order][1:] != target[order][:-1]
        winners = order[first]
        changed = target[winners]
        label[changed] = claim[winners]
        best[changed] = d2[winners]
    return label


def _adopt_unreached(labels: IntArray, voxels: Voxels, centres: FloatArray) -> IntArray:
    """Voxels no seed could reach (specks cut off from the rest) join the nearest supervoxel centre."""
    lost = labels < 0
    if lost.any():
        labels = labels.copy()
        labels[lost] = cKDTree(centres).query(voxels.centroids[lost])[1]
    return labels


def point_spacing(points: FloatArray, rng: np.random.Generator) -> float:
    """The distance (mm) within which nine points in ten have a neighbour, from a sample of the cloud."""
    sample = points[rng.choice(len(points), min(len(points), SPACING_SAMPLE), replace=False)]
    distances = cKDTree(points).query(sample, k=2)[0][:, 1]
    return float(np.percentile(distances, 90))


def resolve_resolutions(points: FloatArray, settings: FiveAxisSettings) -> tuple[float, float]:
    """Voxel and seed resolution (mm) from the settings, None meaning a fraction of the diagonal.

    The voxel is kept no finer than about the cloud's point spacing: finer leaves would not touch
    each other and growth over their adjacency would stall. The seed spacing is kept at least twice
    the voxel size, else a supervoxel is one voxel.
    """
    points = np.asarray(points, dtype=np.float64)
    diagonal = float(np.linalg.norm(np.ptp(points, axis=0)))
    if not diagonal > 0.0:
        raise InputError("all points of the cloud coincide: there is no part to segment")
    voxel = settings.voxel_resolution_mm or diagonal * AUTO_VOXEL_FRACTION
    voxel = max(voxel, VOXEL_SPACING_RATIO * point_spacing(points, np.random.default_rng(0)))
    seed = settings.seed_resolution_mm or diagonal * AUTO_SEED_FRACTION
    return voxel, max(seed, 2.0 * voxel)


def _bounded_voxels(points: FloatArray, normals: FloatArray, resolution_mm: float) -> Voxels:
    voxels = voxelize(points, normals, resolution_mm)
    while len(voxels) > MAX_VOXELS:
        # A surface's leaf count goes with 1 / resolution^2.
        resolution_mm *= 1.05 * float(np.sqrt(len(voxels) / MAX_VOXELS))
        voxels = voxelize(points, normals, resolution_mm)
    return voxels


def supervoxels(points: FloatArray, normals: FloatArray, settings: FiveAxisSettings) -> Supervoxels:
    """VCCS supervoxels of ``points`` (n, 3) float64 mm with outward unit ``normals`` (n, 3)."""
    voxel_res, seed_res = resolve_resolutions(points, settings)
    voxels = _bounded_voxels(points, normals, voxel_res)
    seed_res = max(seed_res, 2.0 * voxels.resolution_mm)
    seeds = _seeds(voxels, seed_res)
    while len(seeds) > MAX_SEEDS:
        seed_res *= 1.05 * float(np.sqrt(len(seeds) / MAX_SEEDS))
        seeds = _seeds(voxels, seed_res)
    pairs = voxel_adjacency(voxels)
    both = np.concatenate([pairs, pairs[:, ::-1]])
    both = both[np.argsort(both[:, 0], kind="stable")]
    weights = (settings.spatial_weight / (3.0 * seed_res**2), settings.normal_weight)
    centres, directions = voxels.centroids[seeds], voxels.normals[seeds]
    labels = np.zeros(len(voxels), dtype=np.int64)
    point_counts = np.zeros(0, dtype=np.int64)
    for _ in range(GROWTH_PASSES):
        labels = _adopt_unreached(_grow(voxels, both, seeds, centres, directions, weights), voxels, centres)
        _, labels = np.unique(labels, return_inverse=True)  # drop supervoxels that lost every voxel
        labels = labels.reshape(-1)
        count = int(labels.max()) + 1
        centres, directions, point_counts = _weighted_means(
            labels, count, voxels.counts, voxels.centroids, voxels.normals
        )
        # The next pass grows from the voxel nearest each recomputed centre.
        seeds = _nearest_in_group(labels, np.linalg.norm(voxels.centroids - centres[labels], axis=1), count)
    link = labels[pairs]
    link = link[link[:, 0] != link[:, 1]]
    link.sort(axis=1)
    adjacency = np.unique(link, axis=0) if len(link) else np.zeros((0, 2), dtype=np.int64)
    result = Supervoxels(
        centroids=centres,
        normals=directions,
        point_counts=point_counts,
        point_label=labels[voxels.point_voxel],
        adjacency=adjacency.astype(np.int64),
        voxel_resolution_mm=voxels.resolution_mm,
        seed_resolution_mm=float(seed_res),
        voxels=voxels,
        voxel_label=labels,
        voxel_edges=pairs,
    )
    arrays = (
        result.centroids,
        result.normals,
        result.point_counts,
        result.point_label,
        result.adjacency,
        labels,
        pairs,
    )
    for array in arrays:
        array.flags.writeable = False
    return result
