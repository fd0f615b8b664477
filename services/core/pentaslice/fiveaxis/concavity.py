"""Concave joints between branches: segmentation planes from the concave adjacencies of supervoxels.

Adjacent supervoxels with centroids P1, P2, outward normals n1, n2 and d = (P1 - P2) / |P1 - P2|
meet in a concave fold when n1 . d - n2 . d < 0 (issue 5, step 3). The edge points of a joint
(``concave_edges``) form a ring round the branch's root, broken where it crosses flat faces.

Grouping: the rings of sibling branches share their crotch (in a Y, the fold between the arms
belongs to both arms' joints), and a branch's root is often several straight folds far apart (a
Y cut from a slab: the crotch and the outer bend, parallel lines 7 mm apart). K-means cannot put
a point in two groups, and a silhouette score picks one group per straight fold, a line that
fixes no plane; connected chains fail for the same reasons. So the grouping is a multi-model
RANSAC: planes through three edge points (half of them neighbours), refined by total least
squares on their inliers, chosen greedily by the edge points they explain that no chosen plane
explains yet, inliers being shared. An edge point supports a plane only where its fold runs
along the plane, not across it. A chosen plane's group is every edge point within a wider band
and the plane is refitted to it: the ring round a round branch is a saddle (up to 0.65 seed off
its plane). Edge points no chosen plane explains are the noise RANSAC drops (group -1).

A hypothesis is penalised for the edge points it leaves beyond itself on the branch's side,
within the reach of its own ring: a plane through the two outer bends of a Y explains as many
points as one through a bend and the crotch, but leaves the crotch on its child side: the piece
it would cut off is still two branches.

Planes are fitted by total least squares (SVD), not by the paper's normal equations for
z = ax + by + c: those measure residuals along Z only, so the plane depends on how the part
stands on the bed, is biased for the steep joints of side branches (a branch leaning 55 degrees
from a cylinder: 47.5 degrees by total least squares on the exact fold, 41.7 by the normal
equations) and fails for vertical planes. A group along one straight fold (the inner corner of a
Γ) fixes only the plane's axis: its normal is then the bisector of the two faces meeting there,
from the normals of the leaves just off the fold (``_face_bisector``), or the pairs' n1 - n2.

A second reading of the same edge points, one plane per separate straight fold of a group
(``fold_planes``), is offered for the segmentation to try when the first does not print.

Orientation and tilt limits: ``joint_tilts``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from pentaslice.fiveaxis.joint_tilts import base_point, limit_tilts, orient_normals, signed_distances
from pentaslice.fiveaxis.supervoxels import Supervoxels, supervoxels
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.fiveaxis.voxels import Voxels
from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice_contracts.settings import FiveAxisSettings

BoolArray = NDArray[np.bool_]

# n1 . d - n2 . d is -2 sin(beta / 2) for two faces folded by beta: 10 degrees (LCCP's default
# concavity tolerance) separates folds from the scatter of supervoxel normals on smooth or
# noisy surfaces, whose neighbours differ by a few degrees either way.
CONCAVE_TOLERANCE = 2.0 * float(np.sin(np.radians(5.0)))
FACE_OFF_FOLD_BANDS = (0.5, 2.0)
"""Leaves this many inlier bands off a straight fold sample the two faces meeting there, not the fold."""
MIN_FACE_LEAVES = 12
# A hypothesis's inliers lie within this many seed resolutions of it: half a seed is four leaves,
# room for the leaf-sized scatter of edge points, and far from the parallel fold of a
# neighbouring joint (the two folds of a Y's arm are three seeds apart).
INLIER_BAND_SEEDS = 0.5
# A chosen plane explains the points within twice its band: they are not offered to another.
COVER_BANDS = 2.0
# Edge points this many bands beyond a hypothesis on its child side count against it, each
# weighing as much as three points it explains (one stray fold must outweigh a good fit).
PENALTY_ZONE_BANDS = 2.0
PENALTY_WEIGHT = 3.0
# A chosen plane's group: the points within this many bands of it (a saddle-shaped ring fits),
# refitted this many times.
GROUP_BANDS = 2.0
GROUP_ROUNDS = 2
# An edge point supports a plane only where its fold runs within 30 degrees of the plane: a
# joint's plane runs along its ring, while a plane that slices across folds (through halves of
# two rings) would otherwise collect points too.
FOLD_CROSSING = float(np.sin(np.radians(30.0)))
# Weight of already explained points when ranking planes that each explain enough new ones.
SHARED_WEIGHT = 0.25
# Fewest new edge points for a plane: a fold two seeds long (about one point per leaf along a
# fold), and never fewer than a handful.
MIN_FOLD_SEEDS = 2.0
MIN_PLANE_POINTS = 6
MAX_FOLD_PLANES = 8
"""More separate straight folds than this are not read fold by fold: each plane is a cut to try."""
HYPOTHESES = 600
REFINE_ROUNDS = 2
LOCAL_NEIGHBOURS = 24
# Hypotheses are scored on at most this many edge points (a random subset), bounding memory.
MAX_SCORED_POINTS = 4_000


@dataclass(frozen=True)
class ConcaveJoints:
    """The concave joints of a cloud.

    planes: one segmentation plane per joint (kind "concave", normal into the branch, see the
    module doc); edge_points: (m, 3) float64 mm on the concave folds (``concave_edges``);
    groups: (m,) int64 plane of each edge point (the nearest of those that explain it), -1 when
    no plane explains it; clamped: per plane, whether its normal was tilted back to the tilt limit;
    fitted_normals: (k, 3) float64 unit, the planes' normals as fitted, before the tilt limit;
    supervoxels: how many supervoxels there were; voxel_resolution_mm, seed_resolution_mm: the resolutions used.
    fold_planes: the other reading of the same joints, one plane per separate straight fold
    (``_fold_planes``): empty when no plane's group holds separate straight folds, or too many.
    """

    planes: tuple[CutPlane, ...]
    edge_points: FloatArray
    groups: IntArray
    clamped: tuple[bool, ...]
    fitted_normals: FloatArray
    supervoxels: int
    voxel_resolution_mm: float
    seed_resolution_mm: float
    fold_planes: tuple[CutPlane, ...] = ()


def _folded(centroids: FloatArray, normals: FloatArray, pairs: IntArray) -> BoolArray:
    """Mask (e,) bool: the pairs (e, 2) of rows of ``centroids`` / ``normals`` that are concave (module doc)."""
    gap = centroids[pairs[:, 0]] - centroids[pairs[:, 1]]
    length = np.linalg.norm(gap, axis=1)
    convexity = np.sum((normals[pairs[:, 0]] - normals[pairs[:, 1]]) * gap, axis=1) / np.maximum(length, 1e-300)
    result: BoolArray = (convexity < -CONCAVE_TOLERANCE) & (length > 0.0)
    return result


@dataclass(frozen=True)
class Folds:
    """Edge points on concave folds: points (m, 3) float64 mm; per point, of its supervoxel pair,
    bisectors (m, 3) unit n1 - n2 (sign arbitrary) and tangents (m, 3) unit n1 x n2, the fold's
    direction (sign arbitrary)."""

    points: FloatArray
    bisectors: FloatArray
    tangents: FloatArray


def concave_edges(cells: Supervoxels) -> Folds:
    """Edge points on the concave folds of ``cells``, with the bisector and direction of each one's fold.

    The paper puts one edge point at (P1 + P2) / 2 of each concave pair. Those midpoints lie up
    to half a seed off the fold and number only a few per fold, too few and too loose to fit the
    ring of a thin branch (a 10 mm fold gives four). Here the pair only decides where a fold is;
    its points are the midpoints of the touching leaves on either side of the boundary between
    the two supervoxels, which lies on the fold because the supervoxels grow by normals, thinned
    to one point per leaf so that a ring is sampled evenly along its length.
    """
    concave = _folded(cells.centroids, cells.normals, cells.adjacency)
    if not concave.any():
        return Folds(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    pairs = cells.adjacency[concave]
    count = len(cells)
    pair_code = pairs[:, 0] * count + pairs[:, 1]
    order = np.argsort(pair_code)
    labels = np.sort(cells.voxel_label[cells.voxel_edges], axis=1)
    edge_code = labels[:, 0] * count + labels[:, 1]
    at = np.searchsorted(pair_code[order], edge_code).clip(max=len(order) - 1)
    hit = (pair_code[order][at] == edge_code) & (labels[:, 0] != labels[:, 1])
    leaves = cells.voxels
    hit &= _folded(leaves.centroids, leaves.normals, cells.voxel_edges)
    points = 0.5 * (leaves.centroids[cells.voxel_edges[hit, 0]] + leaves.centroids[cells.voxel_edges[hit, 1]])
    which = pairs[order][at[hit]]
    n1, n2 = cells.normals[which[:, 0]], cells.normals[which[:, 1]]
    bisectors, tangents = n1 - n2, np.cross(n1, n2)
    bisectors /= np.maximum(np.linalg.norm(bisectors, axis=1), 1e-300)[:, None]
    tangents /= np.maximum(np.linalg.norm(tangents, axis=1), 1e-300)[:, None]
    cell = np.floor((points - leaves.origin) / leaves.resolution_mm).astype(np.int64)
    _, first, inverse, per_cell = np.unique(cell, axis=0, return_index=True, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    thinned = np.stack([np.bincount(inverse, weights=points[:, k]) for k in range(3)], axis=1) / per_cell[:, None]
    return Folds(thinned, bisectors[first], tangents[first])


def _hypotheses(points: FloatArray, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """Planes (centres (h, 3), unit normals (h, 3)) through three edge points, half of them neighbours."""
    count = len(points)
    first = rng.integers(0, count, size=(HYPOTHESES, 3))
    local = HYPOTHESES // 2
    k = min(LOCAL_NEIGHBOURS, count)
    neighbours = cKDTree(points).query(points, k=k)[1].reshape(count, k)
    pick = rng.integers(0, k, size=(local, 2))
    first[:local, 1] = neighbours[first[:local, 0], pick[:, 0]]
    first[:local, 2] = neighbours[first[:local, 0], pick[:, 1]]
    a, b, c = points[first[:, 0]], points[first[:, 1]], points[first[:, 2]]
    normal = np.cross(b - a, c - a)
    size = np.linalg.norm(normal, axis=1)
    span = np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - a, axis=1)
    good = size > 1e-3 * np.maximum(span, 1e-300)
    return a[good], normal[good] / size[good][:, None]


def _along(folds: Folds, centres: FloatArray, normals: FloatArray, band: float) -> BoolArray:
    """Mask (h, m): the edge points within ``band`` of each plane whose fold runs in it, not across it."""
    runs_in = np.abs(normals @ folds.tangents.T) <= FOLD_CROSSING
    result: BoolArray = (np.abs(signed_distances(folds.points, centres, normals)) <= band) & runs_in
    return result


def _refine(folds: Folds, centres: FloatArray, normals: FloatArray, band: float) -> tuple[FloatArray, FloatArray]:
    """Total-least-squares refit of every hypothesis to its inliers, all at once."""
    origin = folds.points.mean(axis=0)  # centred, so the scatter matrices lose no precision
    points, centres = folds.points - origin, centres - origin
    folds = Folds(points, folds.bisectors, folds.tangents)
    outer = (points[:, :, None] * points[:, None, :]).reshape(len(points), 9)
    for _ in range(REFINE_ROUNDS):
        inliers = _along(folds, centres, normals, band)
        weight = inliers.astype(np.float64)
        count = weight.sum(axis=1)
        enough = count >= 3
        mean = (weight @ points) / np.maximum(count, 1.0)[:, None]
        scatter = ((weight @ outer) / np.maximum(count, 1.0)[:, None]).reshape(-1, 3, 3)
        scatter -= mean[:, :, None] * mean[:, None, :]
        _, vectors = np.linalg.eigh(scatter)
        centres = np.where(enough[:, None], mean, centres)
        normals = np.where(enough[:, None], vectors[:, :, 0], normals)
    return centres + origin, normals


def _penalties(
    points: FloatArray, centres: FloatArray, normals: FloatArray, inliers: BoolArray, band: float
) -> FloatArray:
    """Per hypothesis (h,), the edge points it leaves on its child side within the reach of its own ring."""
    sides = signed_distances(points, centres, normals)
    squared = np.sum(points**2, axis=1)[None] - 2.0 * centres @ points.T + np.sum(centres**2, axis=1)[:, None]
    lateral = np.sqrt(np.maximum(squared - sides * sides, 0.0))
    reach = np.where(inliers, lateral, 0.0).max(axis=1)[:, None]
    beyond = (sides > PENALTY_ZONE_BANDS * band) & (sides <= reach) & (lateral <= reach) & ~inliers
    result: FloatArray = beyond.sum(axis=1).astype(np.float64)
    return result


def _choose(explained: BoolArray, near: BoolArray, penalties: FloatArray, least: float) -> list[int]:
    """Greedy cover: the hypotheses that explain the most edge points no chosen one explains yet.

    ``explained`` (h, m): the points each hypothesis explains; ``near`` (h, m): the points it
    takes out of play once chosen, every point near it whichever way its fold runs.
    """
    covered = np.zeros(explained.shape[1], dtype=bool)
    total = explained.sum(axis=1)
    chosen: list[int] = []
    while True:
        fresh = (explained & ~covered).sum(axis=1)
        new = fresh - PENALTY_WEIGHT * penalties
        # Among the planes that explain enough new points, shared points count for something:
        # of two planes through the same bend, the one that also runs through the crotch (the
        # rest of the branch's ring) wins.
        score = np.where(new >= least, new + SHARED_WEIGHT * (total - fresh), -np.inf)
        best = int(np.argmax(score))
        if not np.isfinite(score[best]):
            return chosen
        chosen.append(best)
        covered |= near[best]


def _fit(points: FloatArray, bisectors: FloatArray, band: float, leaves: Voxels) -> tuple[FloatArray, FloatArray]:
    """Plane (centre, unit normal) through ``points`` (k, 3); a straight group takes its fold's bisector."""
    centre = points.mean(axis=0)
    _, _, axes = np.linalg.svd(points - centre, full_matrices=False)
    if not _straight(points, band):
        return centre, axes[2]
    line = axes[0]
    principal = _face_bisector(points, centre, line, band, leaves)
    if principal is None:
        _, _, across = np.linalg.svd(bisectors, full_matrices=False)  # the sign of n1 - n2 is arbitrary
        principal = across[0]
    normal = principal - np.dot(principal, line) * line
    length = float(np.linalg.norm(normal))
    return centre, normal / length if length > 1e-9 else axes[2]


