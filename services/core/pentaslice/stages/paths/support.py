"""Support toolpaths of one layer: the body in its style, and the dense interface under the part.

Every line family is fixed in the plane (phase 0, like infill), so lines of one direction land on
the same positions on every layer. Body lines keep their direction on every layer, so each layer's
lines stand on the lines below; interface lines turn 90 degrees every layer, so the top interface
layer bridges across the one under it and the part rests on a closely spaced mesh.

What each style prints (``width`` is the layer's line width):

- lines: parallel lines ``line_spacing_mm`` apart at ``pattern_angle_deg``, joined into zigzags
  along the region's boundary (Cura's zigzag support); with ``outline``, the stretches of the
  region's edge that no line comes near are traced too, so the part's edges over it are held.
- grid: the same at ``pattern_angle_deg`` and +90, each direction twice ``line_spacing_mm`` apart,
  so a grid costs the material of lines (like the grid infill pattern and Cura's grid support).
- columns: one loop around each pillar and solid lines inside it (turning 90 degrees every layer,
  like skin): the pillars are solid.
- tree: one loop around each branch region and lines ``line_spacing_mm`` apart inside it where it
  is wide enough for any (Cura's tree support with one wall).
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.layers import Layer
from pentaslice.stages.paths.hatch import boundary, hatch
from pentaslice.stages.paths.infill import LineFamily
from pentaslice.stages.paths.linking import link_zigzag_pairs
from pentaslice.stages.paths.moves import SAME_POINT_MM
from pentaslice.stages.paths.ordering import Piece, order_pieces
from pentaslice.stages.paths.sections import area_section, inset, rings
from pentaslice.stages.paths.spacing import line_spacing_mm
from pentaslice.stages.paths.support_outline import HatchedRegion, traced_edges
from pentaslice.toolpaths import Role
from pentaslice_contracts.settings import PathSettings, SupportSettings

LINK_SPACINGS = 4.0
"""Zigzag connectors up to this many line spacings long (along the boundary) are printed, longer
ones become travels. More than infill allows: on support, few travels matter more than a few mm of
line hugging the boundary, and a 45 degree staircase edge already needs two spacings per link."""
SEAM = "rear"
"""Where support loops start. Any fixed seam: the nozzle goes inside the loop next anyway, and
``nearest`` would make ordering quadratic in the number of pillars."""


@dataclass(frozen=True)
class SupportLayer:
    """The support of one layer, before ordering.

    pieces: body (Role.SUPPORT) and interface (Role.SUPPORT_INTERFACE) extrusions; outline: the rings
    ((n, 2) float64 mm) of the support areas, which a travel crosses like a part's wall.
    """

    pieces: tuple[Piece, ...] = ()
    outline: tuple[FloatArray, ...] = ()


NO_SUPPORT = SupportLayer()


def _hatched(region: mf.CrossSection, families: list[LineFamily], min_mm: float) -> HatchedRegion:
    """Every family clipped to ``region`` (where line centres may go) in one hatch pass each, linked
    into zigzags along the region's boundary."""
    region_rings = rings(region)
    if not region_rings:
        return HatchedRegion([], [], np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 3)), [])
    bnd = boundary(region_rings)
    out: list[FloatArray] = []
    ends_ring: list[IntArray] = []
    ends_arc: list[FloatArray] = []
    links: list[FloatArray] = []
    lines: list[tuple[LineFamily, FloatArray]] = []
    for fam in families:
        h = hatch(bnd, fam.angle_deg, fam.spacing_mm, fam.phase_mm, min_mm)
        paths, pairs = link_zigzag_pairs(h, LINK_SPACINGS * fam.spacing_mm)
        out.extend(path for _, path in paths)
        printed = np.repeat(h.keep, 2)
        ends_ring.append(bnd.ring[h.edge[printed]])
        ends_arc.append(h.arc_mm[printed])
        ring = bnd.ring[h.edge[pairs[:, 0]]]
        low = np.minimum(h.arc_mm[pairs[:, 0]], h.arc_mm[pairs[:, 1]])
        high = np.maximum(h.arc_mm[pairs[:, 0]], h.arc_mm[pairs[:, 1]])
        around = bnd.ring_length_mm[ring] - (high - low) < high - low  # the short way crosses the ring's start
        links.append(np.column_stack([ring, np.where(around, high, low), np.where(around, low, high)]))
        theta = np.radians(fam.angle_deg)
        along = np.array([np.cos(theta), np.sin(theta)])
        u = h.xy @ along
        kept = np.flatnonzero(h.keep)
        lines.append((fam, np.column_stack([h.line[2 * kept], u[2 * kept], u[2 * kept + 1]]).astype(np.float64)))
    ends = (np.concatenate(ends_ring), np.concatenate(ends_arc))
    return HatchedRegion(out, region_rings, *ends, np.vstack(links), lines)


