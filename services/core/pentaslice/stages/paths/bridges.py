"""Bridges: skin over air printed as straight lines across the span, from anchor to anchor.

Where a layer's solid region lies over neither the layer below nor support (a span the support
stage left open because the part holds it on two sides or all round), skin lines at the usual
alternating skin angle would cross the gap diagonally, longer than the span and often ending in
the air. Like PrusaSlicer's ``BridgeDetector``, each span is grown into the material around it
(its anchors), and lines in directions ``ANGLE_STEP_DEG`` apart are tried on that region: the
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

from dataclasses import dataclass, replace

import manifold3d as mf
import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.hatch import Boundary, boundary, hatch
from pentaslice.stages.paths.linking import link_zigzag
from pentaslice.stages.paths.sections import inset, parts, rings

COARSE_STEP_DEG = 15.0
"""Directions tried first for a bridge's lines, over half a turn; the best is then refined."""
ANGLE_STEP_DEG = 5.0
"""The finest step between the directions tried."""
COVERAGE_TOLERANCE = 0.05
"""Directions anchoring at least this much less than the best still compete on their longest
stretch: the scoring lines are a discrete sample, so equally good directions differ by a line or two."""
MIN_ANCHORED_RATIO = 0.3
"""A span whose best direction anchors less of its length than this at both ends is not a bridge."""
SCORE_LINES = 40
"""Scoring lines across a bridge region's longer side; at least MIN_SCORE_LINES across its shorter one,
but never closer than half the print spacing. A sample of the lines, not the printed ones: the score is
a ratio of lengths, and fewer lines are faster."""
MIN_SCORE_LINES = 8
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


@dataclass(frozen=True)
class _Scan:
    """Where K line families cut a set of rings, all families at once.

    One entry per crossing, sorted by family, scanline, then coordinate along the line, so crossings
    2j and 2j+1 bound one interval inside the rings: group (c,) int64 = family * stride + scanline
    (non-negative, sorted), t (c,) float64 mm along the line; before (c,) float64 mm: length inside
    the rings along the same scanline up to the crossing.
    """

    group: np.ndarray
    t: FloatArray
    before: FloatArray


