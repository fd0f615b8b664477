"""Seams held from below: a wall loop of a layer partly over air starts and ends over material.

A loop's seam is where it starts and stops, with a retraction and a blob: over air (a span the layer
bridges, an overhang's edge) that end has nothing to stick to, so the strand hangs from there and
the bridge or overhang it belongs to loses an anchor. On such layers each loop's vertices are marked
with whether the layer below (or the support under the layer) holds them, a quarter width in from its
edge; the seam then goes at a held vertex by the usual rule, as PrusaSlicer's seam placer keeps
seams off overhangs. Layers wholly over material keep every vertex (no marks, no cost).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import manifold3d as mf
import shapely

from pentaslice.stages.paths.bridges import opening
from pentaslice.stages.paths.island import IslandPlan
from pentaslice.stages.paths.ordering import Piece
from pentaslice.stages.paths.sections import inset, to_shapely

HELD_WIDTHS = 0.25
"""A vertex is held when it lies this many line widths inside what is under it: an outer wall over a
wall below (half a width in) is held, a vertex at the edge of a span is not."""


def held_seams(
    islands: list[IslandPlan],
    section: mf.CrossSection,
    below: mf.CrossSection,
    support: Callable[[], mf.CrossSection | None],
    width_mm: float,
) -> list[IslandPlan]:
    """``islands`` of a layer whose region is ``section``, their loops marked where what lies under the
    layer (``below``, the layer under it, and the ``support()`` under the layer, asked for only when the
    layer reaches past ``below``) holds them; unchanged when nothing of the layer is over air."""
    least = width_mm * width_mm
    # slivers thinner than two widths along the edge are a scan's ripples or a gentle slope, not air
    over = section - below
    if over.area() < least or (over := opening(over, width_mm)).area() < least:
        return islands
    held = support()
    if held is not None and (over - held).area() < least:
        return islands
    holder = below if held is None else below + held
    firm = inset(holder, -HELD_WIDTHS * width_mm)
    if firm.is_empty():
        return islands
    region = to_shapely(firm)
    shapely.prepare(region)
    out = []
    for island in islands:
        levels = tuple(tuple(_marked(piece, region) for piece in level) for level in island.wall_levels)
        out.append(replace(island, wall_levels=levels))
    return out


def _marked(piece: Piece, region: shapely.Geometry) -> Piece:
    if not piece.closed:
        return piece
    held = shapely.contains_xy(region, piece.points[:, 0], piece.points[:, 1])
    # every vertex held: any seam is fine; none held: no choice to make
    return piece if held.all() or not held.any() else replace(piece, seam_ok=held)
