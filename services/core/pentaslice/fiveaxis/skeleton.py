"""The L1-medial skeleton of a component's surface points.

Huang, Wu, Cohen-Or, Gong, Zhang, Li, Chen: "L1-medial skeleton of point cloud" (SIGGRAPH 2013).
A random subset X of the points is contracted towards the local L1 median of the surface points
Q, while a repulsion term spreads it along the curve it collapses onto:

    x_i <- sum_j q_j a_ij / sum_j a_ij + mu sigma_i sum_i' (x_i - x_i') b_ii' / sum_i' b_ii'

with a_ij = theta(|x_i - q_j|) / |x_i - q_j|, b_ii' = theta(|x_i - x_i'|) / |x_i - x_i'|^2 and
theta(r) = exp(-4 (r/h)^2). The neighbourhood radius h grows round by round; a sample whose
neighbours lie on a line (sigma_i > 0.9) is frozen, as the paper fixes traced branches, so that
larger h does not drag finished branches towards their chords. The contracted samples then become
a tree (``skeleton_graph``) with ordered branch polylines.

Thick parts need h of about three tube radii before the surface on the far side of a tube pulls
its samples to the middle, so the neighbourhoods get large: both sums run over random subsets of
Q and X shrunk so that each sample sees a bounded number of neighbours, which keeps every step
a few vectorised sparse-distance queries.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, dijkstra
from scipy.spatial import cKDTree

from pentaslice.fiveaxis.skeleton_graph import skeleton_tree
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice_contracts.errors import MeshError

REPULSION_MU = 0.35
BRANCH_SIGMA = 0.9
_DATA_SUBSET = 20_000
_DATA_NEIGHBOURS = 200
_SAMPLE_NEIGHBOURS = 48
_SIGMA_MIN_NEIGHBOURS = 8
_MAX_STEPS = 60
_ROUND_ITERATIONS = 10
_EARLY_ITERATIONS = 3
_MOVE_PERCENTILE = 95.0
_MOVE_TOL_RATIO = 0.02
_DONE_FROZEN_RATIO = 0.9
_STALL_RATIO = 0.02
_FREEZE_DEPTH_RATIO = 0.1
_MIN_POINTS = 20
MIN_BRANCH_RATIO = 0.2
START_GAP_SHARE = 0.5
"""A first plane may come this share of ``min_length_mm`` nearer the component's start than a plane may
to the one before it: the corner a branch turns at is about a radius past its base, and the plane
slides back to it afterwards (``fiveaxis.slide``), so a short arm is not left uncut."""


def _frozen_array(array: NDArray[Any], dtype: type, shape: tuple[int, ...]) -> NDArray[Any]:
    """A read-only contiguous copy of ``array``; -1 in ``shape`` takes any length."""
    out: NDArray[Any] = np.ascontiguousarray(array, dtype=dtype)
    if out.ndim != len(shape) or any(want >= 0 and got != want for got, want in zip(out.shape, shape, strict=True)):
        raise ValueError(f"expected an array of shape {shape}, got {out.shape}")
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Skeleton:
    """A curve skeleton: a tree of nodes and the branches between its junctions and ends.

    nodes: (k, 3) float64 mm; edges: (e, 2) int64 node indices (a tree: e = k - 1 when connected);
    branches: ordered (m, 3) float64 mm polylines from junction or end to junction or end, whose
    points are nodes; radius_mm: (k,) float64 mm, the mean distance of the surface points nearest
    to each node (the local radius of the part there); branch_ratio: the share of the contracted
    samples that ended on branches (sigma > 0.9): near 1 for rods, arcs and trees of them, low for
    a blob, whose skeleton is not a curve and says nothing about where it turns.
    """

    nodes: FloatArray
    edges: IntArray
    branches: tuple[FloatArray, ...]
    radius_mm: FloatArray
    branch_ratio: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "nodes", _frozen_array(self.nodes, np.float64, (-1, 3)))
        object.__setattr__(self, "edges", _frozen_array(self.edges, np.int64, (-1, 2)))
        object.__setattr__(self, "radius_mm", _frozen_array(self.radius_mm, np.float64, (len(self.nodes),)))
        branches = tuple(_frozen_array(branch, np.float64, (-1, 3)) for branch in self.branches)
        object.__setattr__(self, "branches", branches)

    @property
    def length_mm(self) -> float:
        """Total length of all edges in mm."""
        ends = self.nodes[self.edges]
        return float(np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1).sum())


def theta(distance_mm: FloatArray, h_mm: float) -> FloatArray:
    """The paper's Gaussian weight exp(-4 (r/h)^2) of distances (n,) float64 mm."""
    weight: FloatArray = np.exp(-4.0 * (distance_mm / h_mm) ** 2)
    return weight


