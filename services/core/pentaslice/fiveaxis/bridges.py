"""Bridges inside a component: flat ceilings its own material holds on two sides, within the bridge length.

A component prints planar layers, and the path stage prints a flat span over air that the layer
below holds on two sides as a bridge (straight lines anchor to anchor, ``stages/paths/bridges``),
as in 3-axis printing. Such a ceiling (the span between a π's legs) needs no cut and no support,
so it must not count as surface that would print in the air. The rule is the support stage's
(``stages/supports/bridges``), seen in the component's own frame: a span is bridged when the
section just under it holds its rim in two separate places, or nearly all round, and none of it is
farther than half the bridge length from where it is held.
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.fiveaxis.components import Component, to_manifold
from pentaslice.fiveaxis.frames import frame_rotation
from pentaslice.fiveaxis.overhang import overhanging_faces
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.polygons import from_cross_section

CEILING_SPREAD_MM = 1.0
"""A ceiling is bridged only if it is this flat: bridge lines lie in one layer. Its facets may tilt
(a scan's ripples), so this, not each facet's angle as in the support stage, says what is flat."""
LEVEL_GAP_MM = 0.3
"""Overhanging faces whose heights leave no gap wider than this belong to one ceiling (wider than a scan's ripples)."""
BELOW_MM = 0.1
"""The section this far under a ceiling is what holds it."""
RIM_MM = 0.5
"""The rim of a span: material within this distance of it holds it."""
ENCLOSED_SHARE = 0.9
"""A span whose rim rests on material for this share is held all round (a roof over a hole)."""
REACH_SLACK_MM = 0.05


def bridged_mm2(component: Component, cuts: list[CutPlane], overhang_deg: float, bridge_max_mm: float) -> float:
    """Area (mm^2) of ``component``'s faces overhanging more than ``overhang_deg`` that print as bridges."""
    mask, _ = overhanging_faces(component, cuts, overhang_deg)
    if bridge_max_mm <= 0.0 or not mask.any():
        return 0.0
    rotation = frame_rotation(component.build_direction)
    tri = component.mesh.triangles[mask] @ rotation.T  # in the frame: the build direction is +Z
    height = tri[:, :, 2].mean(axis=1)
    order = np.argsort(height)
    # ceilings: runs of heights without a gap of LEVEL_GAP_MM (a scan's rippled ceiling is one)
    level = np.empty(len(height), dtype=np.int64)
    level[order] = np.concatenate([[0], np.cumsum(np.diff(height[order]) > LEVEL_GAP_MM)])
    solid = to_manifold(component.mesh).transform(np.column_stack([rotation, np.zeros(3)]))
    total = 0.0
    for value in np.unique(level):
        faces = tri[level == value]
        if np.ptp(faces[:, :, 2]) > CEILING_SPREAD_MM:
            continue  # a sloped ceiling: bridge lines lie in one layer
        ceiling = shapely.union_all(shapely.polygons(faces[:, :, :2]))
        below = _section(solid, float(faces[:, :, 2].min()) - BELOW_MM)
        for span in getattr(ceiling, "geoms", [ceiling]):
            if span.area > 0.0 and _held(span, below, bridge_max_mm):
                total += float(span.area)
    return total


def _section(solid: mf.Manifold, z: float) -> shapely.Geometry:
    """The solid's section at height ``z`` of its frame, as shapely geometry."""
    islands = from_cross_section(solid.slice(z)).islands
    return shapely.MultiPolygon([shapely.Polygon(i.outer.points, [h.points for h in i.holes]) for i in islands])


def _held(span: shapely.Geometry, below: shapely.Geometry, bridge_max_mm: float) -> bool:
    rim = span.buffer(RIM_MM).difference(span)
    anchors = rim.intersection(below)
    if anchors.is_empty:
        return False
    pieces = [g for g in getattr(anchors, "geoms", [anchors]) if g.area > 1e-3]
    if len(pieces) < 2 and anchors.area < ENCLOSED_SHARE * rim.area:
        return False
    far = span.difference(anchors.buffer(bridge_max_mm / 2.0 + REACH_SLACK_MM))
    return bool(far.area <= 1e-3)
