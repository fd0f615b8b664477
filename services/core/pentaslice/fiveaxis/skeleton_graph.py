"""From contracted skeleton samples to a clean tree: spanning tree, twig pruning, junction merging,
smoothed and recentred branch polylines, local radii.

The contracted samples of an L1-medial skeleton lie on thin, somewhat jittery curves, up to about
a third of a tube radius off its axis. Their Euclidean minimum spanning tree follows those curves
and hangs every off-curve sample on as a short twig; twigs shorter than about two local radii are
noise (or the fork a medial axis makes into the corners of an end), and so is a junction-to-junction
piece shorter than a radius (one junction smeared into two). What is left is cut into branches at
its junctions and ends, resampled evenly, smoothed, and recentred: each node is moved across its
branch onto the centroid of the surface ring around it, which is the axis of a tube however far
off it the contraction stopped. Free ends that hook into the corners of an end face are trimmed,
and with the recentred nodes' better radii twigs and junctions are checked once more.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from pentaslice.geometry.types import FloatArray, IntArray

TWIG_RADII = 2.0
JUNCTION_MERGE_RADII = 1.0
_SPANNING_NEIGHBOURS = 16
_SPACING_RADII = 0.25
_MIN_SPACING_MM = 0.25
_SMOOTHING_RADII = 0.5
_SLAB_REACH_RADII = 3.0
_SLAB_HALF_RADII = 0.25
_SLAB_MIN_POINTS = 8
_JUNCTION_RAMP_RADII = 2.0
_END_DEPTH_RATIO = 0.5

Adjacency = list[set[int]]


def skeleton_tree(samples: FloatArray, surface: FloatArray) -> tuple[FloatArray, IntArray, list[IntArray], FloatArray]:
    """The tree of contracted samples (s, 3) float64 mm on surface points (n, 3) float64 mm.

    Returns nodes (k, 3) float64 mm, edges (e, 2) int64, the node ids of each branch in order
    (junction or end to junction or end) and the local radius (k,) float64 mm of every node.
    """
    positions = np.array(samples, dtype=np.float64)
    adjacency = spanning_tree(positions)
    radius = _neighbourhood_median(positions, local_radius(positions, surface))
    simplify(adjacency, positions, radius)
    paths = branch_paths(adjacency)
    if not paths:
        centre = positions[[int(np.argmin(np.linalg.norm(positions - positions.mean(axis=0), axis=1)))]]
        return centre, np.zeros((0, 2), dtype=np.int64), [], local_radius(centre, surface)
    used = np.unique(np.concatenate(paths))
    spacing = float(np.clip(_SPACING_RADII * np.median(radius[used]), _MIN_SPACING_MM, 5.0))
    half = max(1, round(_SMOOTHING_RADII * float(np.median(radius[used])) / spacing))
    degree = np.array([len(near) for near in adjacency])
    polylines = [
        _branch_polyline(positions[path], spacing, half, degree[path[0]] == 1, degree[path[-1]] == 1) for path in paths
    ]
    nodes, edges, branch_ids = _assemble(paths, polylines)
    surface_tree = cKDTree(surface)
    nodes = _recentre_and_smooth(nodes, branch_ids, surface_tree, half)
    adjacency = [set() for _ in range(len(nodes))]
    for a, b in edges.tolist():
        adjacency[a].add(b)
        adjacency[b].add(a)
    trim_ends(adjacency, branch_ids, surface_tree.query(nodes)[0])
    # The radii of raw samples near a junction are spoilt by the off-curve samples there; those of
    # the recentred nodes are not, and may show a twig that the first pass kept. A junction that
    # loses its twig becomes an inner node that still needs recentring.
    simplify(adjacency, nodes, local_radius(nodes, surface))
    nodes, edges, branch_ids = _compact(nodes, branch_paths(adjacency))
    nodes = _recentre_and_smooth(nodes, branch_ids, surface_tree, half)
    return nodes, edges, branch_ids, local_radius(nodes, surface)


def _recentre_and_smooth(nodes: FloatArray, branch_ids: list[IntArray], surface_tree: cKDTree, half: int) -> FloatArray:
    """One recentring of the nodes (k, 3) mm on their branches, then a moving average over +-half."""
    radius = local_radius(nodes, surface_tree.data)
    moved = recentre(nodes, branch_ids, surface_tree, radius, 2 * half)
    for ids in branch_ids:
        moved[ids] = _box_filter(moved[ids], half, free_start=False, free_end=False)
    return moved


def trim_ends(adjacency: Adjacency, branch_ids: list[IntArray], depth_mm: FloatArray) -> None:
    """Cut the nodes off each free end that lie closer to the surface than half their branch's
    median depth ((k,) mm, distance to the nearest surface point): there the skeleton forks into
    the corners of an end, as a medial axis does, instead of going on along the part."""
    for ids in branch_ids:
        for end in (ids, ids[::-1]):
            if len(adjacency[int(end[0])]) != 1:
                continue
            deep = np.flatnonzero(depth_mm[end] >= _END_DEPTH_RATIO * float(np.median(depth_mm[ids])))
            keep_from = min(int(deep[0]) if len(deep) else 0, len(end) - 2)
            for node, inner in zip(end[:keep_from].tolist(), end[1 : keep_from + 1].tolist(), strict=True):
                adjacency[node].clear()
                adjacency[inner].discard(node)


def simplify(adjacency: Adjacency, positions: FloatArray, radius: FloatArray) -> None:
    """Prune twigs and merge close junctions until neither changes the tree."""
    for _pass in range(len(positions)):
        pruned = prune_twigs(adjacency, positions, radius)
        merged = merge_junctions(adjacency, positions, radius)
        if not pruned and not merged:
            break


def _compact(positions: FloatArray, paths: list[list[int]]) -> tuple[FloatArray, IntArray, list[IntArray]]:
    """Nodes, edges and per-branch ids of just the nodes on ``paths``, renumbered from 0."""
    used = np.unique(np.concatenate(paths))
    new_id = np.full(len(positions), -1, dtype=np.int64)
    new_id[used] = np.arange(len(used))
    branch_ids = [new_id[np.asarray(path)] for path in paths]
    edges = np.vstack([np.stack([ids[:-1], ids[1:]], axis=1) for ids in branch_ids])
    return positions[used], edges, branch_ids


def spanning_tree(positions: FloatArray) -> Adjacency:
    """Euclidean minimum spanning tree of points (s, 3) mm as adjacency sets, from their 16-nearest-
    neighbour graph, with the closest links added between pieces that graph leaves apart."""
    count = len(positions)
    adjacency: Adjacency = [set() for _ in range(count)]
    if count < 2:
        return adjacency
    k = min(_SPANNING_NEIGHBOURS, count - 1) + 1
    dist, index = cKDTree(positions).query(positions, k=k)
    rows = np.repeat(np.arange(count), k - 1)
    cols = np.asarray(index)[:, 1:].ravel()
    weights = np.maximum(np.asarray(dist)[:, 1:].ravel(), 1e-9)
    rows, cols, weights = _link_pieces(positions, rows, cols, weights)
    mst = minimum_spanning_tree(coo_matrix((weights, (rows, cols)), shape=(count, count)).tocsr()).tocoo()
    for a, b in zip(mst.row.tolist(), mst.col.tolist(), strict=True):
        adjacency[a].add(b)
        adjacency[b].add(a)
    return adjacency


def _link_pieces(
    positions: FloatArray, rows: IntArray, cols: IntArray, weights: FloatArray
) -> tuple[IntArray, IntArray, FloatArray]:
    """Add the shortest link from the first piece of a disconnected graph to the rest, until connected."""
    count = len(positions)
    while True:
        pieces, labels = connected_components(coo_matrix((weights, (rows, cols)), shape=(count, count)), directed=False)
        if pieces == 1:
            return rows, cols, weights
        inside = np.flatnonzero(labels == labels[0])
        outside = np.flatnonzero(labels != labels[0])
        dist, nearest = cKDTree(positions[outside]).query(positions[inside])
        best = int(np.argmin(dist))
        rows = np.append(rows, inside[best])
        cols = np.append(cols, outside[nearest[best]])
        weights = np.append(weights, max(float(dist[best]), 1e-9))


def local_radius(nodes: FloatArray, surface: FloatArray) -> FloatArray:
    """Mean distance (k,) float64 mm of the surface points (n, 3) mm nearest to each node (k, 3) mm;
    a node nearest to fewer than 3 of them takes the mean distance of its 8 nearest."""
    dist, owner = cKDTree(nodes).query(surface)
    count = np.bincount(owner, minlength=len(nodes))
    radius: FloatArray = np.bincount(owner, dist, len(nodes)) / np.maximum(count, 1)
    few = count < 3
    if few.any():
        near = np.asarray(cKDTree(surface).query(nodes[few], k=min(8, len(surface)))[0], dtype=np.float64)
        radius[few] = near.reshape(int(few.sum()), -1).mean(axis=1)
    return radius


def _neighbourhood_median(positions: FloatArray, values: FloatArray) -> FloatArray:
    """Median (s,) of values (s,) over each point's 16 nearest points (s, 3) mm: a radius that one
    off-centre sample does not spoil."""
    index = cKDTree(positions).query(positions, k=min(_SPANNING_NEIGHBOURS, len(positions)))[1]
    median: FloatArray = np.median(values[np.asarray(index).reshape(len(positions), -1)], axis=1)
    return median


def _walk(adjacency: Adjacency, start: int, first: int) -> list[int]:
    """Nodes from ``start`` through ``first`` up to the next node whose degree is not 2."""
    path = [start, first]
    while len(adjacency[path[-1]]) == 2:
        a, b = adjacency[path[-1]]
        path.append(a if b == path[-2] else b)
    return path


def _length(positions: FloatArray, path: list[int]) -> float:
    return float(np.linalg.norm(np.diff(positions[path], axis=0), axis=1).sum())


def prune_twigs(adjacency: Adjacency, positions: FloatArray, radius: FloatArray) -> bool:
    """Cut, shortest first, every leaf chain shorter than two radii of the junction it hangs from;
    a junction left with two chains stops cutting there until the next pass. True if any was cut."""
    chains = []
    for leaf in (node for node, near in enumerate(adjacency) if len(near) == 1):
        path = _walk(adjacency, leaf, next(iter(adjacency[leaf])))
        if len(adjacency[path[-1]]) >= 3:
            chains.append((_length(positions, path), path))
    cut = False
    for length, path in sorted(chains, key=lambda chain: chain[0]):
        junction = path[-1]
        if len(adjacency[junction]) < 3 or length >= TWIG_RADII * radius[junction]:
            continue
        adjacency[junction].discard(path[-2])
        for node in path[:-1]:
            adjacency[node].clear()
        cut = True
    return cut


def merge_junctions(adjacency: Adjacency, positions: FloatArray, radius: FloatArray) -> bool:
    """Collapse the first junction-to-junction path shorter than one local radius into its first
    junction, moved to the path's middle. True if one was collapsed."""
    for start in (node for node, near in enumerate(adjacency) if len(near) >= 3):
        for first in sorted(adjacency[start]):
            path = _walk(adjacency, start, first)
            end = path[-1]
            if end == start or len(adjacency[end]) < 3:
                continue
            if _length(positions, path) >= JUNCTION_MERGE_RADII * min(radius[start], radius[end]):
                continue
            positions[start] = positions[path].mean(axis=0)
            on_path = set(path)
            for node in path[1:]:
                for other in adjacency[node] - on_path:
                    adjacency[other].discard(node)
                    adjacency[other].add(start)
                    adjacency[start].add(other)
                adjacency[node].clear()
            adjacency[start] -= on_path
            return True
    return False


