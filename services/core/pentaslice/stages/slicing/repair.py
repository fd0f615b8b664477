"""Close the open chains one plane's section leaves behind on open or non-manifold meshes.

Chain ends are joined to chain starts nearest first: ends within the join tolerance are the same
point seen from two faces (non-manifold edges); ends farther apart but within the gap limit are a
hole in the surface, bridged by a straight segment. What still cannot close is dropped and counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray

# Each end looks at this many nearest starts; plenty for the few open chains per plane.
_NEIGHBOURS = 8


@dataclass(frozen=True)
class Closure:
    rings: list[FloatArray]
    joined: int
    bridged: int
    wide: int
    widest_mm: float


def _candidate_links(heads: FloatArray, tails: FloatArray, gap_mm: float) -> list[tuple[float, int, int]]:
    # Here, not at the top: scipy.spatial costs 0.3 s of start-up, and only sections with open chains need it.
    from scipy.spatial import cKDTree

    tree = cKDTree(heads)
    k = min(_NEIGHBOURS, len(heads))
    dist, idx = tree.query(tails, k=k, distance_upper_bound=gap_mm)
    dist = np.asarray(dist).reshape(len(tails), k)
    idx = np.asarray(idx).reshape(len(tails), k)
    ok = np.isfinite(dist)
    tail_of, _ = np.nonzero(ok)
    return sorted(zip(dist[ok].tolist(), tail_of.tolist(), idx[ok].tolist(), strict=True))


def _link_nearest(chains: list[FloatArray], gap_mm: float) -> tuple[list[int], list[float]]:
    """Greedy nearest-first links tail -> head; returns successor per chain and the gap widths."""
    heads = np.array([c[0] for c in chains])
    tails = np.array([c[-1] for c in chains])
    successor = [-1] * len(chains)
    has_pred = [False] * len(chains)
    gaps = []
    for dist, tail, head in _candidate_links(heads, tails, gap_mm):
        if successor[tail] < 0 and not has_pred[head]:
            successor[tail] = head
            has_pred[head] = True
            gaps.append(dist)
    return successor, gaps


def _walk(chains: list[FloatArray], successor: list[int]) -> tuple[list[FloatArray], list[FloatArray]]:
    """Split the link graph into rings (cycles) and merged open paths."""
    has_pred = [False] * len(chains)
    for s in successor:
        if s >= 0:
            has_pred[s] = True
    seen = [False] * len(chains)
    paths = []
    for head in (i for i in range(len(chains)) if not has_pred[i]):
        parts, i = [], head
        while i >= 0:
            seen[i] = True
            parts.append(chains[i])
            i = successor[i]
        paths.append(np.vstack(parts))
    rings = []
    for first in range(len(chains)):
        if not seen[first]:
            parts, i = [], first
            while not seen[i]:
                seen[i] = True
                parts.append(chains[i])
                i = successor[i]
            rings.append(np.vstack(parts))
    return rings, paths


def close_chains(chains: list[FloatArray], join_mm: float, gap_mm: float) -> Closure:
    """Link open chains ((n_i, 2) float64 mm each) into rings; nothing is dropped.

    Gaps up to ``gap_mm`` are closed nearest first; the paths that remain are then linked to the
    nearest remaining ends whatever the distance (and finally closed on themselves), and counted
    as wide gaps so the caller can warn.
    """
    if not chains:
        return Closure([], 0, 0, 0, 0.0)
    successor, gaps = _link_nearest(chains, max(gap_mm, join_mm, 1e-9))
    rings, paths = _walk(chains, successor)
    joined = sum(1 for g in gaps if g <= join_mm)
    bridged = len(gaps) - joined
    wide_gaps: list[float] = []
    if paths:
        successor, wide_gaps = _link_nearest(paths, np.inf)
        more_rings, rest = _walk(paths, successor)
        rings.extend(more_rings)
        wide_gaps.extend(float(np.linalg.norm(p[-1] - p[0])) for p in rest)
        rings.extend(rest)
    return Closure(rings, joined, bridged, len(wide_gaps), max(wide_gaps, default=0.0))
