"""Walls (perimeters) of one island, the thin parts no wall fits, and the region left to fill."""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.sections import inset, rings


@dataclass(frozen=True)
class WallPlan:
    """walls: (level, ring) with level 0 the outer wall and ring (n, 2) float64 mm, not closed;
    gaps: (level, region) parts of the island that the wall at that level leaves uncovered
    (level 0: thinner than a line, no wall fits; deeper: between two walls); fill: where the
    centrelines of skin and infill may go."""

    walls: tuple[tuple[int, FloatArray], ...]
    gaps: tuple[tuple[int, mf.CrossSection], ...]
    fill: mf.CrossSection


def _gap(
    outer: mf.CrossSection, centre: mf.CrossSection, step_mm: float, edge_mm: float, half_mm: float, min_area_mm2: float
) -> mf.CrossSection | None:
    """What the bead around ``centre`` leaves uncovered of the region it should fill.

    ``centre`` is ``outer`` inset by ``step_mm``; growing it back restores ``outer`` except where
    that was too thin, and the area comparison skips the boolean on the (usual) islands where
    nothing is lost. The region to fill is ``outer`` inset by ``edge_mm``: the island itself for
    the outer wall, the inner edge of the previous wall's bead (half a width in) otherwise.
    """
    restored = inset(centre, step_mm)
    if outer.area() - restored.area() <= min_area_mm2:
        return None
    region = inset(outer, -edge_mm)
    gap = region - inset(centre, half_mm)
    return None if gap.is_empty() else gap


def plan_walls(
    island: mf.CrossSection,
    width_mm: float,
    spacing_mm: float,
    wall_count: int,
    overlap_ratio: float,
    min_gap_area_mm2: float,
) -> WallPlan:
    """Inset the island by half a line width, then one line spacing per further wall.

    A gap at level k is the region inside wall k-1 (the island for k = 0) minus what wall k's bead
    covers: exactly the parts too thin for wall k. The fill region is the innermost centreline
    inset by half a width, grown back by the overlap. With no walls the whole island is filled,
    line ends half a width inside the outline.
    """
    half = 0.5 * width_mm
    centres = [inset(island, -half)]
    for _ in range(1, wall_count):
        if centres[-1].is_empty():
            break
        centres.append(inset(centres[-1], -spacing_mm))
    gaps = _gaps(island, centres, width_mm, spacing_mm, min_gap_area_mm2)
    if wall_count == 0:
        return WallPlan((), gaps, centres[0])
    walls = tuple((level, ring) for level, centre in enumerate(centres) for ring in rings(centre))
    if len(centres) < wall_count or centres[-1].is_empty():
        return WallPlan(walls, gaps, mf.CrossSection())
    return WallPlan(walls, gaps, inset(centres[-1], -half + overlap_ratio * width_mm))


def _gaps(
    island: mf.CrossSection, centres: list[mf.CrossSection], width_mm: float, spacing_mm: float, min_area_mm2: float
) -> tuple[tuple[int, mf.CrossSection], ...]:
    """Gaps level by level; when the innermost wall grown back restores the whole island nothing
    was lost at any level (an opening by a larger disc removes at least what a smaller one does),
    so one offset answers for all levels on most islands."""
    half = 0.5 * width_mm
    reach = half + (len(centres) - 1) * spacing_mm
    innermost = centres[-1]
    if len(centres) > 1 and not innermost.is_empty() and island.area() - inset(innermost, reach).area() <= min_area_mm2:
        return ()
    found = []
    outer = island
    for level, centre in enumerate(centres):
        step, edge = (half, 0.0) if level == 0 else (spacing_mm, half)
        gap = _gap(outer, centre, step, edge, half, min_area_mm2)
        if gap is not None:
            found.append((level, gap))
        outer = centre
    return tuple(found)