def _directions(angles_deg: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(K, 2) normals and (K, 2) directions of the line families."""
    theta = np.radians(angles_deg)
    normals = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
    return normals, np.stack([np.cos(theta), np.sin(theta)], axis=1)


def _scan(bnd: Boundary, angles_deg: FloatArray, spacing: float, stride: int, lowest: int, scale: float) -> _Scan:
    """The rings of ``bnd`` cut by lines at every angle through normal coordinate k * spacing (k >= lowest,
    scanline k stored as k - lowest; ``stride`` more than the scanlines of one family). Crossings follow
    ``hatch``'s half-open rule, so every scanline crosses a closed ring an even number of times; they are
    sorted by the key group * scale + t (|t| < scale / 2)."""
    normals, along = _directions(angles_deg)
    k_count = len(angles_deg)
    v, u = bnd.points @ normals.T, bnd.points @ along.T
    va, vb, ua, ub = v.ravel(), v[bnd.succ].ravel(), u.ravel(), u[bnd.succ].ravel()
    k_lo = np.ceil(np.minimum(va, vb) / spacing).astype(np.int64)
    count = np.maximum(np.ceil(np.maximum(va, vb) / spacing).astype(np.int64) - k_lo, 0)
    f = np.repeat(np.arange(len(va), dtype=np.int64), count)
    line = k_lo[f] + (np.arange(len(f), dtype=np.int64) - np.repeat(np.cumsum(count) - count, count))
    tau = (line * spacing - va[f]) / (vb[f] - va[f])
    t = ua[f] + tau * (ub[f] - ua[f])
    group = (f % k_count) * stride + (line - lowest)
    order = np.argsort(group * scale + t)
    group, t = group[order], t[order]
    inside = np.zeros(len(t))
    inside[1::2] = t[1::2] - t[0::2]
    total = np.cumsum(inside)
    first = np.searchsorted(group, group, side="left")
    before = total - np.where(first > 0, total[np.maximum(first - 1, 0)], 0.0)
    return _Scan(group, t, before)


def _inside(scan: _Scan, group: np.ndarray, t: FloatArray, scale: float) -> tuple[np.ndarray, FloatArray]:
    """Per point given by scanline group and coordinate t (|t| < scale / 2): inside the rings?, and the
    length inside them along its scanline up to the point."""
    last = np.searchsorted(scan.group * scale + scan.t, group * scale + t, side="right") - 1
    first = np.searchsorted(scan.group, group, side="left")
    found = last >= first
    at = np.maximum(last, 0)
    inside = found & ((last - first) % 2 == 0)
    length = np.where(found, scan.before[at], 0.0) + np.where(inside, t - scan.t[at], 0.0)
    return inside, length


def _range(points: list[FloatArray], angles_deg: FloatArray, spacing: float) -> tuple[int, int, float]:
    """(lowest scanline, stride, key scale) covering all ``points`` ((n, 2) float64 mm) at every angle."""
    normals, along = _directions(angles_deg)
    pts = np.concatenate(points)
    v, u = pts @ normals.T, pts @ along.T
    lowest = int(np.floor(v.min() / spacing)) - 1
    stride = int(np.ceil(v.max() / spacing)) - lowest + 2
    return lowest, stride, 2.0 * (float(np.abs(u).max()) + 1.0)


def in_air(air: mf.CrossSection, angle_deg: float, spacing: float, points: FloatArray) -> np.ndarray:
    """(p,) bool: the points ((p, 2) float64 mm, lying on the scanlines at ``angle_deg`` through normal
    coordinate k * spacing) over ``air``."""
    air_rings = rings(air)
    if not air_rings or not len(points):
        return np.zeros(len(points), dtype=bool)
    angles = np.array([angle_deg])
    bnd = boundary(air_rings)
    lowest, stride, scale = _range([bnd.points, points], angles, spacing)
    normal, along = _directions(angles)
    group = np.rint(points @ normal[0] / spacing).astype(np.int64) - lowest
    inside, _ = _inside(_scan(bnd, angles, spacing, stride, lowest, scale), group, points @ along[0], scale)
    return inside


@dataclass(frozen=True)
class _Scores:
    """Per direction tried (K,): angle (degrees), length over air of the lines anchored at both ends, of
    all lines, and the longest anchored stretch over air (inf when none)."""

    angle: FloatArray
    covered: FloatArray
    total: FloatArray
    longest: FloatArray

    def join(self, other: _Scores) -> _Scores:
        return _Scores(
            np.concatenate([self.angle, other.angle]),
            np.concatenate([self.covered, other.covered]),
            np.concatenate([self.total, other.total]),
            np.concatenate([self.longest, other.longest]),
        )

    def choice(self) -> float | None:
        """The best angle by the module's rule, or None when no direction anchors enough of the span."""
        best = float(self.covered.max())
        if best <= 0.0 or best < MIN_ANCHORED_RATIO * float(self.total.max()):
            return None
        near = self.covered >= (1.0 - COVERAGE_TOLERANCE) * best
        return float(self.angle[near][np.argmin(self.longest[near])])


def _score(bnd: Boundary, air: Boundary, angles: FloatArray, step: float, min_length_mm: float) -> _Scores:
    """Lines ``step`` apart at every angle, cut by the region ``bnd`` and measured against ``air``."""
    lowest, stride, scale = _range([bnd.points, air.points], angles, step)
    lines = _scan(bnd, angles, step, stride, lowest, scale)
    inside, upto = _inside(_scan(air, angles, step, stride, lowest, scale), lines.group, lines.t, scale)
    over_air = upto[1::2] - upto[0::2]
    family = lines.group[0::2] // stride
    keep = (lines.t[1::2] - lines.t[0::2] >= max(min_length_mm, 1e-9)) & (over_air > 0.0)
    anchored = keep & ~inside[0::2] & ~inside[1::2]
    count = len(angles)
    total = np.bincount(family[keep], weights=over_air[keep], minlength=count).astype(np.float64)
    covered = np.bincount(family[anchored], weights=over_air[anchored], minlength=count).astype(np.float64)
    longest = np.full(count, -np.inf)
    np.maximum.at(longest, family[anchored], over_air[anchored])
    longest[~np.isfinite(longest)] = np.inf
    return _Scores(angles, covered, total, longest)


def bridge_angle(
    region: mf.CrossSection, air: mf.CrossSection, spacing_mm: float, min_length_mm: float
) -> float | None:
    """Direction (degrees, 0..180) for lines across ``region`` over ``air``, or None when none anchors the
    span at both ends (see the module notes).

    Directions ``COARSE_STEP_DEG`` apart are scored first, then those ``ANGLE_STEP_DEG`` apart between the
    best and its neighbours; each pass scores all its directions at once.
    """
    region_rings, air_rings = rings(region), rings(air)
    if not region_rings or not air_rings:
        return None
    x0, y0, x1, y1 = region.bounds()
    step = min(max(x1 - x0, y1 - y0) / SCORE_LINES, min(x1 - x0, y1 - y0) / MIN_SCORE_LINES)
    step = max(step, 0.5 * spacing_mm)
    # scored about the region's centre: small coordinates keep the combined sort keys exact
    centre = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
    bnd = boundary([r - centre for r in region_rings])
    air_bnd = boundary([r - centre for r in air_rings])
    coarse = _score(bnd, air_bnd, np.arange(0.0, 180.0, COARSE_STEP_DEG), step, min_length_mm)
    first = coarse.choice()
    if first is None:
        return None
    around = (first + np.array([-2.0, -1.0, 1.0, 2.0]) * ANGLE_STEP_DEG) % 180.0
    chosen = coarse.join(_score(bnd, air_bnd, around, step, min_length_mm)).choice()
    return first if chosen is None else chosen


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
    bridges: list[Bridge] = []
    for region in parts(grown):
        found = _bridge(region, air, spacing_mm, min_length_mm)
        bridges.extend(
            [found] if found is not None else _one_by_one(region, span, air, spacing_mm, anchor_mm, min_length_mm)
        )
    if not bridges:
        return None
    taken = bridges[0].region if len(bridges) == 1 else mf.CrossSection.compose([b.region for b in bridges])
    # what the bridges leave of the solid region along their edges is boolean slivers, not skin
    rest = opening(solid - taken, 0.25 * width_mm)
    left = sparse if sparse.is_empty() else sparse - taken
    return BridgedFill(tuple(bridges), rest, left)


def _bridge(region: mf.CrossSection, air: mf.CrossSection, spacing_mm: float, min_length_mm: float) -> Bridge | None:
    """``region`` as one bridge with the air around it, or None when no direction anchors it."""
    x0, y0, x1, y1 = region.bounds()
    box = mf.CrossSection.square((x1 - x0 + 2 * EDGE_MARGIN_MM, y1 - y0 + 2 * EDGE_MARGIN_MM))
    local = air ^ box.translate((x0 - EDGE_MARGIN_MM, y0 - EDGE_MARGIN_MM))
    angle = bridge_angle(region, local, spacing_mm, min_length_mm)
    return None if angle is None else Bridge(region, angle, local)


def _one_by_one(
    region: mf.CrossSection,
    span: mf.CrossSection,
    air: mf.CrossSection,
    spacing_mm: float,
    anchor_mm: float,
    min_length_mm: float,
) -> list[Bridge]:
    """Bridges for the spans of ``region`` one at a time, largest first, each taking what the ones before
    left of its grown span: spans whose anchor zones meet (the members of a truss meeting at a pillar) need
    directions of their own, which one direction for the whole region cannot give."""
    spans = sorted(parts(span ^ region), key=lambda c: -c.area())
    if len(spans) < 2:
        return []
    out: list[Bridge] = []
    taken = mf.CrossSection()
    for piece in spans:
        own = inset(piece, anchor_mm) ^ region
        if not taken.is_empty():
            own = own - taken
        found = _bridge(own, air, spacing_mm, min_length_mm) if own.area() > NOISE_MM2 else None
        if found is not None:
            out.append(found)
            taken = taken + own
    return out


def bridge_lines(bridge: Bridge, spacing_mm: float, min_length_mm: float) -> list[FloatArray]:
    """Straight lines ``spacing_mm`` apart across the bridge region ((n, 2) float64 mm polylines), linked
    into zigzags only by connectors between line ends over material, so none runs along an edge over air."""
    bnd = boundary(rings(bridge.region))
    h = hatch(bnd, bridge.angle_deg, spacing_mm, 0.0, min_length_mm)
    if not h.keep.any():
        return []
    anchored = ~in_air(bridge.air, bridge.angle_deg, spacing_mm, h.xy)
    # a line is a bridge only when held at both ends: one cut short over air (by a ripple of the fill's
    # edge, or a notch of the wall next to it) would hang from its anchor, and the layer above spans the
    # line's width it leaves open
    h = replace(h, keep=h.keep & anchored.reshape(-1, 2).all(axis=1))
    return [path for _, path in link_zigzag(h, LINK_SPACINGS * spacing_mm, anchored)]
