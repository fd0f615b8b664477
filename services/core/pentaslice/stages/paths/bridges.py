"""Bridges: skin over air printed as straight lines across the span, from anchor to anchor.

Where a layer's solid region lies over neither the layer below nor support (a span the support
stage left open because the part holds it on two sides or all round), skin lines at the usual
alternating skin angle would cross the gap diagonally, longer than the span and often ending in
the air. Like PrusaSlicer's ``BridgeDetector``, each span is grown into the material around it
(its anchors), and lines ``ANGLE_STEP_DEG`` apart in direction are tried on that region: the
direction whose lines carry the most length over air with both ends over material wins; among
directions within ``COVERAGE_TOLERANCE`` of the best, the one whose longest stretch over air is
shortest (a square hole gets lines parallel to a side, not diagonals). A span no direction
anchors at both ends on at least ``MIN_ANCHORED_RATIO`` of its length (an overhang held on one
side only) is not a bridge and keeps the usual skin.

Only the first layer over the air is concerned: the layers above rest on it. Whether a point is
over air is decided on the same scanlines the lines are cut on (``in_air``), so no point-in-polygon
test is needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf
import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.hatch import Boundary, boundary, hatch
from pentaslice.stages.paths.linking import link_zigzag
from pentaslice.stages.paths.sections import inset, parts, rings

ANGLE_STEP_DEG = 5.0
"""Directions tried for a bridge's lines, over half a turn."""
COVERAGE_TOLERANCE = 0.05
"""Directions anchoring at least this much less than the best still compete on their longest
stretch: the scoring lines are a discrete sample, so equally good directions differ by a line or two."""
MIN_ANCHORED_RATIO = 0.3
"""A span whose best direction anchors less of its length than this at both ends is not a bridge."""
SCORE_LINES = 60
"""At least this many scoring lines across a bridge region (closer than the print spacing when small)."""
NOISE_MM2 = 1e-3
"""Less area over air than this is boolean rounding."""
LINK_SPACINGS = 2.0
"""Connectors between bridge lines up to this many spacings long (along the boundary) are printed,
like skin's; only between line ends over material."""
EDGE_MARGIN_MM = 1.0
"""The air is kept this far around a bridge region: every line end is then strictly inside or outside it."""


@dataclass(frozen=True)
class Bridge:
    """Skin lines at ``angle_deg`` over ``region`` (where their centres go: a span over air grown into its
    anchors, inside the island's fill region); ``air``: the layer's area over air around the region."""

    region: mf.CrossSection
    angle_deg: float
    air: mf.CrossSection


@dataclass(frozen=True)
class BridgedFill:
    """An island's fill once its bridges are taken out: bridge regions, and the solid and sparse rest."""

    bridges: tuple[Bridge, ...]
    solid: mf.CrossSection
    sparse: mf.CrossSection


def opening(section: mf.CrossSection, radius_mm: float) -> mf.CrossSection:
    """``section`` without the parts narrower than twice ``radius_mm`` (shrink, then grow back)."""
    return inset(inset(section, -radius_mm), radius_mm)


def _family(angle_deg: float) -> tuple[FloatArray, FloatArray]:
    theta = np.radians(angle_deg)
    return np.array([-np.sin(theta), np.cos(theta)]), np.array([np.cos(theta), np.sin(theta)])


@dataclass(frozen=True)
class _AirLines:
    """The air cut by one line family: crossings sorted along each scanline, and the length over air
    accumulated along the scanline up to each crossing."""

    line: np.ndarray
    key: FloatArray
    before: FloatArray
    along: FloatArray
    scale: float
    normal: FloatArray
    direction: FloatArray
    spacing: float
    phase: float


def _air_lines(air: Boundary, angle_deg: float, spacing: float, phase: float, reach_mm: float) -> _AirLines:
    """``reach_mm``: more than any |coordinate| along the lines of the points asked about later."""
    normal, along = _family(angle_deg)
    h = hatch(air, angle_deg, spacing, phase, 0.0)
    t = h.xy @ along
    scale = 2.0 * (reach_mm + float(np.abs(t).max(initial=0.0)) + 1.0)
    # in the crossings of one scanline, [2j, 2j+1] is an air interval; its length counts from 2j+1 on
    inside = np.zeros(len(t))
    inside[1::2] = t[1::2] - t[0::2]
    total = np.cumsum(inside)
    first = np.searchsorted(h.line, h.line, side="left")
    before = total - np.where(first > 0, total[first - 1], 0.0)
    key = h.line * scale + t
    return _AirLines(h.line, key, before, t, scale, normal, along, spacing, phase)


def _where(lines: _AirLines, points: FloatArray) -> tuple[np.ndarray, np.ndarray, FloatArray]:
    """Per point (on the family's scanlines): over air?, index of the last crossing at or before it on
    its scanline (-1: none), its coordinate along the line."""
    line = np.rint((points @ lines.normal - lines.phase) / lines.spacing).astype(np.int64)
    t = points @ lines.direction
    last = np.searchsorted(lines.key, line * lines.scale + t, side="right") - 1
    first = np.searchsorted(lines.line, line, side="left")
    last = np.where(last >= first, last, -1)
    return (last >= 0) & ((last - first) % 2 == 0), last, t


