"""Skin edge support: infill lines under the edges of the skin above (Cura's Skin Edge Support).

Where a top face slopes across the layers (every sloped roof, and the ends of a tilted five-axis
component), each layer's skin reaches past the skin under it by the slope's step, over sparse
infill. The skin's lines end there over the infill's open cells: the last millimetre or so of every
line is held by nothing. One line traced under that edge, in each of the ``skin_edge_support_layers``
infill layers below, gives the line ends something to land on; the traced line itself is a short
straight-ish run across the infill below it, anchored where it crosses the infill's lines.

The skin region of a layer above is rebuilt from its section and its sparse mask, as ``plan_island``
does, with the fill region taken as the section less its walls' thickness: the edge that matters
lies inside the part, well away from the walls, and the traced line is clipped to this layer's own
sparse regions anyway.
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.stages.paths.infill import Owned
from pentaslice.stages.paths.island import split_solid
from pentaslice.stages.paths.sections import inset, rings, to_shapely
from pentaslice.stages.paths.skins import SparseMask

EDGE_INSET_WIDTHS = 0.5
"""The traced line runs this many line widths inside the skin above: under the skin lines' last bead."""


def skin_above(
    section: mf.CrossSection, mask: SparseMask, wall_count: int, spacing: float, anchor_mm: float
) -> mf.CrossSection:
    """The solid (skin) region of a layer with ``section`` and sparse ``mask``, as ``plan_island`` splits it."""
    if mask is None or section.is_empty():
        return mf.CrossSection()
    fill = inset(section, -wall_count * spacing)
    solid, _ = split_solid(fill, mask, anchor_mm)
    return solid


def skin_edge_lines(
    skins_above: list[mf.CrossSection], sparse: list[mf.CrossSection], width: float, min_length_mm: float
) -> list[Owned]:
    """Lines along the edges of ``skins_above`` (the skin regions of the layers above) that run over
    ``sparse`` (this layer's sparse region per island), each with its island's index.

    Only the stretches at least a line width inside a sparse region are kept: where the layer is solid
    or walled, the skin edge above already rests on it.
    """
    edges = [r for skin in skins_above if not skin.is_empty() for r in rings(inset(skin, -EDGE_INSET_WIDTHS * width))]
    if not edges:
        return []
    lines = shapely.multilinestrings([shapely.linearrings(r) for r in edges])
    out: list[Owned] = []
    for n, region in enumerate(sparse):
        room = inset(region, -width)
        if room.is_empty():
            continue
        inside = shapely.intersection(lines, to_shapely(room))
        for part in shapely.get_parts(shapely.line_merge(inside) if not inside.is_empty else inside):
            if part.geom_type != "LineString" or part.length < min_length_mm:
                continue
            out.append((n, np.asarray(part.coords, dtype=np.float64)[:, :2]))
    return out
