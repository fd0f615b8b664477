"""Cut a mesh with many horizontal planes at once and link the cuts into chains.

Every (face, plane) crossing becomes one segment, directed so the material lies on its left
(outer contours counter-clockwise). A segment ends on a mesh edge where the next segment of the
same plane starts, so chains are linked topologically by (edge, plane) keys rather than by
comparing coordinates; only what topology cannot decide (open and non-manifold edges) is left to
the geometric repair in ``repair.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.components import connected_components
from pentaslice.geometry.types import FloatArray, IntArray, Mesh

# Edge k of a face runs from corner k to corner k + 1.
_EDGE_FROM = np.array([0, 1, 2])
_EDGE_TO = np.array([1, 2, 0])


@dataclass(frozen=True)
class Chains:
    """Linked section chains of all planes.

    points: (p, 2) float64 mm, every chain's points back to back; starts: (c + 1,) int64 offsets
    into points; plane: (c,) int64 plane index of each chain; closed: (c,) bool, True when the
    chain is a ring (its last point is not repeated).
    """

    points: FloatArray
    starts: IntArray
    plane: IntArray
    closed: NDArray[np.bool_]

    def chain(self, i: int) -> FloatArray:
        return self.points[self.starts[i] : self.starts[i + 1]]


def clear_planes(vertex_z: FloatArray, planes: FloatArray, nudge_mm: float) -> FloatArray:
    """Move planes that pass (within ``nudge_mm``) through a vertex up until they pass none.

    With no vertex on any plane every crossing face has exactly one corner alone on its side,
    which keeps the segment construction free of special cases.
    """
    zs = np.unique(vertex_z)
    out = np.array(planes, dtype=np.float64)
    for _ in range(64):
        idx = np.clip(np.searchsorted(zs, out), 1, len(zs) - 1)
        gap = np.minimum(np.abs(zs[idx] - out), np.abs(zs[idx - 1] - out))
        hit = gap < nudge_mm
        if not hit.any():
            break
        out[hit] += nudge_mm * 2.0
    return out


# Crossings handled at once: bounds the transient memory of a cut to ~100 MB whatever the mesh.
_BLOCK_CROSSINGS = 400_000


def _crossings(zmin: FloatArray, zmax: FloatArray, planes: FloatArray) -> tuple[IntArray, IntArray]:
    """(k,) face and (k,) plane indices of every face/plane crossing, grouped by face.

    zmin, zmax: (m,) float64 mm extent of each face; planes: (n,) float64 mm, increasing.
    """
    near = np.flatnonzero((zmax > planes[0]) & (zmin < planes[-1]))
    first = np.searchsorted(planes, zmin[near], side="right")
    last = np.searchsorted(planes, zmax[near], side="left")
    counts = np.maximum(last - first, 0)
    face = np.repeat(near, counts)
    offsets = np.cumsum(counts) - counts
    local = np.repeat(np.arange(len(near), dtype=np.int64), counts)
    plane = first[local] + (np.arange(len(face), dtype=np.int64) - offsets[local])
    return face, plane


def _plane_blocks(zmin: FloatArray, zmax: FloatArray, planes: FloatArray) -> list[tuple[int, int]]:
    """Consecutive plane ranges [lo, hi) holding about _BLOCK_CROSSINGS crossings each."""
    per_plane = np.searchsorted(np.sort(zmin), planes) - np.searchsorted(np.sort(zmax), planes)
    total = np.cumsum(per_plane)
    cuts = np.searchsorted(total, np.arange(_BLOCK_CROSSINGS, int(total[-1]) + 1, _BLOCK_CROSSINGS), side="right")
    edges = np.unique(np.r_[0, np.clip(cuts, 1, len(planes)), len(planes)])
    return [(int(a), int(b)) for a, b in pairwise(edges)]


def _segments(
    mesh: Mesh, face: IntArray, plane: IntArray, planes: FloatArray
) -> tuple[FloatArray, IntArray, IntArray, IntArray]:
    """Directed segments: (k, 2, 2) float64 mm start/end points, (k,) start key, end key, plane."""
    corners = mesh.faces[face]  # (k, 3)
    p = planes[plane]
    above = mesh.vertices[corners, 2] > p[:, None]  # (k, 3)
    goes_up = ~above[:, _EDGE_FROM] & above[:, _EDGE_TO]
    goes_down = above[:, _EDGE_FROM] & ~above[:, _EDGE_TO]
    # Seen from outside a face runs counter-clockwise; its cut runs from the edge that goes down
    # to the edge that goes up, which leaves the material on the cut's left.
    e_start = np.argmax(goes_down, axis=1)
    e_end = np.argmax(goes_up, axis=1)
    n_planes = len(planes)
    rows = np.arange(len(face))
    points = np.empty((len(face), 2, 2))
    keys = []
    for slot, edge in enumerate((e_start, e_end)):
        va = corners[rows, _EDGE_FROM[edge]]
        vb = corners[rows, _EDGE_TO[edge]]
        lo, hi = np.minimum(va, vb), np.maximum(va, vb)  # canonical order: same point from both faces
        a, b = mesh.vertices[lo], mesh.vertices[hi]
        t = (p - a[:, 2]) / (b[:, 2] - a[:, 2])
        points[:, slot] = a[:, :2] + t[:, None] * (b[:, :2] - a[:, :2])
        keys.append((lo * len(mesh.vertices) + hi) * n_planes + plane)
    return points, keys[0], keys[1], plane


def _unique_successor(start_key: IntArray, end_key: IntArray) -> IntArray:
    """(k,) int64: the segment that starts where each segment ends, or -1 if none or ambiguous."""
    order = np.argsort(start_key, kind="stable")
    sorted_keys = start_key[order]
    pos = np.searchsorted(sorted_keys, end_key)
    pos_c = np.minimum(pos, len(sorted_keys) - 1)
    found = sorted_keys[pos_c] == end_key
    # A key shared by more than two faces (non-manifold edge) or by two faces of clashing winding
    # has several candidates: leave those ends for the geometric repair.
    dup_start = np.zeros(len(sorted_keys), dtype=bool)
    same = sorted_keys[1:] == sorted_keys[:-1]
    dup_start[1:] |= same
    dup_start[:-1] |= same
    nxt = np.where(found & ~dup_start[pos_c], order[pos_c], -1)
    # Two segments ending on the same key would both claim one successor.
    end_order = np.argsort(end_key, kind="stable")
    sorted_end = end_key[end_order]
    dup_end = np.zeros(len(end_key), dtype=bool)
    same_end = sorted_end[1:] == sorted_end[:-1]
    dup_end[end_order[1:][same_end]] = True
    dup_end[end_order[:-1][same_end]] = True
    nxt[dup_end] = -1
    return nxt


def _rank_to_tail(nxt: IntArray) -> IntArray:
    """(k,) int64 number of links from each node to the tail of its path (pointer jumping)."""
    dist = (nxt >= 0).astype(np.int64)
    jump = nxt.copy()
    live = np.flatnonzero(jump >= 0)
    while len(live):
        target = jump[live]
        dist[live] += dist[target]
        jump[live] = jump[target]
        live = live[jump[live] >= 0]
    return dist


def link_sections(mesh: Mesh, planes: FloatArray) -> Chains:
    """Cut ``mesh`` with the planes z = planes[i] ((n,) float64 mm, increasing) and link the cuts.

    Planes are cut in blocks so that the per-crossing arrays stay small on big meshes.
    """
    z = mesh.vertices[:, 2][mesh.faces]
    zmin, zmax = z.min(axis=1), z.max(axis=1)
    del z
    blocks = []
    for lo, hi in _plane_blocks(zmin, zmax, planes):
        face, local = _crossings(zmin, zmax, planes[lo:hi])
        chains = _link(*_segments(mesh, face, local, planes[lo:hi]))
        blocks.append(Chains(chains.points, chains.starts, chains.plane + lo, chains.closed))
    return _concatenate(blocks)


def _concatenate(blocks: list[Chains]) -> Chains:
    if len(blocks) == 1:
        return blocks[0]
    offsets = np.cumsum([0] + [len(b.points) for b in blocks[:-1]])
    starts = np.concatenate([b.starts[:-1] + off for b, off in zip(blocks, offsets, strict=True)])
    return Chains(
        np.concatenate([b.points for b in blocks]),
        np.r_[starts, sum(len(b.points) for b in blocks)].astype(np.int64),
        np.concatenate([b.plane for b in blocks]),
        np.concatenate([b.closed for b in blocks]),
    )


def _link(points: FloatArray, start_key: IntArray, end_key: IntArray, plane: IntArray) -> Chains:
    """Link one block's segments into chains (rings where topology closes them)."""
    k = len(plane)
    if k == 0:
        empty_i = np.zeros(0, dtype=np.int64)
        return Chains(np.zeros((0, 2)), np.zeros(1, dtype=np.int64), empty_i, np.zeros(0, dtype=bool))
    nxt = _unique_successor(start_key, end_key)
    has_next = nxt >= 0
    prv = np.full(k, -1, dtype=np.int64)
    prv[nxt[has_next]] = np.flatnonzero(has_next)
    n_comp, label = connected_components(k, np.flatnonzero(has_next), nxt[has_next])
    _, root = np.unique(label, return_index=True)  # components are numbered by their lowest segment
    open_comp = np.zeros(n_comp, dtype=bool)
    open_comp[label[prv < 0]] = True
    # Cut every ring at its lowest-numbered segment so that all chains become paths.
    ring_roots = root[~open_comp]
    cut = nxt.copy()
    cut[prv[ring_roots]] = -1
    rank = _rank_to_tail(cut)
    order = np.lexsort((-rank, label))
    sorted_label = label[order]
    comp_start = np.flatnonzero(np.r_[True, sorted_label[1:] != sorted_label[:-1]])
    comp_ids = sorted_label[comp_start]
    seg_pts = points[order, 0]
    # Open chains also need the end point of their last segment.
    is_open = open_comp[comp_ids]
    comp_end = np.r_[comp_start[1:], k]
    tails = points[order[comp_end[is_open] - 1], 1]
    sizes = (comp_end - comp_start) + is_open
    starts = np.r_[0, np.cumsum(sizes)].astype(np.int64)
    out = np.empty((int(starts[-1]), 2))
    dest = starts[:-1].repeat(comp_end - comp_start) + (np.arange(k) - comp_start.repeat(comp_end - comp_start))
    out[dest] = seg_pts
    out[starts[1:][is_open] - 1] = tails
    return Chains(out, starts, plane[order[comp_start]], ~is_open)