def _face_bisector(
    points: FloatArray, centre: FloatArray, line: FloatArray, band: float, leaves: Voxels
) -> FloatArray | None:
    """The bisector of the two faces that meet at a straight fold (unit, sign arbitrary), or None.

    The supervoxels that pair across a fold average their normals over both faces where they
    straddle it, which on a noisy scan tilts n1 - n2 by several degrees. The leaves a little off
    the fold lie on one face or the other: their normals gather at the two face normals a and b,
    so their spread runs along a - b, the bisector.
    """
    rel = leaves.centroids - centre
    along = rel @ line
    reach = np.abs((points - centre) @ line).max()
    off = np.linalg.norm(rel - along[:, None] * line, axis=1)
    low, high = FACE_OFF_FOLD_BANDS
    near = (np.abs(along) <= reach) & (off >= low * band) & (off <= high * band)
    if np.count_nonzero(near) < MIN_FACE_LEAVES:
        return None
    normals = leaves.normals[near]
    _, _, axes = np.linalg.svd(normals - normals.mean(axis=0), full_matrices=False)
    result: FloatArray = axes[0]
    return result


def concave_joints(points: FloatArray, normals: FloatArray, settings: FiveAxisSettings) -> ConcaveJoints:
    """Segmentation planes at the concave joints of ``points`` (n, 3) float64 mm with outward unit ``normals`` (n, 3).

    Supervoxels by ``settings`` (resolutions, weights), then the steps of the module doc; planes
    are limited to ``settings.tilt_limit_deg``.
    """
    points = np.asarray(points, dtype=np.float64)
    cells = supervoxels(points, normals, settings)
    folds = concave_edges(cells)
    edge_points = folds.points
    planes: list[CutPlane] = []
    clamped: list[bool] = []
    fitted = np.zeros((0, 3))
    groups = np.full(len(edge_points), -1, dtype=np.int64)
    alternative: list[CutPlane] = []
    if len(edge_points) >= MIN_PLANE_POINTS:
        base = base_point(points)
        planes, clamped, fitted, groups = _planes(folds, cells, base, settings)
        alternative = _fold_planes(folds, groups, planes, fitted, cells, base, settings)
    for array in (edge_points, groups, fitted):
        array.flags.writeable = False
    return ConcaveJoints(
        planes=tuple(planes),
        edge_points=edge_points,
        groups=groups,
        clamped=tuple(clamped),
        fitted_normals=fitted,
        supervoxels=len(cells),
        voxel_resolution_mm=cells.voxel_resolution_mm,
        seed_resolution_mm=cells.seed_resolution_mm,
        fold_planes=tuple(alternative),
    )


