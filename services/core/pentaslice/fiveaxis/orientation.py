"""Consistent, outward normal orientation of a point cloud, and the tests that it succeeded.

Signs are made consistent as Hoppe et al. (1992) do: neighbours on a smooth surface have normals
that agree (n_i . n_j > 0), and |n_i . n_j| is how sure that is, so signs are propagated from a
root along the minimum spanning tree of 1 - |n_i . n_j| over the k-nearest-neighbour graph: every
sign is decided by the surest chain of neighbours, which crosses a sharp edge where the PCA
normals bend round it. (A rule from the offset between neighbours, (n_i . d)(n_j . d) <= 0 across
a crease, was tried: on 0.05 mm noise it misjudged short pairs and turned whole faces inside out.)
Limitation: walls or gaps thinner than a neighbourhood look like one sheet.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import ConvexHull, QhullError, cKDTree

from pentaslice.geometry.types import FloatArray, IntArray

_CONFIDENT = 0.5
"""Neighbour pairs with |n_i . n_j| at least this count in the consistency share."""
_MAX_VIOLATED = 0.1
"""Orientation failed when more confident neighbour pairs than this still disagree."""
_HULL_SCORE = 0.3
"""A convex-hull point votes when its normal is within ~70 degrees of the hull's outward normal or its opposite."""
_MIN_HULL_AGREEMENT = 0.8
_MAX_OPEN_RATIO = 0.4
"""A closed surface's area-weighted normals sum to 0; an open sheet's to up to 1 (a flat one) of its area."""
_EDGE_CHUNK = 1 << 20


@dataclass(frozen=True)
class Neighbours:
    """The k-nearest-neighbour graph of a cloud.

    points: (n, 3) float64 mm. distances, indices: (n, k + 1) float64 mm and int64, ascending;
    column 0 is the point itself (or a duplicate of it).
    """

    points: FloatArray
    distances: FloatArray
    indices: IntArray

    @cached_property
    def pairs(self) -> tuple[IntArray, IntArray]:
        """(first, second): every neighbour pair once, first < second, each (e,) int64."""
        count, columns = self.indices.shape
        rows = np.repeat(np.arange(count, dtype=np.int64), columns - 1)
        cols = self.indices[:, 1:].ravel()
        low, high = np.minimum(rows, cols), np.maximum(rows, cols)
        keys = low[low != high] * count + high[low != high]
        keys.sort()  # np.unique hashes int64 several times slower than a SIMD sort
        keys = keys[np.concatenate([keys[:1] == keys[:1], keys[1:] != keys[:-1]])]
        return keys // count, keys % count


@dataclass(frozen=True)
class OrientationCheck:
    """How well oriented normals hold together, and whether they all need reversing.

    violated_ratio: share of confident neighbour pairs that still disagree. hull_agreement: share
    of voting convex-hull points on the majority side (0 when the hull cannot be built). open_ratio:
    |sum of area-weighted normals| / area. failure: a user-facing reason when any is out of range.
    """

    flip_all: bool
    violated_ratio: float
    hull_agreement: float
    open_ratio: float
    failure: str | None