def branch_paths(adjacency: Adjacency) -> list[list[int]]:
    """The tree cut at its junctions and ends: node index paths between nodes of degree != 2."""
    ends = [node for node, near in enumerate(adjacency) if near and len(near) != 2]
    done: set[tuple[int, int]] = set()
    paths = []
    for start in ends:
        for first in sorted(adjacency[start]):
            if (start, first) in done:
                continue
            path = _walk(adjacency, start, first)
            done.add((path[-1], path[-2]))
            paths.append(path)
    return paths


def _resample(points: FloatArray, spacing_mm: float) -> FloatArray:
    """Points (m, 3) mm resampled every ``spacing_mm`` or a little less along their length."""
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    if along[-1] <= 0.0:
        return np.array(points[[0, -1]], dtype=np.float64)
    at = np.linspace(0.0, along[-1], max(2, int(np.ceil(along[-1] / spacing_mm)) + 1))
    even: FloatArray = np.stack([np.interp(at, along, points[:, k]) for k in range(3)], axis=1)
    return even


def _branch_polyline(points: FloatArray, spacing_mm: float, half: int, free_start: bool, free_end: bool) -> FloatArray:
    """A branch's samples (m, 3) mm resampled, averaged over +-half samples and resampled again.

    A junction end keeps its place (the window narrows towards it); a free end takes the mean of
    the samples near it, so a spanning-tree path that wanders about in the blob of unfinished
    samples at a tip becomes a short straight piece instead of a fold."""
    smoothed = _box_filter(_resample(points, spacing_mm), half, free_start, free_end)
    return _resample(smoothed, spacing_mm)