def _select(folds: Folds, cells: Supervoxels, base: FloatArray, band: float) -> tuple[FloatArray, FloatArray]:
    """Centres (k, 3) and normals (k, 3) of the chosen hypotheses (module doc), k >= 0."""
    rng = np.random.default_rng(0)  # the same cloud always gives the same planes
    kept = min(1.0, MAX_SCORED_POINTS / len(folds.points))
    if kept < 1.0:
        pick = rng.choice(len(folds.points), MAX_SCORED_POINTS, replace=False)
        folds = Folds(folds.points[pick], folds.bisectors[pick], folds.tangents[pick])
    centres, normals = _hypotheses(folds.points, rng)
    if not len(centres):  # all edge points on one line: the fold's own plane is the only one
        centre, normal = _fit(folds.points, folds.bisectors, band, cells.voxels)
        centres, normals = centre[None], normal[None]
    centres, normals = _refine(folds, centres, normals, band)
    normals = orient_normals(normals, centres, cells, base, band)
    penalties = _penalties(folds.points, centres, normals, _along(folds, centres, normals, band), band)
    least = MIN_FOLD_SEEDS * cells.seed_resolution_mm / cells.voxel_resolution_mm
    explained = _along(folds, centres, normals, COVER_BANDS * band)
    near = np.abs(signed_distances(folds.points, centres, normals)) <= COVER_BANDS * band
    chosen = _choose(explained, near, penalties, max(float(MIN_PLANE_POINTS), least * kept))
    return centres[chosen], normals[chosen]


