"""Thin helpers over manifold3d ``CrossSection`` (Clipper2) used inside the path planner.

The planner stays on CrossSection objects between steps because converting to ``Area`` and back
on every offset would cost more than the offsets themselves.
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.geometry.types import Area, FloatArray

MITER_LIMIT = 2.0
"""Clipper2's smallest miter limit: corners stay sharp down to 60 degrees, sharper ones are squared."""


def area_section(area: Area, simplify_mm: float) -> mf.CrossSection:
    """One CrossSection holding every island of ``area``, with near-collinear points removed.

    Sections straight from a mesh carry many collinear points; dropping them makes every later
    offset several times faster.
    """
    rings = [np.asarray(loop.points) for loop in area.loops()]
    if not rings:
        return mf.CrossSection()
    section = mf.CrossSection(rings, mf.FillRule.Positive)
    return section.simplify(simplify_mm) if simplify_mm > 0 else section


def inset(section: mf.CrossSection, delta_mm: float) -> mf.CrossSection:
    """Grow (delta > 0) or shrink (delta < 0) with sharp-ish (miter) corners."""
    if section.is_empty() or delta_mm == 0.0:
        return section
    return section.offset(delta_mm, mf.JoinType.Miter, MITER_LIMIT, 0)


def rings(section: mf.CrossSection) -> list[FloatArray]:
    """Every ring ((n, 2) float64 mm, first point not repeated): outers CCW, holes CW."""
    if section.is_empty():
        return []
    return [np.asarray(r, dtype=np.float64) for r in section.to_polygons() if len(r) >= 3]


def parts(section: mf.CrossSection) -> list[mf.CrossSection]:
    """Connected pieces (one outer ring each, with its holes)."""
    if section.is_empty():
        return []
    return list(section.decompose())


def ring_area(points: FloatArray) -> float:
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x[:-1], y[1:]) - np.dot(y[:-1], x[1:]) + x[-1] * y[0] - y[-1] * x[0])


def to_shapely(section: mf.CrossSection) -> shapely.MultiPolygon:
    """The region as a shapely MultiPolygon (outer rings with the holes they contain)."""
    polygons = []
    for part in parts(section):
        part_rings = rings(part)
        outers = [r for r in part_rings if ring_area(r) > 0]
        holes = [r for r in part_rings if ring_area(r) < 0]
        if len(outers) == 1:
            polygons.append(shapely.Polygon(outers[0], holes))
        else:
            polygons.extend(_nest(outers, holes))
    return shapely.MultiPolygon(polygons)


def _nest(outers: list[FloatArray], holes: list[FloatArray]) -> list[shapely.Polygon]:
    shells = [shapely.Polygon(o) for o in outers]
    owned: list[list[FloatArray]] = [[] for _ in outers]
    for hole in holes:
        inside = shapely.contains_xy(np.array(shells, dtype=object), hole[0, 0], hole[0, 1])
        if inside.any():
            owned[int(np.argmax(inside))].append(hole)
    return [shapely.Polygon(o, h) for o, h in zip(outers, owned, strict=True)]
