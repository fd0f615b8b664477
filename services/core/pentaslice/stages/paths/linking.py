"""Zigzag linking: join the ends of neighbouring hatch segments along the region boundary.

Two crossings are joined when they follow each other along a ring (so the connector, which runs
on the boundary, passes no other line's end and stays inside the region), lie on adjacent
scanlines and are at most ``max_connector_mm`` apart along the ring. Candidates are taken in
scanline order and accepted while both ends are free and no loop forms, which on a convex region
gives the classic zigzag (right end, left end, right end...).
"""

from __future__ import annotations

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.stages.paths.hatch import Hatch


def _candidates(h: Hatch, max_connector_mm: float, linkable: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (from, to) of crossing indices that may be linked, walking forward along a ring."""
    bnd = h.boundary
    ring = bnd.ring[h.edge]
    order = np.lexsort((h.arc_mm, ring))
    ring_sorted = ring[order]
    nxt = np.concatenate([order[1:], order[:1]])
    # the last crossing of each ring links forward to the first one of the same ring
    last = np.flatnonzero(np.append(ring_sorted[1:] != ring_sorted[:-1], True))
    first = np.concatenate([[0], last[:-1] + 1])
    nxt[last] = order[first]
    a, b = order, nxt
    gap = h.arc_mm[b] - h.arc_mm[a]
    gap = np.where(gap < 0, gap + bnd.ring_length_mm[ring[a]], gap)
    seg_a, seg_b = a // 2, b // 2
    ok = (
        (seg_a != seg_b)
        & (np.abs(h.line[a] - h.line[b]) == 1)
        & (gap <= max_connector_mm)
        & h.keep[seg_a]
        & h.keep[seg_b]
    )
    if linkable is not None:
        ok &= linkable[a] & linkable[b]
    a, b = a[ok], b[ok]
    by_line = np.argsort(np.minimum(h.line[a], h.line[b]), kind="stable")
    return a[by_line], b[by_line]


def _find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def _accept(h: Hatch, a: np.ndarray, b: np.ndarray) -> tuple[list[int], list[int]]:
    """Accepted links as ``partner`` (crossing -> linked crossing or -1) and ``candidate`` (crossing
    -> index of the candidate pair it was linked by, or -1)."""
    parent = list(range(len(h.keep)))
    partner = [-1] * len(h.xy)
    candidate = [-1] * len(h.xy)
    for n, (i, j) in enumerate(zip(a.tolist(), b.tolist(), strict=True)):
        if partner[i] >= 0 or partner[j] >= 0:
            continue
        ri, rj = _find(parent, i >> 1), _find(parent, j >> 1)
        if ri == rj:
            continue
        parent[ri] = rj
        partner[i], partner[j] = j, i
        candidate[i] = candidate[j] = n
    return partner, candidate


def _spans(h: Hatch, a: np.ndarray, b: np.ndarray) -> tuple[list[int], list[int], list[int], list[int]]:
    """Per candidate a -> b: the ring's first point and size, the local index of the first boundary
    point passed, and how many are passed (0 when both crossings are on the same edge)."""
    bnd = h.boundary
    ei, ej = h.edge[a], h.edge[b]
    ring = bnd.ring[ei]
    start, size = bnd.ring_start[ring], bnd.ring_count[ring]
    same_edge = (ei == ej) & (h.arc_mm[b] >= h.arc_mm[a])
    count = np.where(same_edge, 0, (ej - ei - 1) % size + 1)
    return start.tolist(), size.tolist(), (ei + 1 - start).tolist(), count.tolist()


def link_zigzag(h: Hatch, max_connector_mm: float, linkable: np.ndarray | None = None) -> list[tuple[int, FloatArray]]:
    """Polylines ((n, 2) float64 mm) made of the kept segments and the accepted links, each with
    the ring its first point lies on (links never leave a ring, so a chain stays in one region).

    ``linkable``: (c,) bool per crossing of ``h``; when given, only crossings marked True are linked.
    """
    return link_zigzag_pairs(h, max_connector_mm, linkable)[0]


def link_zigzag_pairs(
    h: Hatch, max_connector_mm: float, linkable: np.ndarray | None = None
) -> tuple[list[tuple[int, FloatArray]], IntArray]:
    """:func:`link_zigzag`'s polylines, and the accepted links as (k, 2) int64 crossing pairs (the
    connector runs along the ring from the first crossing to the second)."""
    if not h.keep.any():
        return [], np.zeros((0, 2), dtype=np.int64)
    a, b = _candidates(h, max_connector_mm, linkable) if max_connector_mm > 0 else (np.zeros(0, int), np.zeros(0, int))
    partner, candidate = _accept(h, a, b)
    start, size, first, count = _spans(h, a, b)
    forward_from = a.tolist()
    crossings = len(h.xy)
    table = np.concatenate([h.xy, h.boundary.points])
    ring_of = h.boundary.ring[h.edge].tolist()
    seen = [False] * len(h.keep)
    paths: list[tuple[int, FloatArray]] = []
    for seg in np.flatnonzero(h.keep).tolist():
        if seen[seg]:
            continue
        entry = _chain_start(partner, seg)
        chain: list[int] = []
        while True:
            seen[entry >> 1] = True
            exit_ = entry ^ 1
            chain.append(entry)
            chain.append(exit_)
            nxt = partner[exit_]
            if nxt < 0:
                break
            c = candidate[exit_]
            if count[c]:
                base, n, lo = crossings + start[c], size[c], first[c]
                passed = [base + (k % n) for k in range(lo, lo + count[c])]
                chain.extend(passed if forward_from[c] == exit_ else passed[::-1])
            entry = nxt
        paths.append((ring_of[chain[0]], table[chain]))
    exits = np.flatnonzero(np.asarray(partner) >= 0)
    pairs = np.column_stack([exits, np.asarray(partner)[exits]]).astype(np.int64)
    return paths, pairs[pairs[:, 0] < pairs[:, 1]]


def _chain_start(partner: list[int], seg: int) -> int:
    """A free end of the chain through segment ``seg`` (links never form loops)."""
    entry = 2 * seg
    while partner[entry] >= 0:
        entry = partner[entry] ^ 1
    return entry