def _planes(
    folds: Folds, cells: Supervoxels, base: FloatArray, settings: FiveAxisSettings
) -> tuple[list[CutPlane], list[bool], FloatArray, IntArray]:
    """The planes, their clamp flags, their normals before clamping and the group (m,) of every edge point."""
    points, bisectors = folds.points, folds.bisectors
    band = INLIER_BAND_SEEDS * cells.seed_resolution_mm
    centres, normals = _select(folds, cells, base, band)
    if not len(centres):
        return [], [], np.zeros((0, 3)), np.full(len(points), -1, dtype=np.int64)
    for _ in range(GROUP_ROUNDS):
        members = np.abs(signed_distances(points, centres, normals)) <= GROUP_BANDS * band
        fits = [_fit(points[mask], bisectors[mask], band, cells.voxels) for mask in members]
        centres = np.array([centre for centre, _ in fits])
        normals = np.array([normal for _, normal in fits])
    normals = orient_normals(normals, centres, cells, base, band)
    offsets = np.abs(signed_distances(points, centres, normals))
    members = offsets <= GROUP_BANDS * band
    groups = np.where(members.any(axis=0), np.where(members, offsets, np.inf).argmin(axis=0), -1).astype(np.int64)
    limited, clamped = limit_tilts(centres, normals, settings.tilt_limit_deg, band)
    distance = np.abs(signed_distances(points, centres, limited))
    planes = [
        CutPlane(
            point=centres[i],
            normal=limited[i],
            kind="concave",
            fitted_points=int(members[i].sum()),
            rms_mm=float(np.sqrt(np.mean(distance[i][members[i]] ** 2))),
        )
        for i in range(len(centres))
    ]
    return planes, clamped, normals, groups


