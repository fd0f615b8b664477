"""Point-cloud preprocessing for the five-axis segmentation: outliers, one body, outward unit normals.

``prepare_cloud`` is the entry: it drops non-finite rows and statistical outliers, refuses clouds
that are too sparse or hold several bodies, and returns normals that are consistently oriented and
point out of the solid, estimating them when the input has none.

Orientation always runs on the plain PCA normals of the points (the guide): they bend smoothly
round sharp edges, which lets signs propagate across them (``fiveaxis.orientation``). The normals
returned (sharp-edge PCA normals, or the file's own) then take their signs from the oriented guide.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pentaslice.fiveaxis.orientation import (
    Neighbours,
    check_orientation,
    knn,
    orient_along_tree,
    subset,
    violated_share,
)
from pentaslice.geometry.types import FloatArray, PointCloud
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.settings import FiveAxisSettings

_LINK_SPACINGS = 4.0
"""Neighbours further apart than this many spacings (of the denser of the two) are not joined into one body."""
_SPECK_RATIO = 0.005
"""Pieces with fewer than this share of the points are specks, dropped like outliers."""
_INCONSISTENT_RATIO = 0.05
"""Given normals are re-oriented when more confident neighbour pairs than this disagree in sign."""
_SPARE_NEIGHBOURS = 4
_FLATTER_RATIO = 0.25
_MAX_TURN_COS = 0.5
_SHIFT_ROUNDS = 2
_SURE_ALIGNMENT = 0.3
_ON_PLANE_RESIDUALS = 2.0
_CHUNK = 1 << 16

BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class PreparedCloud:
    """A cleaned cloud ready for voxelisation.

    cloud: points (n, 3) float64 mm with outward unit normals (n, 3). outliers_removed: points
    dropped as statistical outliers or as specks apart from the body. normals_estimated: the input
    had no normals (or unusable ones) and they come from PCA. normals_flipped: how many of the
    input's normals were reversed (0 when estimated). spacing_mm: median distance from a point to
    its nearest neighbour. warnings: what was repaired, for the job report.
    """

    cloud: PointCloud
    outliers_removed: int
    normals_estimated: bool
    normals_flipped: int
    spacing_mm: float
    warnings: tuple[str, ...]


def remove_outliers(points: FloatArray, neighbours: int, std_ratio: float) -> BoolArray:
    """(n,) bool keep mask: False for points whose mean distance to their ``neighbours`` nearest
    points exceeds the cloud's mean of that distance by more than ``std_ratio`` standard deviations.

    points: (n, 3) float64 mm.
    """
    return _outlier_mask(knn(points, neighbours), neighbours, std_ratio)


def estimate_normals(points: FloatArray, neighbours: int) -> FloatArray:
    """(n, 3) float64 unit normals from PCA of each point's ``neighbours`` nearest points; signs arbitrary.

    Near a sharp edge the normal comes from a neighbour's flatter neighbourhood, see
    :func:`_pca_normals`. points: (n, 3) float64 mm.
    """
    return _pca_normals(knn(points, neighbours))[1]


def orient_normals(points: FloatArray, normals: FloatArray, neighbours: int) -> FloatArray:
    """(n, 3) float64 ``normals`` with signs made consistent and pointing out of the solid.

    Signs come from the guide (plain PCA normals of the ``neighbours``-nearest graph) oriented by
    a minimum spanning tree (Hoppe et al. 1992), every connected piece turned outward by a vote of
    its convex-hull points. Raises MeshError when no consistent outward orientation exists (see
    ``orientation.check_orientation``). points, normals: (n, 3) float64 mm and unit vectors.
    """
    graph = knn(points, neighbours)
    guide = orient_along_tree(graph, _pca_normals(graph)[0])
    _, labels = connected_components(_adjacency(graph, np.inf), directed=False)
    for label in np.unique(labels):
        members = np.flatnonzero(labels == label)
        piece = knn(points[members], neighbours) if len(members) < len(points) else graph
        guide[members] = _outward("the cloud", piece, guide[members])
    return _aligned(graph, normals, guide)


def prepare_cloud(cloud: PointCloud, settings: FiveAxisSettings, name: str, workers: int = 1) -> PreparedCloud:
    """Clean ``cloud`` (read from the file ``name``) and give it consistent outward normals; its
    neighbour search runs on ``workers`` threads.

    Raises MeshError when it has fewer than ``settings.min_points`` points, holds several bodies,
    or has no consistent outward orientation (an open sheet, or points too noisy to orient).
    """
    points, normals = cloud.points, cloud.normals
    finite = np.isfinite(points).all(axis=1)
    if normals is not None:
        finite &= np.isfinite(normals).all(axis=1)
    notes = [] if finite.all() else [f"{name}: {np.count_nonzero(~finite):,} non-finite points were dropped."]
    points, normals = points[finite], None if normals is None else normals[finite]
    if normals is not None:
        lengths = np.linalg.norm(normals, axis=1)
        if (lengths < 1e-9).any():
            notes.append(f"{name}: some normals have zero length, so all were estimated from the points instead.")
            normals = None
        else:
            normals = normals / lengths[:, None]
    _check_count(name, len(points), settings.min_points)
    # One query serves both graphs: a few spare neighbours stand in for the outliers dropped.
    first = knn(points, max(settings.outlier_neighbours, settings.normal_neighbours) + _SPARE_NEIGHBOURS, workers)
    keep = _outlier_mask(first, settings.outlier_neighbours, settings.outlier_std_ratio)
    graph = subset(first, keep, settings.normal_neighbours)
    body = _single_body(name, graph)
    keep[np.flatnonzero(keep)[~body]] = False
    graph = subset(graph, body, settings.normal_neighbours)
    _check_count(name, len(graph.points), settings.min_points)
    given = None if normals is None else normals[keep]
    oriented, estimated, flipped = _outward_normals(name, graph, given, notes)
    return PreparedCloud(
        PointCloud(graph.points, oriented),
        int(len(points) - np.count_nonzero(keep)),
        estimated,
        flipped,
        float(np.median(graph.distances[:, 1])),
        tuple(notes),
    )


def _check_count(name: str, count: int, minimum: int) -> None:
    if count < minimum:
        raise MeshError(
            f"{name} has only {count:,} points; five-axis segmentation needs at least {minimum:,}:"
            " sample the surface more densely"
        )


def _outlier_mask(graph: Neighbours, neighbours: int, std_ratio: float) -> BoolArray:
    mean_distance = graph.distances[:, 1 : neighbours + 1].mean(axis=1)
    limit = mean_distance.mean() + std_ratio * mean_distance.std()
    keep: BoolArray = mean_distance <= limit
    return keep


def _pca_normals(graph: Neighbours) -> tuple[FloatArray, FloatArray]:
    """(plain, sharp): (n, 3) float64 unit PCA normals, signs arbitrary.

    plain: the smallest-eigenvalue eigenvector of each point's own neighbourhood. Near a sharp
    edge that neighbourhood straddles both faces and its plane tilts between them. sharp: there,
    the plane of a nearby neighbourhood that is much flatter (surface variation under a quarter of
    the point's own, normal within 60 degrees) and that the point lies on as closely as that
    neighbourhood's own points do: one lying on the point's face. Each round looks one
    neighbour further, so planes reach points closer to the edge.
    """
    count = len(graph.points)
    plain, centres = np.empty((count, 3)), np.empty((count, 3))
    variation, residual = np.empty(count), np.empty(count)
    for start in range(0, count, _CHUNK):
        part = slice(start, start + _CHUNK)
        around = graph.points[graph.indices[part]]  # (c, k + 1, 3): the point and its neighbours
        centres[part] = around.mean(axis=1)
        around -= centres[part, None, :]
        values, vectors = np.linalg.eigh(np.einsum("cki,ckj->cij", around, around))  # ascending
        plain[part] = vectors[:, :, 0]
        variation[part] = values[:, 0] / np.maximum(values.sum(axis=1), 1e-300)
        residual[part] = np.sqrt(np.maximum(values[:, 0], 0.0) / around.shape[1])
    source = np.arange(count)  # whose neighbourhood gives each point its plane
    plane_offset = np.einsum("ij,ij->i", centres, plain)
    for _ in range(_SHIFT_ROUNDS):
        candidates = source[graph.indices]  # (n, k + 1)
        flatter = variation[candidates] < _FLATTER_RATIO * variation[:, None]
        rows = np.flatnonzero(flatter.any(axis=1))  # only points near edges have a much flatter neighbour
        chosen = candidates[rows]
        normals = plain[chosen]  # (r, k + 1, 3)
        distance = np.einsum("rj,rkj->rk", graph.points[rows], normals) - plane_offset[chosen]
        usable = (
            flatter[rows]
            & (np.abs(distance) <= _ON_PLANE_RESIDUALS * residual[chosen] + 1e-9)
            & (np.abs(np.einsum("rkj,rj->rk", normals, plain[rows])) >= _MAX_TURN_COS)
        )
        score = np.where(usable, variation[chosen], np.inf)
        best = np.argmin(score, axis=1)
        lowest = score[np.arange(len(rows)), best]
        better = lowest < variation[source[rows]]
        source[rows[better]] = chosen[np.arange(len(rows)), best][better]
    return plain, plain[source]


def _adjacency(graph: Neighbours, link_spacings: float) -> coo_matrix:
    """Sparse (n, n) graph of neighbour pairs closer than ``link_spacings`` of the denser point's spacing."""
    count, columns = graph.indices.shape
    rows = np.repeat(np.arange(count), columns - 1)
    cols = graph.indices[:, 1:].ravel()
    nearest = graph.distances[:, 1]
    spacing = np.maximum(np.minimum(nearest[rows], nearest[cols]), np.median(nearest))
    near = (graph.distances[:, 1:].ravel() <= link_spacings * spacing) & (rows != cols)
    return coo_matrix((np.ones(np.count_nonzero(near), dtype=np.int8), (rows[near], cols[near])), (count, count))


def _single_body(name: str, graph: Neighbours) -> BoolArray:
    """(n,) bool: the points of the one body; specks are False. MeshError when there are several bodies."""
    pieces, labels = connected_components(_adjacency(graph, _LINK_SPACINGS), directed=False)
    sizes = np.bincount(labels, minlength=pieces)
    large = np.flatnonzero(sizes >= max(1.0, _SPECK_RATIO * len(labels)))
    if len(large) == 0:
        raise MeshError(
            f"{name} falls apart into {pieces:,} scattered pieces, none with {_SPECK_RATIO:.1%} of its points:"
            " sample the surface more densely"
        )
    if len(large) > 1:
        counts = sorted((int(size) for size in sizes[large]), reverse=True)
        shown = ", ".join(f"{size:,}" for size in counts[:5]) + (", ..." if len(counts) > 5 else "")
        raise MeshError(
            f"{name} holds {len(large)} separate bodies ({shown} points): five-axis segmentation works on one"
            " body at a time; print them as separate jobs"
        )
    body: BoolArray = labels == large[0]
    return body


def _outward(name: str, graph: Neighbours, oriented: FloatArray) -> FloatArray:
    """Consistently ``oriented`` (n, 3) normals turned outward; MeshError when that is undefined."""
    check = check_orientation(graph, oriented)
    if check.failure is not None:
        raise MeshError(f"{name} has no consistent normals: {check.failure}")
    return -oriented if check.flip_all else oriented


def _aligned(graph: Neighbours, normals: FloatArray, guide: FloatArray) -> FloatArray:
    """(n, 3) ``normals`` each reversed where it points against the oriented ``guide``.

    Where a normal is nearly perpendicular to the guide (a file's exact face normal right at a
    sharp edge, where the guide bends round it), its sign is taken from its neighbours instead.
    """
    dots = np.einsum("ij,ij->i", normals, guide)
    out: FloatArray = np.where((dots < 0.0)[:, None], -normals, normals)
    unsure = np.flatnonzero(np.abs(dots) < _SURE_ALIGNMENT)
    if len(unsure):
        around = graph.indices[unsure, 1:]
        weights = np.where(np.abs(dots[around]) >= _SURE_ALIGNMENT, 1.0, 0.0)
        votes = (np.einsum("uj,ukj->uk", out[unsure], out[around]) * weights).sum(axis=1)
        out[unsure[votes < 0.0]] *= -1.0
    return out


def _outward_normals(
    name: str, graph: Neighbours, given: FloatArray | None, notes: list[str]
) -> tuple[FloatArray, bool, int]:
    """(outward normals (n, 3), estimated, flipped count) for the cleaned cloud; appends to ``notes``."""
    if given is not None and violated_share(graph, given) <= _INCONSISTENT_RATIO:
        check = check_orientation(graph, given)
        if check.failure is None and not check.flip_all:
            return given, False, 0
        if check.failure is None:
            notes.append(f"{name}: its normals pointed into the solid and were reversed.")
            return -given, False, len(given)
    plain, sharp = _pca_normals(graph)
    guide = _outward(name, graph, orient_along_tree(graph, plain))
    if given is not None:
        repaired = _aligned(graph, given, guide)
        if check_orientation(graph, repaired).failure is None:
            flipped = int(np.count_nonzero(np.einsum("ij,ij->i", repaired, given) < 0.0))
            notes.append(f"{name}: {flipped:,} normals pointed the wrong way and were reversed.")
            return repaired, False, flipped
        notes.append(f"{name}: its normals are inconsistent even after reorienting, so they were estimated.")
    return _aligned(graph, sharp, guide), True, 0
