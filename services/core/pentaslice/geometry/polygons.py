"""Polygon offsets and booleans on ``Area``s, done by Clipper2 through manifold3d's CrossSection.

Every function takes and returns frozen ``Area`` values; CrossSection never leaks out, so the
rest of the pipeline does not depend on which engine does the work.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Literal

import manifold3d as mf
import numpy as np

from pentaslice.geometry.types import Area, FloatArray, Island, Loop, signed_area

Join = Literal["miter", "round", "square"]
_JOINS = {"miter": mf.JoinType.Miter, "round": mf.JoinType.Round, "square": mf.JoinType.Square}


def to_cross_section(area: Area) -> mf.CrossSection:
    rings = [np.asarray(loop.points) for loop in area.loops()]
    if not rings:
        return mf.CrossSection()
    return mf.CrossSection(rings, mf.FillRule.Positive)


FillRule = Literal["nonzero", "positive", "evenodd"]


def rings_to_cross_section(rings: Sequence[FloatArray], fill: FillRule) -> mf.CrossSection:
    """Resolve arbitrary (possibly overlapping, self-intersecting) rings into a clean region."""
    rule = {"nonzero": mf.FillRule.NonZero, "positive": mf.FillRule.Positive, "evenodd": mf.FillRule.EvenOdd}[fill]
    kept = [np.asarray(r, dtype=np.float64) for r in rings if len(r) >= 3]
    if not kept:
        return mf.CrossSection()
    return mf.CrossSection(kept, rule)


def from_cross_section(section: mf.CrossSection, min_area_mm2: float = 0.0) -> Area:
    """Split a CrossSection into islands: one counter-clockwise outer ring and its clockwise holes."""
    if section.is_empty():
        return Area()
    islands = []
    for part in section.decompose():
        outers: list[Loop] = []
        holes: list[Loop] = []
        for ring in part.to_polygons():
            pts = np.asarray(ring, dtype=np.float64)
            if len(pts) < 3:
                continue
            a = signed_area(pts)
            if abs(a) < min_area_mm2:
                continue
            (outers if a > 0 else holes).append(Loop(pts))
        if len(outers) == 1:
            islands.append(Island(outers[0], tuple(holes)))
        elif outers:
            # decompose() normally yields one outer per part; keep every piece if it does not
            islands.extend(_assign_holes(outers, holes))
    islands.sort(key=lambda i: (float(i.outer.points[:, 1].min()), float(i.outer.points[:, 0].min())))
    return Area(tuple(islands))


def _assign_holes(outers: list[Loop], holes: list[Loop]) -> list[Island]:
    from shapely import Point, Polygon

    polys = [Polygon(o.points) for o in outers]
    owned: list[list[Loop]] = [[] for _ in outers]
    for hole in holes:
        probe = Point(hole.points[0])
        for i, poly in enumerate(polys):
            if poly.contains(probe) or poly.touches(probe):
                owned[i].append(hole)
                break
    return [Island(o, tuple(h)) for o, h in zip(outers, owned, strict=True)]


def offset(area: Area, delta_mm: float, join: Join = "miter", min_area_mm2: float = 0.0) -> Area:
    """Grow (delta > 0) or shrink (delta < 0) an area; islands that vanish are dropped."""
    if area.is_empty:
        return area
    section = to_cross_section(area).offset(delta_mm, _JOINS[join], 2.0, 0)
    return from_cross_section(section, min_area_mm2)


def offset_section(section: mf.CrossSection, delta_mm: float, join: Join = "miter") -> mf.CrossSection:
    return section.offset(delta_mm, _JOINS[join], 2.0, 0)


def union(areas: Iterable[Area]) -> Area:
    sections = [to_cross_section(a) for a in areas if not a.is_empty]
    if not sections:
        return Area()
    return from_cross_section(mf.CrossSection.batch_boolean(sections, mf.OpType.Add))


def difference(area: Area, minus: Area, min_area_mm2: float = 0.0) -> Area:
    if area.is_empty or minus.is_empty:
        return area
    return from_cross_section(to_cross_section(area) - to_cross_section(minus), min_area_mm2)


def intersection(a: Area, b: Area, min_area_mm2: float = 0.0) -> Area:
    if a.is_empty or b.is_empty:
        return Area()
    return from_cross_section(to_cross_section(a) ^ to_cross_section(b), min_area_mm2)