def _fold_planes(
    folds: Folds,
    groups: IntArray,
    planes: list[CutPlane],
    fitted: FloatArray,
    cells: Supervoxels,
    base: FloatArray,
    settings: FiveAxisSettings,
) -> list[CutPlane]:
    """One plane per separate fold of every group that holds several, or [] when none does.

    ``planes``, ``fitted``: the groups' own planes and their normals before the tilt limit (``_planes``);
    a group that does not split keeps its plane.

    Folds far apart that lie in one plane make one group: the two sides of a Y's arm, which one
    cut frees, but also the four folds under a π's top bar, where a cut through all of them leaves
    the bar's overhanging ends facing down. Read fold by fold, each outer fold gets its own plane
    (the bisector of its faces, ``_fit``), which frees that end. Which reading prints is for the
    segmentation to judge; this only offers the second one.
    """
    band = INLIER_BAND_SEEDS * cells.seed_resolution_mm
    centres: list[FloatArray] = []
    normals: list[FloatArray] = []
    owned: list[IntArray] = []
    split = False
    for group in range(int(groups.max(initial=-1)) + 1):
        members = np.flatnonzero(groups == group)
        pieces = _separate_folds(folds.points[members], cells.seed_resolution_mm)
        if len(pieces) > 1 and not all(_straight(folds.points[members[p]], band) for p in pieces):
            pieces = [np.arange(len(members))]  # a ring broken by noise, not separate straight folds
        split |= len(pieces) > 1
        if len(pieces) == 1:
            centres.append(planes[group].point)
            normals.append(fitted[group])
            owned.append(members)
            continue
        for piece in pieces:
            at = members[piece]
            centre, normal = _fit(folds.points[at], folds.bisectors[at], band, cells.voxels)
            centres.append(centre)
            normals.append(normal)
            owned.append(at)
    if not split or len(centres) > MAX_FOLD_PLANES:
        return []
    centre_array = np.array(centres)
    oriented = orient_normals(np.array(normals), centre_array, cells, base, band)
    limited, _ = limit_tilts(centre_array, oriented, settings.tilt_limit_deg, band)
    planes = []
    for i, at in enumerate(owned):
        offsets = signed_distances(folds.points[at], centre_array[i : i + 1], limited[i : i + 1])
        rms = float(np.sqrt(np.mean(offsets**2)))
        planes.append(CutPlane(centre_array[i], limited[i], "concave", fitted_points=len(at), rms_mm=rms))
    return planes


def _straight(points: FloatArray, band: float) -> bool:
    """Whether ``points`` (k, 3) lie along one line, within the inlier band (``_fit``'s test)."""
    spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return bool(spread[1] / np.sqrt(len(points)) <= band)


def _separate_folds(points: FloatArray, link_mm: float) -> list[IntArray]:
    """Indices of the chains of ``points`` whose neighbours lie within ``link_mm``, each of MIN_PLANE_POINTS or more."""
    if len(points) < 2 * MIN_PLANE_POINTS:
        return [np.arange(len(points))]
    pairs = cKDTree(points).query_pairs(link_mm, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    count, labels = connected_components(graph, directed=False)
    chains = [np.flatnonzero(labels == k) for k in range(count)]
    kept = [c for c in chains if len(c) >= MIN_PLANE_POINTS]
    return kept if len(kept) > 1 else [np.arange(len(points))]