def in_air(air: mf.CrossSection, angle_deg: float, spacing: float, phase: float, points: FloatArray) -> np.ndarray:
    """(p,) bool: the points ((p, 2) float64 mm, lying on the family's scanlines) over ``air``."""
    if air.is_empty() or not len(points):
        return np.zeros(len(points), dtype=bool)
    reach = float(np.abs(points).max(initial=0.0))
    inside, _, _ = _where(_air_lines(boundary(rings(air)), angle_deg, spacing, phase, reach), points)
    return inside


def _air_length(lines: _AirLines, a: FloatArray, b: FloatArray) -> tuple[np.ndarray, FloatArray]:
    """For segments a -> b ((s, 2) each) on the scanlines: (s, 2) bool ends over air, (s,) length over air."""
    ends_in, ends_last, ends_t = _where(lines, np.concatenate([a, b]))
    n = len(a)

    def covered(k: slice) -> FloatArray:
        last, t, inside = ends_last[k], ends_t[k], ends_in[k]
        base = np.where(last >= 0, lines.before[np.maximum(last, 0)], 0.0)
        since = np.where(inside, t - lines.along[np.maximum(last, 0)], 0.0)
        out: FloatArray = base + since
        return out

    length = np.abs(covered(slice(n, None)) - covered(slice(0, n)))
    return np.stack([ends_in[:n], ends_in[n:]], axis=1), length


def bridge_angle(
    region: mf.CrossSection, air: mf.CrossSection, spacing_mm: float, min_length_mm: float
) -> float | None:
    """Direction (degrees, 0..180) for lines across ``region`` over ``air``, or None when none anchors the
    span at both ends (see the module notes)."""
    region_rings = rings(region)
    if not region_rings or air.is_empty():
        return None
    x0, y0, x1, y1 = region.bounds()
    step = min(spacing_mm, max(x1 - x0, y1 - y0) / SCORE_LINES)
    bnd, air_bnd = boundary(region_rings), boundary(rings(air))
    reach = float(np.abs(bnd.points).max())
    angles = np.arange(0.0, 180.0, ANGLE_STEP_DEG)
    covered = np.zeros(len(angles))
    longest = np.full(len(angles), np.inf)
    total = np.zeros(len(angles))
    for n, angle in enumerate(angles.tolist()):
        segs = hatch(bnd, angle, step, 0.0, min_length_mm).segments
        if not len(segs):
            continue
        ends, over_air = _air_length(_air_lines(air_bnd, angle, step, 0.0, reach), segs[:, 0], segs[:, 1])
        anchored = ~ends.any(axis=1) & (over_air > 0.0)
        total[n] = over_air.sum()
        if anchored.any():
            covered[n] = over_air[anchored].sum()
            longest[n] = over_air[anchored].max()
    best = covered.max()
    if best <= 0.0 or best < MIN_ANCHORED_RATIO * total.max():
        return None
    near = covered >= (1.0 - COVERAGE_TOLERANCE) * best
    return float(angles[near][np.argmin(longest[near])])


def island_bridges(
    solid: mf.CrossSection,
    sparse: mf.CrossSection,
    span: mf.CrossSection,
    air: mf.CrossSection,
    width_mm: float,
    spacing_mm: float,
    anchor_mm: float,
    min_length_mm: float,
) -> BridgedFill | None:
    """Bridges of one island, or None when it has none.

    ``span``: the island's solid region over air; ``air``: the layer's area over air (beyond the fill
    region too, so a line end at a free edge is seen over air). Spans narrower than two line widths are
    left to the usual skin (any line crosses them). Each bridge region is the span grown ``anchor_mm``
    into the fill (solid and sparse); the solid and sparse regions left are returned without it.
    """
    span = opening(span, width_mm)
    if span.is_empty() or span.area() <= NOISE_MM2:
        return None
    fill = solid if sparse.is_empty() else solid + sparse
    grown = inset(span, anchor_mm) ^ fill
    bridges = []
    for region in parts(grown):
        x0, y0, x1, y1 = region.bounds()
        box = mf.CrossSection.square((x1 - x0 + 2 * EDGE_MARGIN_MM, y1 - y0 + 2 * EDGE_MARGIN_MM))
        local = air ^ box.translate((x0 - EDGE_MARGIN_MM, y0 - EDGE_MARGIN_MM))
        angle = bridge_angle(region, local, spacing_mm, min_length_mm)
        if angle is not None:
            bridges.append(Bridge(region, angle, local))
    if not bridges:
        return None
    taken = bridges[0].region if len(bridges) == 1 else mf.CrossSection.compose([b.region for b in bridges])
    # what the bridges leave of the solid region along their edges is boolean slivers, not skin
    rest = opening(solid - taken, 0.25 * width_mm)
    left = sparse if sparse.is_empty() else sparse - taken
    return BridgedFill(tuple(bridges), rest, left)


def bridge_lines(bridge: Bridge, spacing_mm: float, min_length_mm: float) -> list[FloatArray]:
    """Straight lines ``spacing_mm`` apart across the bridge region ((n, 2) float64 mm polylines), linked
    into zigzags only by connectors between line ends over material, so none runs along an edge over air."""
    bnd = boundary(rings(bridge.region))
    h = hatch(bnd, bridge.angle_deg, spacing_mm, 0.0, min_length_mm)
    if not h.keep.any():
        return []
    anchored = ~in_air(bridge.air, bridge.angle_deg, spacing_mm, 0.0, h.xy)
    return [path for _, path in link_zigzag(h, LINK_SPACINGS * spacing_mm, anchored)]