def _chains(region: mf.CrossSection, families: list[LineFamily], min_mm: float) -> list[FloatArray]:
    """:func:`_hatched`'s polylines only."""
    return _hatched(region, families, min_mm).chains


def _lines(region: mf.CrossSection, families: list[LineFamily], role: Role, width: float, min_mm: float) -> list[Piece]:
    return [Piece(role, path, False, width) for path in _chains(region, families, min_mm)]


def _enclosing(loops: list[FloatArray], points: FloatArray) -> IntArray:
    """(p,) int64: per point ((p, 2) float64 mm), the smallest outer (counter-clockwise) loop it lies
    in, or -1."""
    found = np.full(len(points), -1, dtype=np.int64)
    if not loops or not len(points):
        return found
    ids = np.repeat(np.arange(len(loops)), [len(r) for r in loops])
    shells = shapely.linearrings(np.concatenate(loops), indices=ids)
    polygons = shapely.polygons(shells)
    hit, shell = shapely.STRtree(polygons).query(shapely.points(points), predicate="within")
    outer = shapely.is_ccw(shells)[shell]
    hit, shell = hit[outer], shell[outer]
    # the smallest shell first for every point: islands nested in a hole of another island
    order = np.lexsort((shapely.area(polygons)[shell], hit))
    hit, shell = hit[order], shell[order]
    first = np.r_[True, hit[1:] != hit[:-1]]
    found[hit[first]] = shell[first]
    return found


def _entries(loops: list[FloatArray], owner: IntArray, points: FloatArray) -> tuple[FloatArray, IntArray, FloatArray]:
    """For every point with an owner loop: the nearest point on that loop ((k, 2) float64 mm), the
    loop's edge it lies on (index into the loop's points) and the squared distance to it."""
    bnd = boundary(loops)
    rep = bnd.ring_count[owner]
    group = np.repeat(np.arange(len(owner)), rep)
    edge = bnd.ring_start[owner][group] + (np.arange(len(group)) - np.repeat(np.cumsum(rep) - rep, rep))
    p = points[group]
    a, b = bnd.points[edge], bnd.points[bnd.succ[edge]]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1), 1e-18), 0.0, 1.0)
    q = a + t[:, None] * ab
    d2 = ((p - q) ** 2).sum(axis=1)
    order = np.lexsort((d2, group))
    best = order[np.r_[True, group[order][1:] != group[order][:-1]]]
    local = edge[best] - bnd.ring_start[owner]
    return q[best], local, d2[best]


def _deduplicated(paths: list[FloatArray]) -> list[FloatArray]:
    """The paths without repeated consecutive points (where a loop entry falls on a vertex)."""
    flat = np.concatenate(paths)
    lengths = np.array([len(p) for p in paths])
    starts = np.cumsum(lengths) - lengths
    keep = np.ones(len(flat), dtype=bool)
    keep[1:] = np.abs(np.diff(flat, axis=0)).max(axis=1) > SAME_POINT_MM
    keep[starts] = True
    kept = np.add.reduceat(keep, starts)
    return np.split(flat[keep], np.cumsum(kept)[:-1])


def _join(loops: list[FloatArray], chains: list[FloatArray], width: float) -> list[Piece]:
    """Loops and the line chains inside them; each loop with a chain inside becomes one open path:
    the loop from the point nearest an end of the chain, round to that point again, then the chain.
    The step from the loop to the chain is the shortest one, so it stays between them, inside the
    region; the nozzle goes from loop to lines without a travel. Other loops and chains stay alone."""
    if not chains or not loops:
        return [Piece(Role.SUPPORT, r, True, width) for r in loops] + [
            Piece(Role.SUPPORT, c, False, width) for c in chains
        ]
    heads = np.array([c[0] for c in chains])
    tails = np.array([c[-1] for c in chains])
    owner = _enclosing(loops, heads)
    # one chain per loop: the first one found in it
    firsts = np.flatnonzero(owner >= 0)
    firsts = firsts[np.unique(owner[firsts], return_index=True)[1]]
    joined: dict[int, FloatArray] = {}
    if len(firsts):
        two = np.r_[owner[firsts], owner[firsts]]
        q, edge, d2 = _entries(loops, two, np.concatenate([heads[firsts], tails[firsts]]))
        k = len(firsts)
        paths: list[FloatArray] = []
        for n, c in enumerate(firsts.tolist()):
            m = n if d2[n] <= d2[n + k] else n + k
            chain = chains[c] if m == n else chains[c][::-1]
            ring, e, at = loops[int(two[n])], int(edge[m]), q[m : m + 1]
            paths.append(np.concatenate([at, ring[e + 1 :], ring[: e + 1], at, chain]))
        joined = dict(zip(owner[firsts].tolist(), _deduplicated(paths), strict=True))
    taken = set(firsts.tolist())
    alone = [Piece(Role.SUPPORT, c, False, width) for n, c in enumerate(chains) if n not in taken]
    looped = [
        Piece(Role.SUPPORT, joined[n], False, width) if n in joined else Piece(Role.SUPPORT, r, True, width)
        for n, r in enumerate(loops)
    ]
    return looped + alone