def l1_medial_skeleton(points: FloatArray, sample_count: int = 1000, seed: int = 0) -> Skeleton:
    """The L1-medial skeleton of surface points (n, 3) float64 mm of one connected component.

    sample_count samples are contracted (see the module docstring), then joined into a tree whose
    twigs shorter than about two local radii are pruned. Raises MeshError for fewer than 20 points.
    """
    surface = np.asarray(points, dtype=np.float64)
    if surface.ndim != 2 or surface.shape[1] != 3:
        raise ValueError(f"expected (n, 3) points, got shape {surface.shape}")
    surface = surface[np.isfinite(surface).all(axis=1)]
    if len(surface) < _MIN_POINTS:
        raise MeshError(
            f"a component has only {len(surface)} surface points, too few for its skeleton "
            f"(needs {_MIN_POINTS}); give a denser point cloud or a larger part"
        )
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(surface))
    shuffled = surface[order[:_DATA_SUBSET]]
    # A sample that sits on a data point is pinned there by its 1/r weight (the Weiszfeld
    # singularity), so samples come from the points left out of the data subset where there are any.
    spare = order[_DATA_SUBSET:] if len(order) >= _DATA_SUBSET + sample_count else order
    samples = surface[spare[rng.permutation(len(spare))[: max(2, min(sample_count, len(spare)))]]]
    diagonal = float(np.linalg.norm(surface.max(axis=0) - surface.min(axis=0)))
    h0 = 2.0 * diagonal / len(surface) ** (1.0 / 3.0)
    contracted, branch_ratio = contract(samples, shuffled, h0, diagonal / 2.0)
    nodes, edges, branch_ids, radius = skeleton_tree(contracted, shuffled)
    branches = tuple(nodes[ids] for ids in branch_ids)
    return Skeleton(nodes=nodes, edges=edges, branches=branches, radius_mm=radius, branch_ratio=branch_ratio)


@dataclass
class _Prefix:
    """The first ``count`` rows of shuffled points with their kd-tree: a random subset that is
    shrunk whenever its neighbourhoods grow past the target size."""

    points: FloatArray
    count: int
    target: int

    def __post_init__(self) -> None:
        self.tree = cKDTree(self.points[: self.count])
        self.columns = np.ascontiguousarray(self.points.T)

    def shrink(self, mean_neighbours: float) -> None:
        if mean_neighbours <= 1.5 * self.target or self.count <= 4 * self.target:
            return
        self.count = max(4 * self.target, int(self.count * self.target / mean_neighbours))
        self.tree = cKDTree(self.points[: self.count])