def _box_filter(points: FloatArray, half: int, free_start: bool, free_end: bool) -> FloatArray:
    """Moving average (m, 3) of points (m, 3) over +-half neighbours. Towards a kept end the
    window narrows symmetrically (the end point stays); towards a free end it is cut off."""
    count = len(points)
    index = np.arange(count)
    reach = np.full(count, half)
    if not free_start:
        reach = np.minimum(reach, index)
    if not free_end:
        reach = np.minimum(reach, count - 1 - index)
    low = np.maximum(index - reach, 0)
    high = np.minimum(index + reach, count - 1)
    summed = np.vstack([np.zeros((1, 3)), np.cumsum(points, axis=0)])
    averaged: FloatArray = (summed[high + 1] - summed[low]) / (high - low + 1)[:, None]
    return averaged


def _pairs_within(
    nodes: FloatArray, reach_mm: FloatArray, wanted: NDArray[np.bool_], surface_tree: cKDTree
) -> tuple[IntArray, IntArray, FloatArray]:
    """(node, surface point, distance) for the wanted nodes (k, 3) mm and the points within about
    their reach (k,) mm: one query per group of similar reach, so that one thick branch does not
    make every node gather the points of a large ball."""
    group = np.floor(np.log(np.maximum(reach_mm, 1e-6)) / np.log(1.25)).astype(np.int64)
    rows, cols, dists = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)], [np.zeros(0)]
    for level in np.unique(group[wanted]).tolist():
        members = np.flatnonzero(wanted & (group == level))
        pairs = cKDTree(nodes[members]).sparse_distance_matrix(
            surface_tree, float(reach_mm[members].max()), output_type="ndarray"
        )
        rows.append(members[pairs["i"]])
        cols.append(pairs["j"].astype(np.int64))
        dists.append(pairs["v"])
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(dists)


