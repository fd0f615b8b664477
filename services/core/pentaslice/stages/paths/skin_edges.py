"""Skin edge support: infill lines under the edges of the skin above (Cura's Skin Edge Support).

Where a top face slopes across the layers (every sloped roof, and the ends of a tilted five-axis
component), each layer's skin reaches past the skin under it by the slope's step, over sparse
infill. The skin's lines end there over the infill's open cells: the last millimetre or so of every
line is held by nothing. One line traced under that edge, in each of the ``skin_edge_support_layers``
infill layers below, gives the line ends something to land on; the traced line itself is a short
straight-ish run across the infill below it, anchored where it crosses the infill's lines.

The skin region of a layer above is rebuilt from its section and its sparse mask, as ``plan_island``
does, with the fill region taken as the section less its walls' thickness (the whole section would
make a skin of the wall band on every sloped layer, and its anchor an edge all round): the edge that
matters lies inside the part, away from the walls, and the traced line is clipped to this layer's
own sparse regions anyway.
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.infill import Owned
from pentaslice.stages.paths.island import split_solid
from pentaslice.stages.paths.sections import inset, rings, to_shapely
from pentaslice.stages.paths.skins import SparseMask

EDGE_INSET_WIDTHS = 0.5
"""The traced line runs this many line widths inside the skin above: under the skin lines' last bead."""
REACH_WIDTHS = 1.5
"""How far past the clipped stretch a traced line's ends are carried on, to the region's edge."""
STRAIGHTEN_WIDTHS = 1.0
"""The traced edge is straightened (Douglas-Peucker) to within this many line widths: a scanned part's
mask edge ripples, and a rippled line over open infill cells is held only where it crosses a line
below, while a straight one spans from crossing to crossing like a bridge."""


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
    x0, y0, x1, y1 = shapely.bounds(lines).tolist()
    for n, region in enumerate(sparse):
        if region.is_empty():
            continue
        rx0, ry0, rx1, ry1 = region.bounds()
        if rx0 > x1 or rx1 < x0 or ry0 > y1 or ry1 < y0:
            continue  # most islands of a layer lie nowhere near the skin above
        room = inset(region, -width)
        if room.is_empty():
            continue
        inside = shapely.intersection(lines, to_shapely(room))
        if inside.is_empty:
            continue
        whole = to_shapely(region)
        for part in shapely.get_parts(shapely.line_merge(inside)):
            if part.geom_type != "LineString" or part.length < min_length_mm:
                continue
            straight = shapely.simplify(part, STRAIGHTEN_WIDTHS * width)
            out.append((n, _reaching(np.asarray(straight.coords, dtype=np.float64)[:, :2], whole, width)))
    return out


def _reaching(line: FloatArray, region: shapely.MultiPolygon, width: float) -> FloatArray:
    """``line`` with both ends carried on straight to the edge of ``region`` (at most
    ``REACH_WIDTHS`` widths): a line that stops where the wall or the layer's skin begins is held
    there, as infill is, instead of ending over an open cell of the infill below."""
    reach = REACH_WIDTHS * width
    head = line[0] + reach * _unit(line[0] - line[1])
    tail = line[-1] + reach * _unit(line[-1] - line[-2])
    longer = shapely.intersection(shapely.linestrings(np.vstack([head, line, tail])), region)
    pieces = [p for p in shapely.get_parts(shapely.line_merge(longer)) if p.geom_type == "LineString"]
    if not pieces:
        return line
    mid = shapely.Point(line[len(line) // 2])
    best = min(pieces, key=lambda p: p.distance(mid))
    return np.asarray(best.coords, dtype=np.float64)[:, :2]


def _unit(v: FloatArray) -> FloatArray:
    n = float(np.hypot(v[0], v[1]))
    return v / n if n > 0 else v
