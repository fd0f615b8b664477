"""Connected components of an undirected graph given as an edge list, in whole-array numpy steps.

It stands in for scipy.sparse.csgraph.connected_components, whose import alone costs about 0.4 s
of a cold CLI start, and labels the same way: components are numbered in the order of their
lowest node, so results do not change with the implementation.

Hook and compress: every root of the forest points at the least root it shares an edge with,
then pointer jumping makes every tree a star again. A parent is never larger than its child, so
the root of a tree is its lowest node; each round at least halves the number of trees that still
have edges out of them, and the edges are carried between roots only, dropping those that fall
inside one tree.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pentaslice.geometry.types import IntArray


def connected_components(node_count: int, first: ArrayLike, second: ArrayLike) -> tuple[int, IntArray]:
    """(number of components, (node_count,) int64 label of every node) of the graph whose
    undirected edges join first[i] and second[i] (equal-length integer arrays in [0, node_count)).

    Components are numbered from 0 in the order of their lowest node, as scipy numbers them.
    """
    parent = np.arange(node_count, dtype=np.int64)
    spare = np.empty_like(parent)
    a = np.array(first, dtype=np.int64).reshape(-1)
    b = np.array(second, dtype=np.int64).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"edge ends differ in length: {a.shape} and {b.shape}")
    if len(a) and (min(a.min(), b.min()) < 0 or max(a.max(), b.max()) >= node_count):
        raise ValueError(f"edge ends must be nodes in [0, {node_count})")
    roots: IntArray | None = None
    while True:
        high = np.maximum(a, b)
        low = np.minimum(a, b, out=a)
        np.minimum.at(parent, high, low)
        if roots is None:
            # First round: every node was a root, so chains can run through any of them.
            parent, spare = _compress(parent, spare)
            roots = np.flatnonzero(parent == np.arange(node_count))
        else:
            # Later rounds: every node pointed at a root, so only the old roots form chains;
            # compressing those and then moving every node up one step makes stars again.
            _compress_roots(parent, roots)
            np.take(parent, parent, out=spare)
            parent, spare = spare, parent
            roots = roots[parent[roots] == roots]
        a, b = parent[low], parent[high]
        crossing = a != b
        if not crossing.any():
            break
        a, b = a[crossing], b[crossing]
    rank = np.zeros(node_count, dtype=np.int64)
    rank[roots] = np.arange(len(roots))
    labels: IntArray = rank[parent]
    return len(roots), labels


def _compress(parent: IntArray, spare: IntArray) -> tuple[IntArray, IntArray]:
    """(parent with every node pointing at its root, a spare buffer): pointer jumping over the
    whole forest, the two buffers taking turns so no jump allocates."""
    while True:
        np.take(parent, parent, out=spare)
        if np.array_equal(spare, parent):
            return parent, spare
        parent, spare = spare, parent


def _compress_roots(parent: IntArray, roots: IntArray) -> None:
    """Point every node of ``roots`` at its root, jumping only those not there yet, in place."""
    live = roots
    target = parent[live]
    while True:
        above = parent[target]
        moved = above != target
        if not moved.any():
            return
        live, target = live[moved], above[moved]
        parent[live] = target