def recentre(
    nodes: FloatArray, branch_ids: list[IntArray], surface_tree: cKDTree, radius: FloatArray, reach: int
) -> FloatArray:
    """Nodes (k, 3) mm moved across their branch onto the centroid of the surface points (a kd-tree)
    in a thin slab perpendicular to the branch: that slab of a tube is a ring whose centroid is the
    tube's axis wherever in the tube the contraction left the node. The slab reaches three times
    the branch's median radius (from radius (k,) mm), so a flat or square section stays whole.
    Junctions and nodes whose slab holds fewer than 8 points stay; reach: how many nodes either
    side give a node's direction."""
    tangent = np.zeros_like(nodes)
    scale = np.zeros(len(nodes))
    ramp = np.ones(len(nodes))
    junction = np.bincount(np.concatenate([ids[[0, -1]] for ids in branch_ids]), minlength=len(nodes)) >= 3
    for ids in branch_ids:
        tangent[ids] = _tangents(nodes[ids], reach)
        scale[ids] = np.median(radius[ids])
        ramp[ids] = np.minimum(ramp[ids], _junction_ramp(nodes[ids], junction[ids[[0, -1]]], scale[ids[0]]))
    movable = ~junction & (scale > 0.0)
    reach_mm = _SLAB_REACH_RADII * scale
    row, col, dist = _pairs_within(nodes, reach_mm, movable, surface_tree)
    offset = surface_tree.data[col] - nodes[row]
    axial = np.einsum("ij,ij->i", offset, tangent[row])
    keep = (dist < reach_mm[row]) & (np.abs(axial) < _SLAB_HALF_RADII * scale[row])
    row, offset = row[keep], offset[keep]
    count = np.bincount(row, minlength=len(nodes))
    sums = np.stack([np.bincount(row, offset[:, k], len(nodes)) for k in range(3)], axis=1)
    shift: FloatArray = sums / np.maximum(count, 1)[:, None]
    shift -= np.einsum("ij,ij->i", shift, tangent)[:, None] * tangent
    shift[count < _SLAB_MIN_POINTS] = 0.0
    moved: FloatArray = nodes + ramp[:, None] * shift
    return moved