def knn(points: FloatArray, neighbours: int, workers: int = 1) -> Neighbours:
    """The ``neighbours``-nearest graph of (n, 3) float64 mm points (fewer when the cloud is smaller),
    queried on ``workers`` threads."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    count = max(2, min(neighbours + 1, len(points)))
    tree = cKDTree(points)
    # Queries in the tree's leaf order hit the cache far more often than in file order.
    order = tree.indices
    distances, indices = np.empty((len(points), count)), np.empty((len(points), count), dtype=np.int64)
    distances[order], indices[order] = tree.query(points[order], count, workers=workers)
    return Neighbours(points, distances, indices)


def subset(graph: Neighbours, keep: NDArray[np.bool_], neighbours: int) -> Neighbours:
    """The ``neighbours``-nearest graph of ``graph.points[keep]``, from ``graph`` where enough neighbours are kept."""
    if keep.all() and graph.indices.shape[1] == neighbours + 1:
        return graph
    renumber = np.cumsum(keep) - 1
    rows = graph.indices[keep]
    valid = keep[rows]
    count = min(neighbours + 1, int(np.count_nonzero(keep)))
    points = graph.points[keep]
    distances = graph.distances[keep][:, :count]
    indices = renumber[rows[:, :count]]
    # Only rows that lost a neighbour need their columns shifted up past it.
    touched = np.flatnonzero(~valid[:, :count].all(axis=1))
    columns = np.argsort(~valid[touched], axis=1, kind="stable")[:, :count]
    distances[touched] = np.take_along_axis(graph.distances[keep][touched], columns, axis=1)
    indices[touched] = renumber[np.take_along_axis(rows[touched], columns, axis=1)]
    short = np.flatnonzero(valid.sum(axis=1) < count)
    if len(short):
        distances[short], indices[short] = cKDTree(points).query(points[short], count)
    return Neighbours(points, distances, indices)


def edge_relations(normals: FloatArray, first: IntArray, second: IntArray) -> tuple[FloatArray, FloatArray]:
    """(relation, confidence), each (e,) float64, for the point pairs ``first[e]``, ``second[e]``.

    relation is +1 when the pair's normals as given agree and -1 when one must be reversed;
    confidence in [0, 1] is |n_i . n_j|. normals: (n, 3) float64 unit vectors.
    """
    dots = np.empty(len(first))
    for start in range(0, len(first), _EDGE_CHUNK):
        part = slice(start, start + _EDGE_CHUNK)
        dots[part] = np.einsum("ij,ij->i", normals[first[part]], normals[second[part]])
    return np.where(dots < 0.0, -1.0, 1.0), np.abs(dots)


def violated_share(graph: Neighbours, normals: FloatArray) -> float:
    """Share of confident neighbour pairs whose (n, 3) ``normals`` disagree in sign."""
    first, second = graph.pairs
    relation, confidence = edge_relations(normals, first, second)
    confident = confidence >= _CONFIDENT
    return int(np.count_nonzero(relation[confident] < 0)) / max(1, int(np.count_nonzero(confident)))


def orient_along_tree(graph: Neighbours, normals: FloatArray) -> FloatArray:
    """(n, 3) ``normals`` with signs made consistent along the most confident spanning tree.

    Each connected piece keeps its root's sign; :func:`check_orientation` says whether to reverse.
    """
    count = len(graph.points)
    first, second = graph.pairs
    _, confidence = edge_relations(normals, first, second)
    weights = 1.0 + 1e-3 - confidence  # > 0: scipy drops zero-weight edges
    tree = minimum_spanning_tree(coo_matrix((weights, (first, second)), shape=(count, count)).tocsr()).tocoo()
    # A virtual node joined to one point of every piece turns the forest into one tree.
    pieces, labels = connected_components(tree, directed=False)
    _, roots = np.unique(labels, return_index=True)
    rows = np.concatenate([tree.row, np.full(pieces, count)])
    cols = np.concatenate([tree.col, roots])
    joined = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(count + 1, count + 1)).tocsr()
    _, predecessors = breadth_first_order(joined, count, directed=False, return_predecessors=True)
    parent = predecessors[:count].astype(np.int64)
    parent[roots] = roots
    child = np.flatnonzero(parent != np.arange(count))
    relation = np.ones(count)
    relation[child] = edge_relations(normals, parent[child], child)[0]
    return normals * _product_to_root(parent, relation)[:, None]


def _product_to_root(parent: IntArray, relation: FloatArray) -> FloatArray:
    """(n,) float64 product of ``relation`` along each point's path to its root, by pointer jumping.

    parent: (n,) int64, roots point at themselves. O(n log depth) without a loop per point.
    """
    ancestor = parent.copy()
    product = relation.copy()
    while True:
        above = ancestor[ancestor]
        if np.array_equal(above, ancestor):
            return product
        product *= product[ancestor]
        ancestor = above


def check_orientation(graph: Neighbours, normals: FloatArray) -> OrientationCheck:
    """Whether (n, 3) oriented ``normals`` are consistent and which way is out.

    Out is decided by the convex-hull points: each votes by the sign of its normal against the
    hull's outward normal there (the point farthest from the centroid is one of them). Fails when
    confident neighbour pairs still disagree (noise rather than a surface), when the hull vote is
    split or has too few voters (a flat sheet), or when the normals do not cancel out over the
    surface as a closed one's do (an open sheet, inside and outside undefined).
    """
    violated = violated_share(graph, normals)
    agreement, inward = _hull_vote(graph.points, normals)
    area = graph.distances[:, 1:].mean(axis=1) ** 2
    open_ratio = float(np.linalg.norm(area @ normals) / max(area.sum(), 1e-300))
    failure = None
    if violated > _MAX_VIOLATED:
        failure = (
            f"{violated:.0%} of neighbouring normals still point opposite ways after orienting, so the points do"
            " not describe a smooth surface (too noisy, or walls thinner than a few point spacings); sample the"
            " surface more densely and with less noise"
        )
    elif agreement < _MIN_HULL_AGREEMENT:
        failure = (
            f"its outside cannot be told from its inside (only {agreement:.0%} of its outermost points agree"
            " on which way is out): the cloud must sample the closed surface of a solid"
        )
    elif open_ratio > _MAX_OPEN_RATIO:
        failure = (
            "it is an open sheet rather than the closed surface of a solid (its normals sum to"
            f" {open_ratio:.0%} of its area instead of cancelling out), so inside and outside are undefined:"
            " scan or sample the whole surface, base included"
        )
    return OrientationCheck(inward, violated, agreement, open_ratio, failure)


def _hull_vote(points: FloatArray, normals: FloatArray) -> tuple[float, bool]:
    """(share of voting hull points on the majority side, whether the majority points inward)."""
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return 0.0, False
    outward = np.zeros((len(points), 3))
    np.add.at(outward, hull.simplices.ravel(), np.repeat(hull.equations[:, :3], 3, axis=0))
    vertices = hull.vertices
    direction = outward[vertices] / np.maximum(np.linalg.norm(outward[vertices], axis=1), 1e-12)[:, None]
    score = np.einsum("ij,ij->i", normals[vertices], direction)
    out, into = int(np.count_nonzero(score > _HULL_SCORE)), int(np.count_nonzero(score < -_HULL_SCORE))
    if out + into < max(4, len(vertices) // 4):
        return 0.0, False
    return max(out, into) / (out + into), into > out