def contract(samples: FloatArray, surface: FloatArray, h0_mm: float, h_max_mm: float) -> tuple[FloatArray, float]:
    """Contract samples (s, 3) float64 mm onto the medial curves of surface points (n, 3) mm.

    Rounds of up to 10 iterations at a fixed h, starting at h0_mm and growing by h0_mm / 2, until
    90 % of the samples are frozen on branches, or most are and the share stops growing, or h
    passes h_max_mm, or 60 steps are spent. Returns the samples (s, 3) float64 mm and the share
    of them frozen on branches.
    ``surface`` must be in random order (its prefixes serve as random subsets).
    """
    x = np.array(samples, dtype=np.float64)
    frozen = np.zeros(len(x), dtype=bool)
    data = _Prefix(surface, len(surface), _DATA_NEIGHBOURS)
    surface_tree = cKDTree(surface)
    h, steps, stalled = h0_mm, 0, 0
    while steps < _MAX_STEPS:
        # While h is below the tube radius the local L1 median stays near the surface whatever the
        # iterations do, so those rounds only need a few before h grows.
        sigma = np.zeros(len(x))
        settling = frozen.any() and not stalled
        for _iteration in range(_ROUND_ITERATIONS if settling else _EARLY_ITERATIONS):
            moved, sigma = _l1_step(x, data, h)
            moved[frozen] = x[frozen]
            step = float(np.percentile(np.linalg.norm(moved - x, axis=1), _MOVE_PERCENTILE))
            x, steps = moved, steps + 1
            if step < _MOVE_TOL_RATIO * h:
                break
        before = float(frozen.mean())
        # On the way in, samples can line up in ridges along the surface; a sample on a branch
        # sits deep inside, about a tube radius from the nearest surface point.
        depth = surface_tree.query(x)[0]
        frozen |= (sigma > BRANCH_SIGMA) & (depth > _FREEZE_DEPTH_RATIO * h)
        # Samples near a junction see several branches within a large h and never become linear:
        # once most are frozen and the share stops growing, larger h would only drag the frozen
        # branches towards their chords. With few frozen, the rest may be a sheet (a plate
        # contracts to its mid-surface first) that needs h about its width to become a curve.
        stalled = stalled + 1 if before > 0.0 and frozen.mean() - before < _STALL_RATIO else 0
        if frozen.mean() >= _DONE_FROZEN_RATIO or (stalled and before >= 0.5) or h > h_max_mm:
            break
        h += 0.5 * h0_mm
    return x, float(frozen.mean())


def _l1_step(x: FloatArray, data: _Prefix, h: float) -> tuple[FloatArray, FloatArray]:
    """One contraction step: new positions (s, 3) mm and sigma (s,) of the current positions."""
    count = len(x)
    own_tree = cKDTree(x)
    pairs = own_tree.sparse_distance_matrix(data.tree, h, output_type="ndarray")
    data.shrink(len(pairs) / count)
    row, col, dist = pairs["i"], pairs["j"], pairs["v"]
    alpha = theta(dist, h) / np.maximum(dist, 1e-9)
    attraction = _weighted_mean(row, alpha, data.columns, col, x)
    sigma, repulsion = _sigma_and_repulsion(x, own_tree, h)
    moved: FloatArray = attraction + REPULSION_MU * sigma[:, None] * repulsion
    return moved, sigma