def _walled(
    body: mf.CrossSection, families: list[LineFamily], width: float, overlap_ratio: float, min_mm: float
) -> list[Piece]:
    """One loop half a width inside every region, and the families' lines inside the loops (their
    ends overlap the loop's bead by ``overlap_ratio`` widths, as infill meets the inner wall)."""
    centre = inset(body, -0.5 * width)
    loops = rings(centre)
    if not loops:
        return []
    long_enough = boundary(loops).ring_length_mm >= min_mm
    loops = [r for r, ok in zip(loops, long_enough.tolist(), strict=True) if ok]
    fill = inset(centre, -0.5 * width + overlap_ratio * width)
    return _join(loops, _chains(fill, families, min_mm), width)


def _body(
    body: mf.CrossSection, layer: Layer, width: float, s: PathSettings, sup: SupportSettings, min_mm: float
) -> list[Piece]:
    solid = line_spacing_mm(width, layer.height_mm)
    # closer lines than side by side would overfill: the spacing never goes below solid
    spacing = max(sup.line_spacing_mm, solid)
    angle = sup.pattern_angle_deg
    if sup.style in ("lines", "grid"):
        if sup.style == "lines":
            families = [LineFamily(angle, spacing)]
        else:
            families = [LineFamily(angle, 2 * spacing), LineFamily(angle + 90.0, 2 * spacing)]
        hatched = _hatched(inset(body, -0.5 * width), families, min_mm)
        pieces = [Piece(Role.SUPPORT, path, False, width) for path in hatched.chains]
        if sup.outline:
            pieces += traced_edges(hatched, 0.5 * spacing, width, min_mm)
        return pieces
    if sup.style == "columns":
        cross = LineFamily(angle + 90.0 * (layer.index % 2), solid)
        return _walled(body, [cross], width, s.infill_wall_overlap_ratio, min_mm)
    if sup.style == "tree":
        return _walled(body, [LineFamily(angle, spacing)], width, s.infill_wall_overlap_ratio, min_mm)
    raise ValueError(f"unknown support style {sup.style!r}")


def plan_support(
    layer: Layer, width: float, s: PathSettings, sup: SupportSettings | None, simplify_mm: float
) -> SupportLayer:
    """The support extrusions of ``layer`` at line width ``width`` and the layer's height.

    Nothing when ``sup`` is None or its mode is ``none``, whatever support areas the layer holds.
    Where the body and the interface overlap, the interface wins. Lines shorter than a line width
    (or ``min_feature_mm``) are dropped.
    """
    if sup is None or sup.mode == "none" or (layer.support.is_empty and layer.support_interface.is_empty):
        return NO_SUPPORT
    body = area_section(layer.support, simplify_mm)
    interface = area_section(layer.support_interface, simplify_mm)
    min_mm = max(width, s.min_feature_mm)
    pieces: list[Piece] = []
    if not interface.is_empty():
        if not body.is_empty():
            body = body - interface
        spacing = max(sup.interface_spacing_mm, line_spacing_mm(width, layer.height_mm))
        family = LineFamily(sup.pattern_angle_deg + 90.0 * (layer.index % 2), spacing)
        pieces += _lines(inset(interface, -0.5 * width), [family], Role.SUPPORT_INTERFACE, width, min_mm)
    if not body.is_empty():
        pieces += _body(body, layer, width, s, sup, min_mm)
    return SupportLayer(tuple(pieces), tuple(rings(body) + rings(interface)))


def order_support(
    held: SupportLayer, position: FloatArray | None
) -> tuple[list[tuple[Piece, FloatArray]], FloatArray | None]:
    """Support pieces nearest first from ``position`` (the origin before anything is printed), and
    where the nozzle ends; ``position`` unchanged when there is no support."""
    if not held.pieces:
        return [], position
    here = np.zeros(2) if position is None else position
    return order_pieces(list(held.pieces), here, SEAM)