def _junction_ramp(points: FloatArray, junction_ends: NDArray[np.bool_], scale_mm: float) -> FloatArray:
    """Weights (m,) from 0 at a junction end of a branch (m, 3) mm to 1 two radii (scale_mm) along
    it: near a junction the slab around a node also cuts the other branches, so its centroid is
    no guide there and the smoothed contraction is kept."""
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    weight = np.ones(len(points))
    span = _JUNCTION_RAMP_RADII * max(scale_mm, 1e-9)
    if junction_ends[0]:
        weight = np.minimum(weight, along / span)
    if junction_ends[1]:
        weight = np.minimum(weight, (along[-1] - along) / span)
    ramp: FloatArray = np.clip(weight, 0.0, 1.0)
    return ramp


def _tangents(points: FloatArray, reach: int) -> FloatArray:
    """Unit directions (m, 3) of a polyline (m, 3) mm from the points +-reach away along it."""
    index = np.arange(len(points))
    ahead = points[np.minimum(index + reach, len(points) - 1)] - points[np.maximum(index - reach, 0)]
    length = np.linalg.norm(ahead, axis=1)
    unit: FloatArray = ahead / np.where(length > 0.0, length, 1.0)[:, None]
    return unit


def _assemble(paths: list[list[int]], polylines: list[FloatArray]) -> tuple[FloatArray, IntArray, list[IntArray]]:
    """Nodes, edges and per-branch node ids of the branch polylines, one shared node per junction
    or end (the polylines start and end on their paths' end samples)."""
    end_ids: dict[int, int] = {}
    nodes: list[FloatArray] = []
    edges: list[IntArray] = []
    branch_ids: list[IntArray] = []
    total = 0
    for path, line in zip(paths, polylines, strict=True):
        ids = np.empty(len(line), dtype=np.int64)
        for slot, end in ((0, path[0]), (len(line) - 1, path[-1])):
            if end not in end_ids:
                end_ids[end] = total
                nodes.append(line[slot : slot + 1])
                total += 1
            ids[slot] = end_ids[end]
        ids[1:-1] = np.arange(total, total + len(line) - 2)
        nodes.append(line[1:-1])
        total += len(line) - 2
        edges.append(np.stack([ids[:-1], ids[1:]], axis=1))
        branch_ids.append(ids)
    return np.vstack(nodes), np.vstack(edges), branch_ids
