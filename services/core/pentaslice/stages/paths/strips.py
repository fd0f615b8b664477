"""Skin strips: a narrow band of skin is hatched along its length, not across it.

On a sloped face each layer's top or bottom skin is a band a few line widths wide along the face: it
is so on every layer of a tilted five-axis component, and on the hull of a planar part. Hatched at
the layer's skin angle, such a band is a zigzag of lines as short as the band is wide, joined by
connectors along its edges (on pi_3mm's bar ends: half of the skin moves under 0.6 mm). Every short
move is spent speeding up and slowing down, and the connectors lay filament over the line ends
twice. Along the band, the same area is a few long lines.

A piece of a skin region is a strip when its oriented bounding rectangle is at most
``STRIP_WIDTH_SPACINGS`` line spacings wide and at least ``STRIP_ASPECT`` times as long, and it fills
``STRIP_FILL_RATIO`` of that rectangle (a thin L or a ring is no strip). Its lines run along the
rectangle's long side, centred across it so the gaps at both edges are equal.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.stages.paths.sections import parts, rings

STRIP_WIDTH_SPACINGS = 6.0
"""Widest strip, in line spacings (2.1 mm at 0.35 mm): wider bands keep the layer's skin angle."""

STRIP_ASPECT = 3.0
"""A strip is at least this many times as long as it is wide."""

STRIP_FILL_RATIO = 0.7
"""Share of its oriented bounding rectangle a strip covers."""


@dataclass(frozen=True)
class Strip:
    """One strip of skin: the region it belongs to (``owner``), its area, and its lines: their direction,
    and the normal coordinate of line 0 (``hatch``'s phase)."""

    owner: int
    region: mf.CrossSection
    angle_deg: float
    phase_mm: float


def split_strips(regions: list[mf.CrossSection], spacing_mm: float) -> tuple[list[mf.CrossSection], list[Strip]]:
    """Each region without its strips (same order), and the strips found."""
    rest: list[mf.CrossSection] = []
    strips: list[Strip] = []
    for n, region in enumerate(regions):
        if region.is_empty():
            rest.append(region)
            continue
        kept, found = [], []
        for piece in parts(region):
            lines = _strip_lines(piece, spacing_mm)
            if lines is None:
                kept.append(piece)
            else:
                found.append(Strip(n, piece, *lines))
        strips.extend(found)
        if not found:
            rest.append(region)
        else:
            rest.append(mf.CrossSection.compose(kept) if kept else mf.CrossSection())
    return rest, strips


def _strip_lines(piece: mf.CrossSection, spacing_mm: float) -> tuple[float, float] | None:
    """(angle, phase) of the lines along ``piece`` when it is a strip, else None."""
    loops = rings(piece)
    area = piece.area()
    perimeter = sum(float(np.linalg.norm(r - np.roll(r, 1, axis=0), axis=1).sum()) for r in loops)
    # a strip w wide and l long has area <= w l and perimeter >= 2 l: most pieces stop here
    if 2.0 * area > STRIP_WIDTH_SPACINGS * spacing_mm * perimeter:
        return None
    box = shapely.oriented_envelope(shapely.multipoints(np.concatenate(loops)))
    if not isinstance(box, shapely.Polygon):
        return None  # a degenerate piece (all its points on a line)
    corners = np.asarray(box.exterior.coords)[:4]
    sides = np.diff(np.vstack([corners, corners[:1]]), axis=0)[:2]
    lengths = np.linalg.norm(sides, axis=1)
    long, short = (0, 1) if lengths[0] >= lengths[1] else (1, 0)
    width = float(lengths[short])
    if width > STRIP_WIDTH_SPACINGS * spacing_mm or lengths[long] < STRIP_ASPECT * width:
        return None
    if area < STRIP_FILL_RATIO * float(lengths[0] * lengths[1]):
        return None
    direction = sides[long] / lengths[long]
    angle = float(np.degrees(np.arctan2(direction[1], direction[0])))
    normal = np.array([-direction[1], direction[0]])
    v = corners @ normal
    lines = int(np.floor(width / spacing_mm)) + 1
    # centred across the strip: lines sit at phase + k * spacing of the normal coordinate (hatch)
    phase = float(v.min() + 0.5 * (width - (lines - 1) * spacing_mm)) % spacing_mm
    return angle, phase
