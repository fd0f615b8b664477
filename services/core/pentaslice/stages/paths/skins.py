"""Which part of each layer must be solid: not covered by the N layers above or below.

The layers above layer i that must all cover a point for it to be sparse are i+1..i+N, a
window of N consecutive layer areas; below, i-N..i-1. Window intersections are computed for
every start at once with the van Herk / Gil-Werman scheme (prefix and suffix intersections inside
blocks of N layers, then one intersection per window), about three booleans per layer whatever N.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeAlias

import manifold3d as mf

SparseMask: TypeAlias = "mf.CrossSection | None"
"""A region that keeps infill sparse; None means no limit (the whole plane)."""


def _isect(a: mf.CrossSection, b: mf.CrossSection) -> mf.CrossSection:
    if a.is_empty() or b.is_empty():
        return mf.CrossSection()
    return a ^ b


def window_intersections(sections: Sequence[mf.CrossSection], n: int) -> list[mf.CrossSection]:
    """Intersection of sections[s : s + n] for every s in 0..len - n (n >= 1)."""
    count = len(sections)
    if n > count:
        return []
    if n == 1:
        return list(sections)
    prefix: list[mf.CrossSection] = list(sections)
    suffix: list[mf.CrossSection] = list(sections)
    for i in range(count):
        if i % n:
            prefix[i] = _isect(prefix[i - 1], sections[i])
    for i in range(count - 2, -1, -1):
        if (i + 1) % n:
            suffix[i] = _isect(suffix[i + 1], sections[i])
    out = []
    for s in range(count - n + 1):
        e = s + n - 1
        out.append(suffix[s] if s % n == 0 else _isect(suffix[s], prefix[e]))
    return out


def sparse_masks(sections: Sequence[mf.CrossSection], top_layers: int, bottom_layers: int) -> list[SparseMask]:
    """Per layer, the region where infill may stay sparse (covered above and below), or None.

    Layers whose window runs past the first or last layer get an empty mask: all solid.
    """
    count = len(sections)
    above = window_intersections(sections, top_layers) if top_layers else []
    below = above if bottom_layers == top_layers else window_intersections(sections, bottom_layers)
    masks: list[SparseMask] = []
    for i in range(count):
        top: SparseMask = None
        if top_layers:
            top = above[i + 1] if i + top_layers < count else mf.CrossSection()
        bottom: SparseMask = None
        if bottom_layers:
            bottom = below[i - bottom_layers] if i >= bottom_layers else mf.CrossSection()
        if top is None:
            masks.append(bottom)
        elif bottom is None:
            masks.append(top)
        else:
            masks.append(_isect(top, bottom))
    return masks