def _sigma_and_repulsion(x: FloatArray, own_tree: cKDTree, h: float) -> tuple[FloatArray, FloatArray]:
    """sigma = lambda_max / sum(lambda) of each sample's theta-weighted neighbour covariance and the
    repulsion sum (x_i - x_i') b_ii' / sum b_ii', both over a random subset of the samples (the
    samples are in random order, so a prefix is one) that has about 48 of them within h."""
    count = len(x)
    reference = count
    neighbours = float(own_tree.count_neighbors(own_tree, h)) / count
    if neighbours > 1.5 * _SAMPLE_NEIGHBOURS:
        reference = max(_SAMPLE_NEIGHBOURS, int(count * _SAMPLE_NEIGHBOURS / neighbours))
    reference_tree = own_tree if reference == count else cKDTree(x[:reference])
    pairs = own_tree.sparse_distance_matrix(reference_tree, h, output_type="ndarray")
    keep = pairs["v"] > 1e-9
    row, col, dist = pairs["i"][keep], pairs["j"][keep], pairs["v"][keep]
    offset = x[row] - x[col]
    weight = theta(dist, h)
    covariance = np.zeros((count, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            covariance[:, a, b] = covariance[:, b, a] = np.bincount(row, weight * offset[:, a] * offset[:, b], count)
    eigenvalues = np.linalg.eigvalsh(covariance)
    total = eigenvalues.sum(axis=1)
    # A covariance of a handful of neighbours is linear by chance, not because it lies on a branch.
    enough = (np.bincount(row, minlength=count) >= _SIGMA_MIN_NEIGHBOURS) & (total > 0.0)
    sigma = np.where(enough, eigenvalues[:, 2] / np.where(enough, total, 1.0), 0.5)
    repulsion = _weighted_mean(
        row, weight / dist**2, np.ascontiguousarray(offset.T), np.arange(len(row)), np.zeros_like(x)
    )
    return sigma, repulsion


def _weighted_mean(
    index: IntArray, weight: FloatArray, columns: FloatArray, pick: IntArray, fallback: FloatArray
) -> FloatArray:
    """Per-row weighted mean (s, 3) of the points columns[:, pick] ((3, m) mm, picked by (p,)),
    grouped by index (p,) with weights (p,); fallback (s, 3) where a row has none. Columns are
    gathered one coordinate at a time from contiguous rows, which is twice as fast as rows."""
    count = len(fallback)
    total = np.bincount(index, weight, count)
    sums = np.stack([np.bincount(index, weight * columns[k][pick], count) for k in range(3)], axis=1)
    out = np.array(fallback, dtype=np.float64)
    has = total > 0.0
    out[has] = sums[has] / total[has, None]
    return out


@dataclass(frozen=True)
class SkeletonWalk:
    """The skeleton seen from its start: every node reached from the root, with the distance along
    the skeleton and the smoothed direction onwards (away from the root).

    order: (r,) int64 reached nodes, each after its parent (breadth first); up: (k,) int64 parent
    of each node (the root and unreached nodes point to themselves); on: (k,) int64 the only child
    of each node (a fork or an end points to itself); along_mm: (k,) float64 mm from the root (inf
    where unreached); onwards_mm: (k,) float64 mm, the longest way from a node on to an end;
    tangent: (k, 3) float64 unit chord directions from about one local radius behind a node to
    about one ahead (not past a fork, where the way on is not one).
    """

    root: int
    order: IntArray
    up: IntArray
    on: IntArray
    along_mm: FloatArray
    onwards_mm: FloatArray
    tangent: FloatArray

    def follow(self, towards: IntArray, distance_mm: FloatArray) -> IntArray:
        """For every node, the node at most distance_mm ((k,) mm) from it along ``towards`` (up or
        on), but at least one step where there is one."""
        index = np.arange(len(towards))
        reached = towards.copy()
        with np.errstate(invalid="ignore"):
            for _step in range(len(towards)):
                nxt = towards[reached]
                move = (nxt != reached) & (np.abs(self.along_mm[nxt] - self.along_mm[index]) <= distance_mm)
                if not move.any():
                    break
                reached[move] = nxt[move]
        return reached


def skeleton_walk(skeleton: Skeleton, start: FloatArray) -> SkeletonWalk:
    """Walk the skeleton from its node nearest ``start`` ((3,) float64 mm)."""
    nodes = skeleton.nodes
    count = len(nodes)
    index = np.arange(count)
    root = int(np.argmin(np.linalg.norm(nodes - np.asarray(start, dtype=np.float64).reshape(1, 3), axis=1)))
    a, b = skeleton.edges[:, 0], skeleton.edges[:, 1]
    length = np.maximum(np.linalg.norm(nodes[a] - nodes[b], axis=1), 1e-12)
    both = (np.concatenate([a, b]), np.concatenate([b, a]))
    graph = coo_matrix((np.concatenate([length, length]), both), (count, count)).tocsr()
    order, predecessor = breadth_first_order(graph, root, directed=False, return_predecessors=True)
    up = np.where(predecessor >= 0, predecessor, index).astype(np.int64)
    along = np.asarray(dijkstra(graph, directed=False, indices=root), dtype=np.float64)
    onwards = np.zeros(count)
    for node in order[:0:-1].tolist():
        onwards[up[node]] = max(onwards[up[node]], onwards[node] + along[node] - along[up[node]])
    child = up != index
    on = index.copy()
    single = np.flatnonzero(np.bincount(up[child], minlength=count) == 1)
    only_child = np.full(count, -1)
    only_child[up[child]] = index[child]
    on[single] = only_child[single]
    walk = SkeletonWalk(root, order.astype(np.int64), up, on, along, onwards, np.zeros((count, 3)))
    reach = skeleton.radius_mm
    return replace(walk, tangent=_unit(nodes[walk.follow(on, reach)] - nodes[walk.follow(up, reach)]))


def _unit(vectors: FloatArray) -> FloatArray:
    """Rows (k, 3) scaled to unit length; zero rows stay zero."""
    norm = np.linalg.norm(vectors, axis=1)
    unit: FloatArray = vectors / np.where(norm > 0.0, norm, 1.0)[:, None]
    return unit


def turn_planes(
    skeleton: Skeleton,
    start: FloatArray,
    build_direction: FloatArray,
    turn_deg: float = 45.0,
    min_length_mm: float | None = None,
    min_branch_ratio: float = MIN_BRANCH_RATIO,
) -> tuple[CutPlane, ...]:
    """Planes that split a component where its skeleton turns away from its build direction.

    Walking from the node nearest ``start`` ((3,) mm, the component's base), a plane is put at the
    first node whose onward direction (SkeletonWalk.tangent, smoothed over about a local radius)
    is more than ``turn_deg`` from the current build direction (``build_direction``, (3,) unit, at
    first), and whose chord over the next ``min_length_mm`` is too, so a wiggle does not count. The
    plane's normal is that onward direction, which is the build direction beyond it: an arc or a
    spiral gets a plane every ``turn_deg``. A plane is never closer than ``min_length_mm`` along the
    skeleton to the plane before it or to the end of the longest way on, nor closer than
    (1 - START_GAP_SHARE) min_length_mm to the start; None takes
    twice the skeleton's median radius. Each way on from a fork is walked on its own; planes come
    in walking order. A skeleton with fewer than ``min_branch_ratio`` of its samples on branches
    is a blob, not a curve (Skeleton.branch_ratio), and gets none.
    """
    return _walk_turns(skeleton, start, build_direction, turn_deg, min_length_mm, min_branch_ratio)[0]


def skeleton_direction_changes(
    skeleton: Skeleton,
    start: FloatArray,
    build_direction: FloatArray,
    turn_deg: float = 45.0,
    min_length_mm: float | None = None,
) -> FloatArray:
    """Diagnostics for turn_planes: the angle (k,) float64 degrees of every node's onward direction
    from the build direction in force there (after the planes before it); NaN where unreached."""
    return _walk_turns(skeleton, start, build_direction, turn_deg, min_length_mm, 0.0)[1]


def _walk_turns(
    skeleton: Skeleton,
    start: FloatArray,
    build_direction: FloatArray,
    turn_deg: float,
    min_length_mm: float | None,
    min_branch_ratio: float,
) -> tuple[tuple[CutPlane, ...], FloatArray]:
    count = len(skeleton.nodes)
    angle_deg = np.full(count, np.nan)
    if len(skeleton.edges) == 0:
        return (), angle_deg
    direction = _unit(np.asarray(build_direction, dtype=np.float64).reshape(1, 3))[0]
    gap = 2.0 * float(np.median(skeleton.radius_mm)) if min_length_mm is None else float(min_length_mm)
    walk = skeleton_walk(skeleton, start)
    far = _unit(skeleton.nodes[walk.follow(walk.on, np.full(count, gap))] - skeleton.nodes)
    limit = np.cos(np.radians(turn_deg))
    cutting = skeleton.branch_ratio >= min_branch_ratio
    current = np.zeros((count, 3))
    last_cut = np.full(count, -START_GAP_SHARE * gap)
    current[walk.root] = direction
    planes: list[CutPlane] = []
    for node in walk.order[1:].tolist():
        up = int(walk.up[node])
        current[node], last_cut[node] = current[up], last_cut[up]
        onward = walk.tangent[node]
        cosine = float(onward @ current[node])
        angle_deg[node] = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
        if (
            cutting
            and onward.any()
            and cosine < limit
            and float(far[node] @ current[node]) < limit
            and walk.along_mm[node] - last_cut[node] >= gap
            and walk.onwards_mm[node] >= gap
        ):
            planes.append(CutPlane(point=skeleton.nodes[node], normal=onward, kind="skeleton"))
            current[node], last_cut[node] = onward, walk.along_mm[node]
    return tuple(planes), angle_deg
